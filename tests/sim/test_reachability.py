"""Starts behind a nearly closed door are flagged; starts in the open are not."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from sim.objects.assets import get_assets  # noqa: E402
from sim.push.execute import execute_waypoints  # noqa: E402
from sim.push.reachability import start_enclosed  # noqa: E402
from sim.push.scripted import door_extent  # noqa: E402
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
