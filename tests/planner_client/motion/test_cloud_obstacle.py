"""An observed cloud as an obstacle body: voxelising, distances the planners read, no
contact with the simulated world, removal, bad input, and a plan around a wall seen only as
points."""

from __future__ import annotations

from typing import Any

import numpy as np
import pybullet as p
import pytest

from planner_client.motion import CollisionChecker, MotionConfig, plan_motion
from planner_client.motion.cloud_obstacle import (
    RADIUS_M,
    cloud_obstacle,
    perceived_obstacle,
    voxel_centres,
)
from planner_client.motion.planner import path_is_valid
from sim.robot.panda import panda_in_new_client
from tests.planner_client.motion.conftest import BOX_CENTER, BOX_HALF


def _box_surface(center: list[float], half: list[float], step: float = 0.008) -> np.ndarray:
    """Points on the six faces of a box, `step` apart: what a dense scan of it returns."""
    c, h = np.asarray(center), np.asarray(half)
    pts = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        gu = np.arange(-h[u], h[u] + 1e-9, step)
        gv = np.arange(-h[v], h[v] + 1e-9, step)
        uu, vv = np.meshgrid(gu, gv)
        for side in (-1.0, 1.0):
            f = np.zeros((uu.size, 3))
            f[:, axis], f[:, u], f[:, v] = side * h[axis], uu.ravel(), vv.ravel()
            pts.append(f + c)
    return np.concatenate(pts)


def test_voxel_centres_merge_points_of_one_voxel() -> None:
    pts = np.array([[0.001, 0.001, 0.001], [0.003, 0.005, 0.007], [0.05, 0.0, 0.0]])
    c = voxel_centres(pts, voxel=0.01)
    assert c.shape == (2, 3)
    np.testing.assert_allclose(c[0], [0.002, 0.003, 0.004])
    np.testing.assert_allclose(c[1], [0.05, 0.0, 0.0])


@pytest.mark.parametrize(
    "points, match",
    [
        (np.zeros((0, 3)), "points must not be empty"),
        (np.zeros((5, 2)), r"points must have shape \[N, 3\]"),
        (np.array([[0.0, np.nan, 0.0]]), "points contain NaN"),
        ("abc", "points must be an"),
    ],
)
def test_bad_clouds_name_the_field(points: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        voxel_centres(points)


def test_bad_radius_and_voxel_are_refused() -> None:
    c = p.connect(p.DIRECT)
    try:
        client = _Client(c)
        with pytest.raises(ValueError, match="radius"):
            cloud_obstacle(client, np.zeros((3, 3)), radius=0.0)
        with pytest.raises(ValueError, match="voxel"):
            cloud_obstacle(client, np.zeros((3, 3)), voxel=float("nan"))
    finally:
        p.disconnect(c)


class _Client:
    """pybullet's module functions bound to one physics client (like BulletClient)."""

    def __init__(self, cid: int) -> None:
        self.cid = cid

    def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
        fn = getattr(p, name)
        return lambda *a, **k: fn(*a, physicsClientId=self.cid, **k)


def test_distances_contact_filter_and_removal() -> None:
    cid = p.connect(p.DIRECT)
    try:
        c = _Client(cid)
        body = cloud_obstacle(c, np.array([[0.005, 0.005, 0.005]]))
        probe = c.createMultiBody(0, c.createCollisionShape(p.GEOM_SPHERE, radius=0.02))
        for gap in (0.06, 0.04, 0.03):
            c.resetBasePositionAndOrientation(probe, [0.005 + gap, 0.005, 0.005], [0, 0, 0, 1])
            d = min(pt[8] for pt in c.getClosestPoints(probe, body, 0.05))
            # the octahedron's vertex sits RADIUS_M from the voxel centre along x
            assert d == pytest.approx(gap - 0.02 - RADIUS_M, abs=2e-3)
        # a dynamic box dropped onto it passes through: the cloud never pushes the world
        box = c.createMultiBody(
            1.0, c.createCollisionShape(p.GEOM_BOX, halfExtents=[0.03] * 3), basePosition=[0, 0, 0]
        )
        c.stepSimulation()
        assert c.getContactPoints(box, body) == ()
        n = c.getNumBodies()
        with pytest.raises(RuntimeError), perceived_obstacle(c, np.zeros((4, 3))):
            assert c.getNumBodies() == n + 1
            raise RuntimeError("planning failed")
        assert c.getNumBodies() == n  # removed although the block raised
    finally:
        p.disconnect(cid)


def test_a_plan_around_a_wall_seen_as_points_clears_the_wall(scene: dict[str, Any]) -> None:
    """The wall exists only as scanned points: the checker refuses configurations whose links
    cross it, and a plan around the points is also collision-free against the solid box."""
    panda, qa, qb = scene["panda"], scene["qa"], scene["qb"]
    with perceived_obstacle(panda.client, _box_surface(BOX_CENTER, BOX_HALF)) as cloud:
        checker = CollisionChecker(panda, [cloud])
        assert checker.is_valid(qa) and checker.is_valid(qb)
        straight = [qa + (qb - qa) * t for t in np.linspace(0, 1, 21)]
        assert not all(checker.is_valid(q) for q in straight)
        plan = plan_motion(panda, qa, qb, [cloud], MotionConfig(seed=0, time_limit_s=5.0))
        assert plan.solved, plan.reason
        assert path_is_valid(panda, plan.path, [cloud])
    assert path_is_valid(panda, plan.path, [scene["box"]])


def test_a_mesh_obstacle_checked_link_by_link_agrees_with_the_whole_body() -> None:
    """The checker queries a cloud body one link at a time (the link last found too close
    first): on random configurations it must agree with one whole-body query, whichever
    link is the one too close."""
    panda = panda_in_new_client()
    try:
        wall = cloud_obstacle(panda.client, _box_surface([0.0, 0.45, 0.55], [0.3, 0.03, 0.3]))
        margin = 0.01
        free = CollisionChecker(panda)  # limits and self-collision alone
        checker = CollisionChecker(panda, [wall], margin=margin)
        rng = np.random.default_rng(3)
        links: set[str] = set()
        verdicts = []
        for _ in range(300):
            q = rng.uniform(checker.lower, checker.upper)
            if not free.is_valid(q):
                continue
            reason = checker.collision(q)
            whole = panda.client.getClosestPoints(panda.body, wall, margin)
            expected_clear = not any(pt[8] < margin for pt in whole)
            assert (reason is None) == expected_clear, reason
            verdicts.append(expected_clear)
            if reason is not None:
                links.add(reason.split()[0])
        assert any(verdicts) and not all(verdicts)
        assert len(links) >= 3  # the hand, the forearm, the upper arm ... each found
    finally:
        panda.client.disconnect()
