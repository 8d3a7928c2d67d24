"""External URDF (hand-written, not from the generator): detection, angle mapping, clouds,
pushes."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest

from sim.objects.urdf_asset import load_urdf_asset
from sim.perception.observe import full_cloud, observe
from sim.push.execute import execute_waypoints
from sim.push.scripted import plan_push
from sim.scene import sample_object_pose
from sim.world import get_world


def test_door_joint_autodetected_and_mapped(cabinet_urdf: Path) -> None:
    a = load_urdf_asset(str(cabinet_urdf))
    assert a.door_joint == "leaf_hinge" and a.door_link == "leaf"
    assert a.closed_at == "upper" and a.sign == -1.0  # closed is the upper limit 0
    assert a.joint_from_angle(0.0) == 0.0
    assert a.joint_from_angle(1.0) == pytest.approx(-1.0)
    assert a.angle_from_joint(-0.5) == pytest.approx(0.5)
    assert a.theta_max == pytest.approx(1.65)
    assert a.door_friction == pytest.approx(0.12)


def test_named_joint_and_bad_names(cabinet_urdf: Path) -> None:
    assert load_urdf_asset(str(cabinet_urdf), door_joint="leaf_hinge").door_joint == "leaf_hinge"
    with pytest.raises(ValueError, match="door_joint"):
        load_urdf_asset(str(cabinet_urdf), door_joint="nope")
    with pytest.raises(ValueError, match="prismatic"):
        load_urdf_asset(str(cabinet_urdf), door_joint="button_slide")
    with pytest.raises(ValueError, match="urdf_path"):
        load_urdf_asset(str(cabinet_urdf.parent / "missing.urdf"))


def test_several_revolute_joints_pick_largest(
    tmp_path: Path, cabinet_urdf: Path, cabinet_text: str, caplog: pytest.LogCaptureFixture
) -> None:
    text = cabinet_text.replace(
        'name="button_slide" type="prismatic"', 'name="dial" type="revolute"'
    )
    (tmp_path / "door.obj").write_text((cabinet_urdf.parent / "door.obj").read_text())
    path = tmp_path / "two.urdf"
    path.write_text(text)
    with caplog.at_level(logging.WARNING):
        a = load_urdf_asset(str(path))
    assert a.door_joint == "leaf_hinge" and "revolute joints" in caplog.text
    assert load_urdf_asset(str(path), door_joint="dial").door_joint == "dial"


def test_no_revolute_joint(tmp_path: Path) -> None:
    path = tmp_path / "box.urdf"
    path.write_text(
        '<robot name="b"><link name="a"><collision><geometry><box size="1 1 1"/>'
        "</geometry></collision></link></robot>"
    )
    with pytest.raises(ValueError, match="no revolute"):
        load_urdf_asset(str(path))


def test_external_door_model_is_found_numerically(cabinet_urdf: Path) -> None:
    a = load_urdf_asset(str(cabinet_urdf))
    la = get_world().load(a)
    # front of this cabinet is +y of its own frame; its bottom is 0.15 below the base frame
    assert la.front_local @ np.array([0, 1, 0]) > 0.99
    assert la.bottom_local_z == pytest.approx(-0.15, abs=2e-3)
    assert la.door_rvh[:, 0].max() == pytest.approx(0.4, abs=0.01)  # door length


def test_external_clouds_lie_on_object(cabinet_urdf: Path, surface, nearest) -> None:  # type: ignore[no-untyped-def]
    a = load_urdf_asset(str(cabinet_urdf))
    pose = sample_object_pose(get_world().load(a), np.random.default_rng(3))
    for angle in (0.0, 0.7, 1.4):
        pc = observe(a, pose, angle, viewpoint=5, n_points=512, degrade=False)
        assert pc.shape == (512, 3) and pc.dtype == np.float32
        dense = surface(a, pose, angle)
        assert np.quantile(nearest(pc, dense), 0.95) < 0.006
        full = full_cloud(a, pose, angle, n_points=1024, seed=1)
        assert full.shape == (1024, 3) and nearest(full, dense).max() < 0.01


@pytest.mark.parametrize(("start", "target"), [(1.3, 0.0), (0.4, 1.45), (1.0, 0.5)])
def test_external_pushes(cabinet_urdf: Path, start: float, target: float) -> None:
    a = load_urdf_asset(str(cabinet_urdf))
    world = get_world()
    la = world.load(a)
    pose = sample_object_pose(la, np.random.default_rng(0))
    world.activate(a, pose, start)
    plan = plan_push(
        world, la, start, target, np.random.default_rng(1), radius_frac=0.8, height_frac=0.5
    )
    res = execute_waypoints(a, pose, start, plan.waypoints)
    assert res.stable and not res.start_in_collision
    assert abs(res.states[7] - target) < 0.1 + 0.1 * abs(target - start)
    # the underlying joint moved the other way round (closed at the upper limit)
    q = world.client.getJointState(la.body, la.door_index)[0]
    assert q <= 1e-6 and math.isclose(-q, world.get_angle(la), abs_tol=1e-9)
