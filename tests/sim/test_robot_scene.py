"""Panda on the rail (joints by name, self-collision) and task scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.objects.assets import get_assets
from sim.robot.panda import ARM_JOINTS, HOME, RAIL_JOINT, panda_in_new_client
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
