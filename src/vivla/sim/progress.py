"""A graded measure of a trial, for partial success: how close the hand came, what was lifted.

Success is binary; a policy that reaches for the right object and drops it scores 0
like one that waves in the air. ``TaskProgress`` reads the live simulator (privileged,
evaluation only) for the movable objects a task's goal names (LIBERO's
``parsed_problem["goal_state"]``: ``(on|in obj target)``) and records, over a trial:

- ``closest_approach_m``: the smallest distance from the grip site to a goal object;
- ``max_lift_m``: the largest rise of a goal object above its height after settling;
- ``lifted``: that rise exceeded ``LIFT_M`` (the object was grasped and raised);
- ``first_close_offset_m``: where the nearest goal object's body origin was, relative to the
  grip site (x, y, z, world frame), when the gripper was first commanded closed: x, y say
  whether a grasp that missed closed beside its object (the origin often sits at the
  object's base, so z is not a height error by itself).

Tasks whose goal moves no object (open a drawer, turn on the stove) report the
articulation-free fields as None.
"""

from __future__ import annotations

from typing import Any

import numpy as np

LIFT_M = 0.03


def goal_objects(env: Any) -> list[str]:
    """Movable objects placed by the goal (``on`` / ``in`` predicates), in goal order."""
    from vivla.sim.scripted import Scene

    scene = Scene(env)
    goal = env.robosuite_env.parsed_problem["goal_state"]
    names = [str(p[1]) for p in goal if str(p[0]).lower() in ("on", "in") and len(p) == 3]
    return [n for n in dict.fromkeys(names) if scene.has_object(n)]


class TaskProgress:
    """Call ``update(action)`` after every step of a trial with the action just sent
    (``update()`` right after the reset; without the action no close is recorded).

    A measurement is not an outcome: if reading the scene fails, the summary says why and
    the trial goes on."""

    def __init__(self, env: Any):
        from vivla.sim.scripted import Scene

        self.objects: list[str] = []
        self.error = ""
        self.closest = np.inf
        self.lift = 0.0
        self.close_offset: list[float] | None = None
        try:
            self.scene = Scene(env)
            self.objects = goal_objects(env)
            self.start_z = {o: float(self.scene.body_pose(o)[0][2]) for o in self.objects}
        except Exception as err:  # any failure of the measure is reported, not raised
            self.objects, self.error = [], f"{type(err).__name__}: {err}"

    def update(self, action: np.ndarray | None = None) -> None:
        """``action``: the one just sent (LIBERO's, gripper last: > 0 closes), if known."""
        if not self.objects or self.error:
            return
        try:
            eef = self.scene.eef_pos()
            offsets = []
            for o in self.objects:
                pos = self.scene.body_pose(o)[0]
                offsets.append(pos - eef)
                self.closest = min(self.closest, float(np.linalg.norm(pos - eef)))
                self.lift = max(self.lift, float(pos[2]) - self.start_z[o])
            if self.close_offset is None and action is not None and float(action[-1]) > 0:
                nearest = min(offsets, key=lambda v: float(np.linalg.norm(v)))
                self.close_offset = [round(float(v), 4) for v in nearest]
        except Exception as err:
            self.error = f"{type(err).__name__}: {err}"

    def summary(self) -> dict[str, Any]:
        if self.error:
            return {"goal_objects": self.objects, "closest_approach_m": None, "max_lift_m": None,
                    "lifted": None, "first_close_offset_m": None, "error": self.error}
        if not self.objects:
            return {"goal_objects": [], "closest_approach_m": None, "max_lift_m": None,
                    "lifted": None, "first_close_offset_m": None}
        return {"goal_objects": self.objects, "closest_approach_m": round(self.closest, 4),
                "max_lift_m": round(self.lift, 4), "lifted": bool(self.lift > LIFT_M),
                "first_close_offset_m": self.close_offset}
