"""Planning from the BDDL goal: one primitive per goal predicate, in an order that works."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

from vivla.sim.scripted.grasps import grip_kind
from vivla.sim.scripted.phases import Phase, PlanContext
from vivla.sim.scripted.primitives.articulation import (
    articulation,
    close_door,
    close_drawer,
    drawer_front_spot,
    is_closed_drawer,
    is_drawer_region,
    open_drawer,
    opened_drawer_box,
    turn_knob,
)
from vivla.sim.scripted.primitives.drag import drag_to_region
from vivla.sim.scripted.primitives.insert import front_opening, insert_through_front
from vivla.sim.scripted.primitives.pick_place import (
    blocks_grasp,
    in_region_place,
    on_place,
    on_top,
    pick_and_place,
    spot_in,
    staging_place,
)
from vivla.sim.scripted.scene import UnsupportedTaskError


def plan_goal(ctx: PlanContext, goal_state: list) -> list[Callable[[], Iterator[Phase]]]:
    """One primitive per goal predicate (LIBERO goals are conjunctions), in an order that works.

    Knobs and drawers to open come first (a drawer must be open before anything
    goes in; a pot on the stove would be in the way of the knob), then the
    placements, then closing, which would shut a drawer before it is filled.
    A drawer an ``in`` goal needs open is opened even if the goal does not say so.
    """
    scene = ctx.scene
    first: list[Callable[[], Iterator[Phase]]] = []
    middle: list[Callable[[], Iterator[Phase]]] = []
    last: list[Callable[[], Iterator[Phase]]] = []
    opened: set[str] = set()
    # Several objects going to one region get side-by-side spots instead of the same centre.
    sharing: dict[str, list[str]] = {}
    for p in goal_state:
        if str(p[0]).lower() in ("in", "on") and len(p) == 3:
            sharing.setdefault(str(p[2]), []).append(str(p[1]))
    for pred in goal_state:
        name = str(pred[0]).lower()
        args = [str(a) for a in pred[1:]]
        if name in ("open", "close", "turnon") and len(args) == 1:
            art = articulation(scene, args[0])
            if name == "turnon" and not art.is_slide(scene):
                first.append(lambda a=art: turn_knob(ctx, a))
            elif name == "open" and art.is_slide(scene):
                opened.add(args[0])
                first.append(lambda a=art: open_drawer(ctx, a))
            elif name == "close":
                skill = close_drawer if art.is_slide(scene) else close_door
                last.append(lambda a=art, f=skill: f(ctx, a))
            else:
                raise UnsupportedTaskError(f"goal predicate {name!r} on {args[0]!r} is not supported")
        elif name in ("in", "on") and len(args) == 2:
            obj, target = args
            if not scene.has_object(obj):
                raise UnsupportedTaskError(f"goal predicate {name!r}: {obj!r} is not a movable object")
            grip = grip_kind(scene, obj)
            align, inside = None, None
            if grip is None:
                if name == "on" and scene.has_region(target) and scene.region_owner(target) is None:
                    middle.append(lambda o=obj, t=target: drag_to_region(ctx, o, t))
                    continue
                raise UnsupportedTaskError(
                    f"goal predicate {name!r}: {obj!r} is too wide for a top-down grasp")
            if name == "in":
                if not scene.has_region(target):
                    raise UnsupportedTaskError(f"goal predicate 'in': target {target!r} is not a region")
                opening = front_opening(scene, target)
                if opening is not None:   # under a roof: in through the front, the hand outside
                    middle.append(lambda o=obj, t=target, op=opening: insert_through_front(ctx, o, t, op))
                    continue
                if is_closed_drawer(scene, target) and target not in opened:
                    opened.add(target)
                    drawer = articulation(scene, target)
                    opened_box = opened_drawer_box(scene, drawer)
                    if grip == "rim" and blocks_grasp(scene, obj, opened_box):
                        # The open drawer would leave no room for the hand: move the object aside.
                        aside = staging_place(scene, obj, opened_box)
                        top = scene.world_box(obj).hi[2]
                        first.append(lambda o=obj, pl=aside, r=top: pick_and_place(ctx, o, pl, r, grip="rim"))
                    first.append(lambda a=drawer: open_drawer(ctx, a))
                owner = scene.region_owner(target)
                place = in_region_place(scene, target, owner)
                if is_drawer_region(scene, target):
                    place = drawer_front_spot(scene, target, obj, place)
                size = scene.region_box(target).size
                if max(size[:2]) > 1.5 * min(size[:2]):   # a slot: the object's long side along it
                    align = 0.0 if size[0] > size[1] else math.pi / 2
                movable = owner is not None and scene.has_object(owner)
                rim_z = scene.world_box(owner).hi[2] if movable else scene.region_box(target).hi[2]
                # A container that moves can be lifted by fingers pressed against its walls.
                inside = scene.region_box(target) if movable else None
            else:
                if not (scene.has_region(target) or scene.has_object(target)):
                    raise UnsupportedTaskError(f"goal predicate 'on': unknown target {target!r}")
                place = on_place(scene, target)
                rim_z = on_top(scene, target)[1] + 0.015   # the rim, not a plate's lower floor
            row = sharing[target]
            room = None
            if len(row) > 1 and scene.has_region(target):
                place = spot_in(scene, target, place, row, row.index(obj), contain=name == "in")
            elif name == "on" and scene.has_region(target) and scene.region_owner(target) is None:
                room = scene.region_box(target)   # a free patch of table: room to move the release
            middle.append(lambda o=obj, pl=place, r=rim_z, g=grip, a=align, i=inside, rm=room:
                          pick_and_place(ctx, o, pl, r, grip=g, align=a, inside=i, room=rm))
        else:
            raise UnsupportedTaskError(f"goal predicate {name!r} is not supported: {pred}")
    return first + middle + last
