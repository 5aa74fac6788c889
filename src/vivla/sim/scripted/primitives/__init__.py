"""Primitives: generators of waypoint ``Phase``s, one per goal predicate.

Each module is one kind of skill; none imports another, they share the layers below
(scene, phases, geometry, grasps).
"""
