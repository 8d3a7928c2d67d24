"""Tool waypoints -> Panda joint path (planner_client.motion.push): the IK chain of a
feasible scripted push, a failing waypoint named by index, a collision-free approach around
the microwave, and input validation."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from planner_client.motion import path_is_valid
from planner_client.motion.push import PushMotionConfig, grasp_quaternion, plan_arm_push
from sim.push.arm import place_arm
from sim.robot.panda import EE_LINK, HOME
from sim.world import World
from tests.push_scenes import closing_push

CFG = PushMotionConfig(orientation="push", seed=0)


@pytest.fixture(scope="module")
def scene() -> Iterator[dict[str, Any]]:
    world = World()
    try:
        s = closing_push(world)
        panda = place_arm(world)
        yield {"world": world, "la": s["la"], "pose": s["pose"], "panda": panda, "wps": s["wps"]}
    finally:
        world.client.disconnect()


@pytest.fixture
def home(scene: dict[str, Any]) -> np.ndarray:
    scene["panda"].set_config(float(scene["pose"][0]), HOME, 0.0)
    q: np.ndarray = scene["panda"].config()
    return q


def test_feasible_push_chain(scene: dict[str, Any], home: np.ndarray) -> None:
    panda, wps = scene["panda"], scene["wps"]
    plan = plan_arm_push(panda, wps, [scene["la"].body], CFG)
    assert plan.ok, plan.tried
    assert plan.failure is None and plan.orientation == "push"
    assert plan.max_deviation <= CFG.max_deviation
    assert np.array_equal(plan.path[0], home)  # starts where the robot is
    assert np.array_equal(panda.config(), home)  # and leaves it there
    assert len(plan.waypoint_rows) == len(wps) and plan.waypoint_rows[0] == plan.push_start
    assert plan.times.shape == (len(plan.path),) and np.all(np.diff(plan.times) > 0)
    push = plan.path[plan.push_start :]
    assert np.max(np.abs(np.diff(push, axis=0))) <= CFG.push_resolution + 1e-9
    c = panda.client
    for i, row in enumerate(plan.waypoint_rows):
        panda.set_config(plan.path[row][0], plan.path[row][1:])
        st = c.getLinkState(panda.body, panda.link[EE_LINK], computeForwardKinematics=True)
        assert np.linalg.norm(np.asarray(st[4]) - wps[i]) <= CFG.pos_tol + 1e-9
        assert np.dot(np.asarray(st[5]), plan.quaternion) ** 2 > 0.99  # fixed orientation


def test_unreachable_waypoint_named(scene: dict[str, Any], home: np.ndarray) -> None:
    wps = scene["wps"].copy()
    wps[3] = [0.0, 2.5, 0.6]  # 2.5 m in front of the rail: out of reach
    plan = plan_arm_push(scene["panda"], wps, [scene["la"].body], CFG)
    assert not plan.ok and plan.failure == "ik"
    assert plan.failed_waypoint == 3 and "waypoint 3" in plan.reason
    assert plan.path.shape == (0, 8)
    assert np.array_equal(scene["panda"].config(), home)


def test_approach_clears_the_microwave(scene: dict[str, Any], home: np.ndarray) -> None:
    panda, la = scene["panda"], scene["la"]
    plan = plan_arm_push(panda, scene["wps"], [la.body], CFG)
    assert plan.ok, plan.tried
    approach = plan.path[: plan.push_start + 1]
    assert len(approach) >= 2
    assert path_is_valid(panda, approach, [la.body], margin=CFG.approach_margin)


def test_bad_waypoints_raise(scene: dict[str, Any], home: np.ndarray) -> None:
    panda = scene["panda"]
    for bad in (np.zeros((5, 2)), np.zeros(3), np.zeros((1, 3))):
        with pytest.raises(ValueError, match="waypoints"):
            plan_arm_push(panda, bad)
    nan = scene["wps"].copy()
    nan[2, 1] = np.nan
    with pytest.raises(ValueError, match="waypoints"):
        plan_arm_push(panda, nan)
    with pytest.raises(ValueError, match="start"):
        plan_arm_push(panda, scene["wps"], start=np.zeros(7))
    with pytest.raises(ValueError, match="orientation"):
        PushMotionConfig(orientation="sideways")
    with pytest.raises(ValueError, match="orientation"):
        grasp_quaternion("sideways", np.array([0.0, 1.0, 0.0]))
