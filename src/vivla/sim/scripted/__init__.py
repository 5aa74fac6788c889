"""Scripted, privileged demonstrator for LIBERO tasks (Panda or UR5e, OSC_POSE delta actions).

The demonstrator reads object, region and gripper poses straight from the
MuJoCo simulator each step and drives LIBERO's OSC controller towards waypoints
with a clipped proportional law (plus a little velocity damping). A task is planned from its BDDL goal
(``parsed_problem["goal_state"]``) into a sequence of *primitives*; each
primitive is a generator of waypoint *phases*, so it can branch on what
happened in the simulator (e.g. re-grasp after a missed grasp).

Supported: ``in`` / ``on`` goals as ``pick_and_place`` (body, rim or knob
grasp), ``on`` a table region for a plate too wide to grasp as a drag (``primitives.drag``), and
``open`` / ``close`` / ``turnon`` via the articulation skills in
``primitives.articulation``; ``in`` a fixture with a roof (a microwave) through its front,
``primitives.insert``; ``plan_goal`` orders them. A new skill is a primitive
generator plus a case in ``plan_goal``.

Layers, each module importing only those above it in this list:

- ``scene``: gripper geometry tables, the scene reader (``Scene``, ``Box``), rotations
- ``phases``: ``Phase`` (one waypoint), ``release`` (the opening fingers), ``EpisodeParams``, ``PlanContext``
- ``geometry``: 2-D footprints, hulls, the hand's clearance and the heights that pass over neighbours
- ``grasps``: body, rim, knob and handle grasp choices
- ``primitives``: ``pick_place``, ``drag``, ``articulation`` (drawers, doors, knobs) and ``insert``
  (through a roofed container's front opening), side by side
- ``planner``: ``plan_goal``, from the BDDL goal to primitives
- ``controller``: ``ScriptedDemonstrator``, the waypoint controller
- ``run``: ``run_demo``, its ``DemoResult`` and ``EpisodeClock`` (when an episode ends)
"""

from vivla.sim.scripted.controller import ScriptedDemonstrator
from vivla.sim.scripted.phases import EpisodeParams, Phase, PlanContext
from vivla.sim.scripted.planner import plan_goal
from vivla.sim.scripted.run import DemoResult, EpisodeClock, run_demo
from vivla.sim.scripted.scene import (
    GRIPPER_GEOMETRY,
    PANDA,
    ROBOTIQ_85,
    GripperGeometry,
    Scene,
    UnsupportedTaskError,
    gripper_geometry,
)

__all__ = [
    "GRIPPER_GEOMETRY",
    "PANDA",
    "ROBOTIQ_85",
    "DemoResult",
    "EpisodeClock",
    "EpisodeParams",
    "GripperGeometry",
    "Phase",
    "PlanContext",
    "Scene",
    "ScriptedDemonstrator",
    "UnsupportedTaskError",
    "gripper_geometry",
    "plan_goal",
    "run_demo",
]
