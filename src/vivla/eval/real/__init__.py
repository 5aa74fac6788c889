"""Real-robot evaluation: a trained policy on a robot, the operator in the loop, all recorded.

The paper's real-world protocol (12 tasks, 6 seen / 6 unseen, a human video as the
expert demonstration, success judged by a person over 10 trials with the objects
placed anew each time) as a session a person runs, not a ``dvc repro`` stage.

- ``config``: ``RealRobotParams``, the session file (YAML) and its validation.
- ``robot``: the ``RobotInterface`` a backend implements, ``SimRobot`` (LIBERO) and the
  backend registry (the extension point for a hardware driver).
- ``safety``: ``SafeRobot`` (clip, reject non-finite, limit the per-step change) and the
  fixed-rate control clock (``RateLoop``, injectable ``Clock``).
- ``operator``: who resets the scene and judges success (console, scripted, simulator).
- ``session``: the trials, the control loop, per-trial records, rollouts into an episode
  store, resume.
- ``report``: metrics, the Markdown table (tasks x seen / unseen) and a bar plot.
"""
