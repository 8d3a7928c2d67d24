"""Panda on the rail (joints by name, self-collision) and task scenes."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from sim.objects.assets import get_assets
from sim.robot.gripper import TIP_RADIUS
from sim.robot.panda import (
    ARM_JOINTS,
    HAND_HALF_WIDTH,
    HOME,
    RAIL_JOINT,
    TOOL_LINK,
    TOOL_LINKS,
    TOOL_MOUNT_Z,
    TOOL_REACH,
    TOOL_SHAFT_RADIUS,
    TOOL_TIP_LINK,
    panda_in_new_client,
)
from sim.scene import MICROWAVE_XY, build_scene, nominal_yaw, sample_scene
from sim.world import get_world


def test_panda_rail_and_self_collision() -> None:
    r = panda_in_new_client()
    try:
        assert set(ARM_JOINTS) | {RAIL_JOINT} <= set(r.joint)
        assert r.self_collisions() == []  # home pose is collision-free
        x0 = r.ee_pose()[0]
        r.set_joint(RAIL_JOINT, 0.4)
        x1 = r.ee_pose()[0]
        np.testing.assert_allclose(x1 - x0, [0.4, 0.0, 0.0], atol=1e-6)  # rail moves along X
        r.set_config(0.0, [0.0, 1.5, 0.0, -3.0, 0.0, 3.7, 0.0])  # folded onto its base
        assert r.self_collisions()
        r.set_config(0.0, HOME)
        q = r.ik(np.array([0.2, 0.55, 0.8]))
        r.set_config(q[0], q[1:])
        assert np.linalg.norm(r.ee_pose()[0] - [0.2, 0.55, 0.8]) < 0.01
        with pytest.raises(ValueError, match="no joint named"):
            r.set_joint("elbow", 0.0)
    finally:
        r.client.disconnect()


def test_push_tool_on_the_hand() -> None:
    """The tip frame sits where documented: TOOL_REACH beyond the hand's side face along the
    hand's -y, at hand height TOOL_MOUNT_Z, z along the tool, x along the fingers; the tip
    is a sphere as large as the floating tool, the shaft thin; HOME is collision-free with
    the tool, and Panda.ik can aim the tip."""
    r = panda_in_new_client()
    try:
        c = r.client
        assert r.self_collisions() == []
        hand_pos, hand_orn = r.ee_pose("panda_hand")
        hand = np.array(c.getMatrixFromQuaternion(hand_orn)).reshape(3, 3)
        tip_pos, tip_orn = r.ee_pose(TOOL_TIP_LINK)
        tip = np.array(c.getMatrixFromQuaternion(tip_orn)).reshape(3, 3)
        np.testing.assert_allclose(
            hand.T @ (tip_pos - hand_pos),
            [0, -(HAND_HALF_WIDTH + TOOL_REACH), TOOL_MOUNT_Z],
            atol=1e-6,
        )
        assert 0.10 <= TOOL_REACH <= 0.15
        np.testing.assert_allclose(tip[:, 2], -hand[:, 1], atol=1e-6)  # along the tool
        np.testing.assert_allclose(tip[:, 0], hand[:, 2], atol=1e-6)  # the fingers' way
        (sphere,) = c.getCollisionShapeData(r.body, r.link[TOOL_TIP_LINK])
        assert sphere[2] == p.GEOM_SPHERE and abs(sphere[3][0] - TIP_RADIUS) < 1e-9
        (shaft,) = c.getCollisionShapeData(r.body, r.link[TOOL_LINK])
        assert shaft[2] == p.GEOM_CAPSULE and abs(shaft[3][1] - TOOL_SHAFT_RADIUS) < 1e-9
        # the fingers close and open beside the tool without touching it
        for finger in (0.0, 0.04):
            r.set_config(0.0, HOME, finger)
            # (closed fingers touch each other by construction: sim.push.arm filters them)
            assert not [pair for pair in r.self_collisions() if set(pair) & set(TOOL_LINKS)]
        target = np.array([0.1, 0.6, 0.7])
        for _ in range(3):
            q = r.ik(target, link=TOOL_TIP_LINK)
            r.set_config(q[0], q[1:])
        assert np.linalg.norm(r.ee_pose(TOOL_TIP_LINK)[0] - target) < 0.01
        with pytest.raises(ValueError, match="no link named"):
            r.ee_pose("tool")
    finally:
        r.client.disconnect()


def test_scene_pose_ranges_and_build() -> None:
    a = get_assets("train", 2)[1]
    la = get_world().load(a)
    for seed in range(5):
        spec = sample_scene(a, np.random.default_rng(seed), n_obstacles=2, n_objects=2)
        pose = np.asarray(spec.object_pose)
        assert np.all(np.abs(pose[:2] - MICROWAVE_XY) <= 0.1 + 1e-9)
        yaw = 2 * math.atan2(pose[5], pose[6])
        dyaw = (yaw - nominal_yaw(la) + math.pi) % (2 * math.pi) - math.pi
        assert abs(dyaw) <= math.radians(20) + 1e-9
        assert len(spec.obstacles) == 2 and len(spec.objects) == 2
    built = build_scene(spec, with_robot=True)
    try:
        c = built.client
        for name, body in built.boxes.items():
            assert not any(
                pt[8] < -1e-4 for pt in c.getClosestPoints(body, built.microwave, 0.0)
            ), name
        assert built.robot is not None
    finally:
        built.client.disconnect()
