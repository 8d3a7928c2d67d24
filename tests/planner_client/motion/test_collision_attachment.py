"""A box held in the hand: checked with the arm, planned around obstacles, and nothing of it
left behind in the client; without an attachment, planning is unchanged."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pybullet as p
import pytest

from planner_client.motion import (
    Attachment,
    CollisionChecker,
    MotionConfig,
    cartesian_path,
    path_is_valid,
    plan_motion,
    solve_ik,
)
from planner_client.motion.collision import _pose_matrix
from sim.robot.panda import Panda, panda_in_new_client
from tests.planner_client.motion.conftest import DOWN, box_body

HELD = (0.04, 0.04, 0.2)  # a tall box hanging 19 cm below the grasp target
IN_HAND = np.eye(4)
IN_HAND[2, 3] = 0.09  # grasp frame z points down: the box centre 9 cm below the fingertips
HAND_Z = 0.72
WALL_TOP = 0.6


@pytest.fixture(scope="module")
def held_scene() -> Iterator[dict[str, Any]]:
    """A low wall the empty hand passes over at z = 0.72 but a held tall box does not, and
    two hand poses either side of it found before the wall exists."""
    panda = panda_in_new_client()
    try:
        rng = np.random.default_rng(0)
        qa = solve_ik(panda, [-0.25, 0.5, HAND_Z], DOWN, rng=rng)
        assert qa is not None
        panda.set_config(qa[0], qa[1:])
        straight = cartesian_path(panda, qa, [0.25, 0.5, HAND_Z], DOWN, step=0.01)
        assert straight is not None
        wall = box_body(panda, [0.0, 0.5, WALL_TOP / 2], [0.02, 0.2, WALL_TOP / 2])
        yield {"panda": panda, "wall": wall, "qa": qa, "straight": straight}
    finally:
        panda.client.disconnect()


def _snapshot(panda: Panda) -> np.ndarray:
    return np.array([panda.get_joint(n) for n in panda.movable])


def _held_box_clearance(panda: Panda, path: np.ndarray, obstacle: int) -> float:
    """Independent check: a real box body put where the held box is, row by row."""
    c = panda.client
    col = c.createCollisionShape(p.GEOM_BOX, halfExtents=[s / 2 for s in HELD])
    probe = c.createMultiBody(0, col)
    try:
        d = np.inf
        for q in path:
            panda.set_config(q[0], q[1:])
            x, o = panda.ee_pose()
            t = _pose_matrix(x, o) @ IN_HAND
            pos, orn = c.multiplyTransforms(x, o, IN_HAND[:3, 3].tolist(), [0, 0, 0, 1])
            np.testing.assert_allclose(pos, t[:3, 3], atol=1e-6)  # PyBullet: float32
            c.resetBasePositionAndOrientation(probe, pos, orn)
            pts = c.getClosestPoints(probe, obstacle, 0.5)
            d = min(d, min(pt[8] for pt in pts))
        return float(d)
    finally:
        c.removeBody(probe)


def test_a_path_free_for_the_empty_hand_is_rejected_with_the_held_box(
    held_scene: dict[str, Any],
) -> None:
    panda, wall, straight = held_scene["panda"], held_scene["wall"], held_scene["straight"]
    att = Attachment(in_hand=IN_HAND, size=HELD)
    n_bodies = panda.client.getNumBodies()
    assert path_is_valid(panda, straight, [wall], margin=0.01)
    assert not path_is_valid(panda, straight, [wall], margin=0.01, attachment=att)
    assert panda.client.getNumBodies() == n_bodies  # the checker's collision box is gone
    assert _held_box_clearance(panda, straight, wall) < 0  # it really sweeps through the wall
    with CollisionChecker(panda, [wall], 0.01, att) as checker:
        reasons = [checker.collision(q) for q in straight]
    assert any(r is not None and r.startswith("held object collides with body") for r in reasons)


def test_plan_motion_carries_the_box_around_the_wall(held_scene: dict[str, Any]) -> None:
    panda, wall, straight = held_scene["panda"], held_scene["wall"], held_scene["straight"]
    att = Attachment(in_hand=IN_HAND, size=HELD, finger=0.02)
    before = _snapshot(panda)
    n_bodies = panda.client.getNumBodies()
    cfg = MotionConfig(seed=0, time_limit_s=10.0)
    plan = plan_motion(panda, straight[0], straight[-1], [wall], cfg, attachment=att)
    np.testing.assert_array_equal(_snapshot(panda), before)  # fingers included
    assert panda.client.getNumBodies() == n_bodies
    assert plan.solved, plan.reason
    assert path_is_valid(panda, plan.path, [wall], margin=0.01, attachment=att)
    assert _held_box_clearance(panda, plan.path, wall) > 0.005
    again = plan_motion(panda, straight[0], straight[-1], [wall], cfg, attachment=att)
    np.testing.assert_array_equal(plan.path, again.path)  # seeded


def test_without_attachment_planning_is_unchanged(held_scene: dict[str, Any]) -> None:
    panda, wall, straight = held_scene["panda"], held_scene["wall"], held_scene["straight"]
    cfg = MotionConfig(seed=4)
    a = plan_motion(panda, straight[0], straight[-1], [wall], cfg)
    b = plan_motion(panda, straight[0], straight[-1], [wall], cfg, attachment=None)
    assert a.solved and b.solved
    np.testing.assert_array_equal(a.path, b.path)


def test_the_held_box_must_not_touch_the_arm(held_scene: dict[str, Any]) -> None:
    panda, qa = held_scene["panda"], held_scene["qa"]
    # a box "held" 25 cm up the hand's z axis sits in the forearm
    up = np.eye(4)
    up[2, 3] = -0.25
    with CollisionChecker(panda, [], 0.0, Attachment(in_hand=up, size=(0.05, 0.05, 0.05))) as c:
        why = c.collision(qa)
    assert why is not None and why.startswith("held object collides with panda_link")
    # the hand and fingers around it are no collision
    with CollisionChecker(panda, [], 0.0, Attachment(in_hand=np.eye(4), size=(0.03,) * 3)) as c:
        assert c.is_valid(qa)


def test_an_attachment_body_moves_with_the_hand_and_is_put_back(
    held_scene: dict[str, Any],
) -> None:
    panda, wall, straight = held_scene["panda"], held_scene["wall"], held_scene["straight"]
    c = panda.client
    col = c.createCollisionShape(p.GEOM_BOX, halfExtents=[s / 2 for s in HELD])
    model = c.createMultiBody(0, col, basePosition=[0.6, 0.6, 0.55])
    try:
        att = Attachment(in_hand=IN_HAND, body=model)
        # listed among the obstacles too (the planner's world has it), it is skipped there
        assert not path_is_valid(panda, straight, [wall, model], margin=0.01, attachment=att)
        assert path_is_valid(panda, straight[:3], [wall, model], margin=0.01, attachment=att)
        pos, _ = c.getBasePositionAndOrientation(model)
        np.testing.assert_allclose(pos, [0.6, 0.6, 0.55])
        with CollisionChecker(panda, [wall], 0.01, att) as checker:
            checker.collision(straight[0])
            panda.set_config(straight[0][0], straight[0][1:])
            x, _ = panda.ee_pose()
            moved, _ = c.getBasePositionAndOrientation(model)
            np.testing.assert_allclose(moved, x + [0, 0, -0.09], atol=1e-6)
        np.testing.assert_allclose(c.getBasePositionAndOrientation(model)[0], [0.6, 0.6, 0.55])
    finally:
        c.removeBody(model)


def test_attachment_is_validated() -> None:
    with pytest.raises(ValueError, match="exactly one of size or body"):
        Attachment(in_hand=np.eye(4))
    with pytest.raises(ValueError, match="exactly one of size or body"):
        Attachment(in_hand=np.eye(4), size=(0.1, 0.1, 0.1), body=3)
    with pytest.raises(ValueError, match="4x4"):
        Attachment(in_hand=np.eye(3), size=(0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="orthonormal"):
        Attachment(in_hand=2 * np.eye(4), size=(0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="size"):
        Attachment(in_hand=np.eye(4), size=(0.1, 0.0, 0.1))
