"""Starts behind a nearly closed door are flagged; starts in the open are not."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from sim.objects.assets import get_assets  # noqa: E402
from sim.push.execute import execute_waypoints  # noqa: E402
from sim.push.reachability import start_enclosed  # noqa: E402
from sim.push.scripted import door_extent, local_faces  # noqa: E402
from sim.robot.gripper import TIP_RADIUS  # noqa: E402
from sim.world import get_world  # noqa: E402

POSE = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])


def _point(angle: float, dv: float, behind: bool) -> tuple[object, np.ndarray]:
    """A world point at mid door, `dv` behind the inner face (or in front of the outer one)."""
    world = get_world()
    asset = get_assets("heldout")[0]
    la = world.activate(asset, POSE, angle)
    length, h_min, h_max = door_extent(la)
    v = la.door_rvh[:, 1]
    vv = np.quantile(v, 0.01) - dv if behind else np.quantile(v, 0.99) + dv
    origin, basis = world.door_basis(la)
    return asset, origin + basis @ np.array([0.5 * length, vv, 0.5 * (h_min + h_max)])


def test_behind_a_nearly_closed_door_is_enclosed() -> None:
    world = get_world()
    asset, p = _point(0.01, 0.02, behind=True)
    la = world.load(asset)
    assert start_enclosed(world, la, 0.01, p, TIP_RADIUS)
    res = execute_waypoints(asset, POSE, 0.01, np.stack([p, p + [0, 0, 0.01]]))
    assert res.start_enclosed


def test_open_doors_and_outer_faces_are_reachable() -> None:
    world = get_world()
    for angle, behind in ((0.4, True), (0.01, False)):
        asset, p = _point(angle, 0.03, behind=behind)
        la = world.load(asset)
        assert not start_enclosed(world, la, angle, p, TIP_RADIUS)
        res = execute_waypoints(asset, POSE, angle, np.stack([p, p + [0, 0, 0.01]]))
        assert not res.start_enclosed


def _door_point(angle: float, v_of) -> tuple[object, np.ndarray]:
    """A world point at mid door with v = v_of(inner face v, outer face v)."""
    world = get_world()
    asset = get_assets("heldout")[0]
    la = world.activate(asset, POSE, angle)
    length, h_min, h_max = door_extent(la)
    r, h = 0.5 * length, 0.5 * (h_min + h_max)
    v_in, v_out = local_faces(la, r, h, 0.02)  # the slab's faces there
    origin, basis = world.door_basis(la)
    rvh = np.array([r, v_of(v_in, v_out), h])
    return asset, origin + basis @ rvh


def test_a_start_with_the_tool_centre_inside_the_door_is_unreachable() -> None:
    asset, p = _door_point(0.4, lambda vi, vo: 0.5 * (vi + vo))  # mid slab
    res = execute_waypoints(asset, POSE, 0.4, np.stack([p, p + [0, 0, 0.01]]))
    assert res.start_inside and not res.start_reachable and not res.start_enclosed
    assert res.start_penetration > TIP_RADIUS


def test_a_start_grazing_the_door_is_reachable() -> None:
    # the tool's surface 3 mm into the outer face: touching, not inside
    asset, p = _door_point(0.4, lambda vi, vo: vo + TIP_RADIUS - 0.003)
    res = execute_waypoints(asset, POSE, 0.4, np.stack([p, p + [0, 0, 0.01]]))
    assert res.start_reachable and not res.start_inside
    assert 0.001 < res.start_penetration < 0.006
