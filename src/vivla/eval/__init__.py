"""LIBERO evaluation: the protocol, a batched rollout runner, policies, records and reports.

- ``protocol``: which trials run (suites, tasks, init states, conditions, expert
  videos) and the community's step limits, as small named functions.
- ``runner``: environments in worker processes, the policy called once per
  control step with every running trial batched.
- ``policies``: the policy factory (vivla, scripted, random).
- ``records``: one JSON file per finished trial, resume, the summary.
- ``report``: Markdown table in the paper's layout, bar plot, rollout MP4s.
- ``stage``: ``run_eval_libero``, the ``eval_libero`` stage.
"""
