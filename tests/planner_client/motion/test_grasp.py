"""Grasps of boxes: sampling (top / side, widths, determinism), frames, and checked
pre-grasp / approach / grasp configurations on a table, and place configurations."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pybullet as p
import pytest

from planner_client.motion import (
    MAX_GRASP_WIDTH,
    Attachment,
    CollisionChecker,
    Grasp,
    grasp_configs,
    hand_pose,
    object_in_hand,
    orientation_error,
    place_configs,
    pregrasp_pose,
    sample_grasps,
)
from planner_client.motion.collision import _pose_matrix
from sim.robot.panda import Panda, panda_in_new_client

TABLE_TOP = 0.45


def _quat_yaw(yaw: float) -> list[float]:
    return [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]


@pytest.fixture(scope="module")
def world() -> Iterator[dict[str, Any]]:
    """A Panda and a table whose top is at z = 0.45, in front of the robot."""
    panda = panda_in_new_client()
    c = panda.client
    try:
        col = c.createCollisionShape(p.GEOM_BOX, halfExtents=[0.8, 0.4, TABLE_TOP / 2])
        table = c.createMultiBody(0, col, basePosition=[0, 0.85, TABLE_TOP / 2])
        yield {"panda": panda, "table": table}
    finally:
        c.disconnect()


def _add_box(panda: Panda, size: tuple[float, ...], pose: np.ndarray) -> int:
    c = panda.client
    col = c.createCollisionShape(p.GEOM_BOX, halfExtents=[s / 2 for s in size])
    return int(c.createMultiBody(0, col, basePosition=pose[:3], baseOrientation=pose[3:]))


def _ee(panda: Panda, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    panda.set_config(q[0], q[1:])
    return panda.ee_pose()


# -- sampling -------------------------------------------------------------------------------
def test_grasps_are_seeded_and_consistent() -> None:
    size = (0.04, 0.06, 0.07)
    a = list(itertools.islice(sample_grasps(size, np.random.default_rng(3)), 24))
    b = list(itertools.islice(sample_grasps(size, np.random.default_rng(3)), 24))
    assert a == b
    assert {g.kind for g in a} == {"top", "side"}
    for g in a:
        m = g.matrix
        np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-9)
        assert np.linalg.det(m[:3, :3]) == pytest.approx(1.0)
        np.testing.assert_allclose(m[:3, 2], g.approach, atol=1e-9)  # z is the approach
        closing = np.abs(m[:3, 1])
        assert closing[2] == pytest.approx(0.0)  # the fingers close horizontally
        assert g.width == pytest.approx(float(closing @ size))  # the extent across them
        assert g.width <= MAX_GRASP_WIDTH
        assert g.finger_open == pytest.approx(min(0.04, g.width / 2 + 0.005))
        if g.kind == "top":
            np.testing.assert_allclose(g.approach, [0, 0, -1])
            assert 0 < size[2] / 2 - g.position[2] < 0.03  # pads inside, palm above the top
        else:
            assert g.approach[2] == pytest.approx(0.0)
            assert abs(np.dot(g.approach, size)) in (pytest.approx(0.04), pytest.approx(0.06))
    # both half turns of each top grasp appear in a round
    tops = {tuple(np.round(g.matrix[:3, 1], 6)) for g in a if g.kind == "top"}
    assert len(tops) == 4  # +-x and +-y closing axes: both sides fit the hand


def test_only_the_narrow_side_is_grasped_when_the_other_is_too_wide() -> None:
    size = (0.05, 0.09, 0.06)
    gs = list(itertools.islice(sample_grasps(size, np.random.default_rng(0)), 12))
    assert gs and all(g.width == pytest.approx(0.05) for g in gs)
    assert {g.kind for g in gs} == {"top", "side"}
    assert all(abs(g.approach[1]) == pytest.approx(1.0) for g in gs if g.kind == "side")


def test_a_box_too_wide_for_the_hand_has_no_grasp(world: dict[str, Any]) -> None:
    assert next(sample_grasps((0.085, 0.1, 0.05), np.random.default_rng(0)), None) is None
    # a grasp wider than the hand opens is refused by grasp_configs too
    g = Grasp("top", (0.0, 0.0, 0.01), (1.0, 0.0, 0.0, 0.0), 0.085, (0.0, 0.0, -1.0))
    pose = np.r_[0.3, 0.55, TABLE_TOP + 0.025, _quat_yaw(0.0)]
    rng = np.random.default_rng(0)
    assert grasp_configs(world["panda"], pose, (0.085, 0.1, 0.05), g, rng) is None


def test_bad_arguments_are_refused() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="kinds"):
        next(sample_grasps((0.04, 0.04, 0.04), rng, kinds=("pinch",)))
    with pytest.raises(ValueError, match="size"):
        next(sample_grasps((0.04, -0.04, 0.04), rng))
    g = next(sample_grasps((0.04, 0.04, 0.04), rng))
    with pytest.raises(ValueError, match="box pose"):
        hand_pose([0.0, 0.0, 0.0], g)


def test_hand_pose_object_in_hand_and_pregrasp_agree() -> None:
    rng = np.random.default_rng(1)
    box = np.r_[0.2, 0.6, 0.5, _quat_yaw(0.7)]
    t_box = _pose_matrix(box[:3], box[3:])
    for g in itertools.islice(sample_grasps((0.05, 0.04, 0.08), rng), 12):
        pos, quat = hand_pose(box, g)
        t_hand = _pose_matrix(pos, quat)
        np.testing.assert_allclose(t_hand @ object_in_hand(g), t_box, atol=1e-9)
        pre, pre_q = pregrasp_pose(box, g)
        np.testing.assert_allclose(pre_q, quat)
        # the pre-grasp lies back along the approach, the grasp frame's z axis
        np.testing.assert_allclose(pos - pre, g.pregrasp_offset * t_hand[:3, 2], atol=1e-9)


# -- configurations -------------------------------------------------------------------------
@pytest.mark.parametrize(
    "size, xy, yaw",
    [
        ((0.03, 0.03, 0.04), (0.3, 0.55), 0.3),
        ((0.05, 0.08, 0.06), (-0.25, 0.6), -1.0),
        ((0.07, 0.08, 0.08), (0.0, 0.62), 2.0),
        ((0.04, 0.06, 0.05), (0.5, 0.5), 0.0),
    ],
)
def test_top_grasps_of_3_to_8_cm_boxes_are_found_and_fk_checked(
    world: dict[str, Any], size: tuple[float, float, float], xy: tuple[float, float], yaw: float
) -> None:
    panda, table = world["panda"], world["table"]
    pose = np.r_[xy, TABLE_TOP + size[2] / 2, _quat_yaw(yaw)]
    box = _add_box(panda, size, pose)
    try:
        before = np.array([panda.get_joint(n) for n in panda.movable])
        rng = np.random.default_rng(0)
        found = None
        for g in itertools.islice(sample_grasps(size, rng, kinds=("top",)), 8):
            found = grasp_configs(panda, pose, size, g, rng, [table, box], 0.01, box_body=box)
            if found is not None:
                break
        np.testing.assert_array_equal([panda.get_joint(n) for n in panda.movable], before)
        assert found is not None
        gc = found
        # forward kinematics reaches both poses
        for q, (pos, quat), tol in (
            (gc.q_pregrasp, gc.pregrasp_pose, 0.005),
            (gc.q_grasp, gc.grasp_pose, 0.002),
        ):
            x, o = _ee(panda, q)
            assert np.linalg.norm(x - pos) < tol
            assert orientation_error(o, quat) < 0.05
        np.testing.assert_allclose(gc.grasp_pose[0], hand_pose(pose, gc.grasp)[0])
        # the approach is a straight line within 5 mm, from the pre-grasp to the grasp
        path = gc.approach
        np.testing.assert_array_equal(path[0], gc.q_pregrasp)
        np.testing.assert_array_equal(path[-1], gc.q_grasp)
        a, b = gc.pregrasp_pose[0], gc.grasp_pose[0]
        for q in path:
            x, _ = _ee(panda, q)
            t = np.clip(np.dot(x - a, b - a) / np.dot(b - a, b - a), 0, 1)
            assert np.linalg.norm(x - (a + t * (b - a))) < 0.005
        # collision-free with the fingers open; the table keeps its margin all the way
        for n in ("panda_finger_joint1", "panda_finger_joint2"):
            panda.set_joint(n, gc.finger_open)
        assert gc.finger_open > gc.finger_closed == pytest.approx(gc.grasp.width / 2)
        table_check = CollisionChecker(panda, [table], 0.01)
        assert all(table_check.is_valid(q) for q in path)
        assert CollisionChecker(panda, [table, box], 0.01).is_valid(gc.q_pregrasp)
        # at the grasp the open fingers straddle the box without entering it
        panda.set_config(gc.q_grasp[0], gc.q_grasp[1:])
        assert min(pt[8] for pt in panda.client.getClosestPoints(panda.body, box, 0.05)) > -1e-3
    finally:
        panda.set_config(0.0, [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785], 0.04)
        panda.client.removeBody(box)


def test_grasp_configs_are_seeded(world: dict[str, Any]) -> None:
    panda, table = world["panda"], world["table"]
    size, pose = (0.04, 0.05, 0.06), np.r_[0.2, 0.58, TABLE_TOP + 0.03, _quat_yaw(0.4)]
    box = _add_box(panda, size, pose)
    try:
        runs = []
        for _ in range(2):
            rng = np.random.default_rng(5)
            g = next(sample_grasps(size, rng, kinds=("top",)))
            runs.append(grasp_configs(panda, pose, size, g, rng, [table, box], box_body=box))
        assert runs[0] is not None and runs[1] is not None
        np.testing.assert_array_equal(runs[0].approach, runs[1].approach)
    finally:
        panda.client.removeBody(box)


def test_place_configs_lower_the_held_box_onto_the_table(world: dict[str, Any]) -> None:
    panda, table = world["panda"], world["table"]
    size = (0.04, 0.05, 0.06)
    rng = np.random.default_rng(2)
    g = next(sample_grasps(size, rng, kinds=("top",)))
    att = Attachment(in_hand=object_in_hand(g), size=size, finger=g.finger_closed)
    target = np.r_[-0.3, 0.6, TABLE_TOP + size[2] / 2 + 0.004, _quat_yaw(1.2)]
    n_bodies = panda.client.getNumBodies()
    pc = place_configs(panda, target, g, att, rng, [table], 0.01, support=table)
    assert panda.client.getNumBodies() == n_bodies  # the checkers' boxes are gone
    assert pc is not None
    x, _ = _ee(panda, pc.q_place)
    assert np.linalg.norm(x - hand_pose(target, g)[0]) < 0.002
    x, _ = _ee(panda, pc.q_preplace)
    assert x[2] - hand_pose(target, g)[0][2] == pytest.approx(0.1, abs=0.005)
    # held box clear of the table by the margin at the pre-place, touching at most at the end
    with CollisionChecker(panda, [table], 0.01, att) as checker:
        assert checker.is_valid(pc.q_preplace)
        assert not checker.is_valid(pc.q_place)  # 4 mm above the table: inside the margin
