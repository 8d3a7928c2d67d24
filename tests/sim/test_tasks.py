"""The Table III tasks: each seeded instance has the property its task is about, and the
judge reads the goal off ground truth."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from sim.dataset.labels import box_intersects  # noqa: E402
from sim.objects.urdf_asset import ArticulatedAsset  # noqa: E402
from sim.scene import build_scene  # noqa: E402
from sim.tasks import (  # noqa: E402
    START_CLEARANCE,
    TASKS,
    closed_bounds,
    judge,
    sample_task,
)
from sim.world import get_world  # noqa: E402


def _hits_at(task, angles) -> list[bool]:
    asset = ArticulatedAsset.from_dict(dict(task.scene.asset))
    world = get_world()
    la = world.activate(asset, np.asarray(task.scene.object_pose), 0.0)
    b = task.boxes[0]
    q = b.pose[3:]
    yaw = 2 * np.arctan2(q[2], q[3])
    out = []
    for a in angles:
        world.set_angle(la, float(a))
        out.append(box_intersects(world, la, np.asarray(b.pose[:3]), yaw, np.asarray(b.size)))
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_each_task_has_its_property(seed: int) -> None:
    for name in TASKS:
        task = sample_task(name, seed)
        theta = task.scene.door_angle
        assert len(task.boxes) == 1
        assert _hits_at(task, [theta]) == [False]  # nothing starts in collision
        below = np.linspace(0.0, theta - 0.05, 10)
        above = np.linspace(theta + 0.05, 1.57, 10)
        if name == "close":  # the obstacle blocks closing
            assert any(_hits_at(task, below)) and task.goal_stowed == []
        elif name == "stow-close":  # the object blocks nothing
            assert not any(_hits_at(task, [*below, *above]))
            assert task.goal_stowed == ["object_0"]
        else:  # the larger object stands where the door opens
            assert any(_hits_at(task, above)) and task.goal_stowed == ["object_0"]


def test_tasks_are_seeded_and_checked() -> None:
    a, b = sample_task("stow-close-b", 3), sample_task("stow-close-b", 3)
    assert a.to_dict() == b.to_dict()
    assert sample_task("stow-close-b", 4).to_dict() != a.to_dict()
    with pytest.raises(ValueError, match="unknown task 'open'"):
        sample_task("open", 0)


def test_the_robot_starts_clear_of_the_object() -> None:
    task = sample_task("close", 2)
    built = build_scene(task.scene, with_robot=True, rail_x=task.rail_x)
    try:
        assert not built.client.getClosestPoints(
            built.robot.body, built.microwave, START_CLEARANCE - 1e-3
        )
    finally:
        built.client.disconnect()


def test_judge_reads_the_goal_off_ground_truth() -> None:
    task = sample_task("stow-close", 0)
    asset = ArticulatedAsset.from_dict(dict(task.scene.asset))
    lo, hi = closed_bounds(asset)
    pose = np.asarray(task.scene.object_pose)
    # the cavity's middle, in the object's frame, to the world
    from sim.world import quat_to_matrix

    mid = quat_to_matrix(pose[3:]) @ ((lo + hi) / 2) + pose[:3]
    inside = np.array([*mid, 0, 0, 0, 1.0])
    on_table = np.asarray(task.boxes[0].pose)
    fallen = on_table.copy()
    fallen[2] = 0.02
    ok = judge(task, 0.05, {"object_0": inside})
    assert ok.success and ok.stowed == {"object_0": True} and ok.door_closed
    assert not judge(task, 0.3, {"object_0": inside}).success  # door not closed
    not_stowed = judge(task, 0.05, {"object_0": on_table})
    assert not not_stowed.success and not_stowed.stowed == {"object_0": False}
    assert judge(task, 0.05, {"object_0": fallen}).off_table == ["object_0"]
