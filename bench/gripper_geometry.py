"""Measure a robot's gripper collision geometry in its grip-site frame (the demonstrator's numbers).

    .venv/bin/python bench/gripper_geometry.py --robot UR5e

Builds libero_object task 0, then prints, with the gripper open and then for each step of a
+1 (close) command on nothing: the finger joints, the inner gap between the finger pads, the
lowest gripper point below the site, and the extents (site frame: x = closing axis, z =
approach) of every collision geom of the gripper. ``GripperGeometry`` in
``vivla.sim.scripted.scene`` is these numbers plus a few mm of margin.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np


def gripper_points(env) -> dict[str, np.ndarray]:
    """Vertices (mesh) or corners (primitive) of the gripper's collision geoms, grip-site frame."""
    import mujoco

    g = env.robosuite_env.robots[0].gripper
    m, d = env.sim.model._model, env.sim.data._data
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, g.important_sites["grip_site"])
    sp, sm = d.site_xpos[site].copy(), d.site_xmat[site].reshape(3, 3).copy()
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    out = {}
    for gi in range(m.ngeom):
        body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[gi]) or ""
        if not body.startswith(g.naming_prefix) or not (m.geom_contype[gi] or m.geom_conaffinity[gi]):
            continue
        if m.geom_type[gi] == mujoco.mjtGeom.mjGEOM_MESH:
            mid = m.geom_dataid[gi]
            v = m.mesh_vert[m.mesh_vertadr[mid]:m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        else:
            v = corners * m.geom_size[gi]
        w = v @ d.geom_xmat[gi].reshape(3, 3).T + d.geom_xpos[gi]
        out[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, gi) or f"{body}:{gi}"] = (w - sp) @ sm
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="UR5e")
    ap.add_argument("--close-steps", type=int, default=12)
    args = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    from vivla.sim.env import EnvSpec, LiberoEnv

    env = LiberoEnv(EnvSpec("libero_object", 0, robot=args.robot, cameras=("agentview",),
                            image_size=32))
    try:
        env.reset(init_state_index=0, settle_steps=10)   # settle with -1: open
        g = env.robosuite_env.robots[0].gripper
        m, d = env.sim.model._model, env.sim.data._data
        qadr = [m.jnt_qposadr[m.joint(j).id] for j in g.joints]
        pads = set(g.important_geoms["left_fingerpad"] + g.important_geoms["right_fingerpad"])
        print(f"robot {env.robosuite_env.robots[0].name} gripper {type(g).__name__} "
              f"joints {g.joints} actuators {g.actuators}")
        pts = gripper_points(env)
        print("open gripper, collision geoms in the grip-site frame (x closes, z approach):")
        for name, p in pts.items():
            lo, hi = p.min(0), p.max(0)
            print(f"  {name:42s} x[{lo[0]:+.4f},{hi[0]:+.4f}] y[{lo[1]:+.4f},{hi[1]:+.4f}] "
                  f"z[{lo[2]:+.4f},{hi[2]:+.4f}]")
        for k in range(args.close_steps + 1):
            pts = gripper_points(env)
            pad = [p[:, 0] for n, p in pts.items() if n in pads]
            plus = min(x.min() for x in pad if x.mean() > 0)
            minus = max(x.max() for x in pad if x.mean() < 0)
            tip = max(p[:, 2].max() for p in pts.values())
            q = d.qpos[qadr]
            print(f"close step {k:2d}: q[0]={q[0]:+.3f} pad gap {plus - minus:.4f} "
                  f"lowest point {tip:+.4f} below site")
            env.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
    finally:
        env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
