"""Scheduled Prefect deployments of the reproduce flow.

    python flows/deployments.py          # serve them: a long-running process that runs
                                         # each deployment on its schedule

- ``vivla-nightly-eval`` (02:00 every night): ``eval_libero`` and whatever it
  needs; DVC re-runs only stages whose deps, params or code changed, so a night
  with no change costs a few seconds.
- ``vivla-weekly-reproduce`` (Sunday 03:00): every stage of ``dvc.yaml``.

Both run in this repository (``VIVLA_REPO`` overrides) against the Prefect API of
``PREFECT_API_URL``; start one with ``prefect server start`` to see runs and
schedules in the UI (without it, ``serve`` starts a temporary local server).
Stopping ``serve`` pauses the schedules (``pause_on_shutdown``).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from flows.reproduce import reproduce

REPO = os.environ.get("VIVLA_REPO", str(Path(__file__).resolve().parents[1]))
NIGHTLY_CRON = "0 2 * * *"
WEEKLY_CRON = "0 3 * * 0"


def deployments() -> list:
    nightly = reproduce.to_deployment(
        name="vivla-nightly-eval", cron=NIGHTLY_CRON, tags=["vivla", "eval"],
        parameters={"targets": ["eval_libero"], "repo_dir": REPO},
        description="LIBERO evaluation of the current policy (DVC re-runs what changed).")
    weekly = reproduce.to_deployment(
        name="vivla-weekly-reproduce", cron=WEEKLY_CRON, tags=["vivla", "reproduce"],
        parameters={"repo_dir": REPO},
        description="The whole DVC pipeline, stage by stage.")
    return [nightly, weekly]


if __name__ == "__main__":
    from prefect import serve

    serve(*deployments())
