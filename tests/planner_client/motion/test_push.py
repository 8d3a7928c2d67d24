"""Tool waypoints -> Panda joint path (planner_client.motion.push): the IK chain of a
feasible scripted push puts the push tool's tip at the waypoints, a failing waypoint named
by index, a collision-free approach around the microwave, the push alone without the
approach, and input validation."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pybullet as p
import pytest

from planner_client.motion import path_is_valid
from planner_client.motion.push import (
    AUTO_ORDER,
    ORIENTATIONS,
    PushMotionConfig,
    plan_arm_push,
    push_direction,
    tool_quaternion,
)
from sim.push.arm import path_times, place_arm
from sim.robot.panda import HOME, TOOL_LINKS, TOOL_TIP_LINK
from sim.world import World
from tests.push_scenes import closing_push

CFG = PushMotionConfig(orientation="push/down", seed=0)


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
    assert plan.failure is None and plan.orientation == "push/down"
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
        st = c.getLinkState(panda.body, panda.link[TOOL_TIP_LINK], computeForwardKinematics=True)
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
        PushMotionConfig(orientation="push/push")  # the fingers cannot point along the tool
    for field in ("insertion", "approach_clearance", "arm_clearance", "approach_resolution"):
        with pytest.raises(ValueError, match=field):
            PushMotionConfig(**{field: -0.01})
    with pytest.raises(ValueError, match="orientation"):
        tool_quaternion("sideways", np.array([0.0, 1.0, 0.0]))


def test_push_alone_without_the_approach(scene: dict[str, Any], home: np.ndarray) -> None:
    """approach=False: the path starts at the first waypoint's configuration (a TAMP planner
    plans how to get there), with valid times; the same push rows as with the approach."""
    panda, wps, la = scene["panda"], scene["wps"], scene["la"]
    full = plan_arm_push(panda, wps, [la.body], CFG)
    alone = plan_arm_push(panda, wps, [la.body], CFG, approach=False)
    by_cfg = plan_arm_push(
        panda, wps, [la.body], PushMotionConfig(orientation="push/down", approach=False)
    )
    assert full.ok and alone.ok and by_cfg.ok, (alone.tried, by_cfg.tried)
    assert alone.push_start == 0 and alone.waypoint_rows[0] == 0
    assert alone.approach_time_s == 0.0
    np.testing.assert_array_equal(alone.path, full.path[full.push_start :])
    np.testing.assert_array_equal(by_cfg.path, alone.path)
    assert [r - full.push_start for r in full.waypoint_rows] == alone.waypoint_rows
    assert alone.times.shape == (len(alone.path),) and alone.times[0] == 0.0
    assert np.all(np.diff(alone.times) > 0)
    panda.set_config(alone.path[0][0], alone.path[0][1:])
    assert np.linalg.norm(panda.ee_pose(TOOL_TIP_LINK)[0] - wps[0]) <= CFG.pos_tol + 1e-9
    # the first waypoint's configuration still clears the object, as the approach's goal did
    assert path_is_valid(panda, alone.path[:1], [la.body], margin=CFG.approach_margin)
    panda.set_config(home[0], home[1:])
    # the push's own timing is kept: the same durations as after an approach
    np.testing.assert_allclose(
        alone.times, full.times[full.push_start :] - full.times[full.push_start], atol=1e-9
    )
    assert len(path_times(alone.path)) == len(alone.path)


def test_a_rejected_orientation_passes_to_the_next(scene: dict[str, Any], home: np.ndarray) -> None:
    """`accept` vets each orientation's push rows before its approach: rejecting the first
    one the auto order finds gives the next feasible one, with the rows `accept` saw."""
    panda, wps, la = scene["panda"], scene["wps"], scene["la"]
    auto = PushMotionConfig(seed=0)
    first = plan_arm_push(panda, wps, [la.body], auto, start=home)
    assert first.ok
    seen: list[np.ndarray] = []

    def not_first(rows: np.ndarray) -> bool:
        seen.append(rows)
        return len(seen) > 1

    other = plan_arm_push(panda, wps, [la.body], auto, start=home, accept=not_first)
    assert other.ok and other.orientation != first.orientation, other.tried
    assert other.tried[first.orientation].startswith("the push's rows were not accepted")
    np.testing.assert_allclose(seen[-1][-1], other.path[-1])  # the push it vetted ends the path
    none = plan_arm_push(panda, wps, [la.body], auto, start=home, accept=lambda rows: False)
    assert not none.ok and none.failure == "rejected"


def test_auto_tries_the_given_order(scene: dict[str, Any], home: np.ndarray) -> None:
    """`order` is the sequence "auto" tries: the orientation that wins in AUTO_ORDER, put
    last behind another feasible one, loses to it; a bad order is named."""
    panda, wps, la = scene["panda"], scene["wps"], scene["la"]
    first = plan_arm_push(panda, wps, [la.body], PushMotionConfig(seed=0), start=home)
    assert first.ok
    rest = tuple(o for o in AUTO_ORDER if o != first.orientation)
    later = plan_arm_push(
        panda, wps, [la.body], PushMotionConfig(seed=0, order=(*rest, first.orientation)),
        start=home,
    )  # fmt: skip
    assert later.ok and later.orientation != first.orientation, later.tried
    assert next(iter(later.tried)) == rest[0]
    with pytest.raises(ValueError, match="order"):
        PushMotionConfig(order=("push/down", "push/down"))
    with pytest.raises(ValueError, match="order"):
        PushMotionConfig(order=("sideways/down",))


def test_tool_orientations() -> None:
    """Every orientation is a rotation whose z (the tool) and x (the fingers) point as
    named; auto tries each one once."""
    u = np.array([0.6, 0.8, 0.0])
    left = np.array([-0.8, 0.6, 0.0])
    named = {"push": u, "back": -u, "left": left, "right": -left,
             "up": np.array([0.0, 0.0, 1.0]), "down": np.array([0.0, 0.0, -1.0])}  # fmt: skip
    axes = {"push": u, "side+": left, "side-": -left, "down": named["down"]}
    for name in ORIENTATIONS:
        q = tool_quaternion(name, u)
        r = np.array(p.getMatrixFromQuaternion(q.tolist())).reshape(3, 3)
        axis, fingers = name.split("/")
        np.testing.assert_allclose(r[:, 2], axes[axis], atol=1e-9)
        np.testing.assert_allclose(r[:, 0], named[fingers], atol=1e-9)
    assert sorted(AUTO_ORDER) == sorted(set(AUTO_ORDER)) and set(AUTO_ORDER) <= set(ORIENTATIONS)
    # the main motion leaves out the pre-contact first and the retreat last waypoints
    wps = np.array([[0, 0, 0.5], [0, 0.1, 0.5], [0.1, 0.1, 0.5], [0.2, 0.1, 0.5], [0, 0, 0.5]])
    np.testing.assert_allclose(push_direction(wps), [1.0, 0.0, 0.0])


def test_approach_ends_straight_along_the_tool(scene: dict[str, Any], home: np.ndarray) -> None:
    """The approach's planned part keeps approach_clearance; its straight end descends from
    above the object (when it can) and slides the tip along the tool axis into the first
    waypoint at the push's orientation; the arm behind the wrist keeps arm_clearance."""
    panda, wps, la = scene["panda"], scene["wps"], scene["la"]
    plan = plan_arm_push(panda, wps, [la.body], CFG)
    assert plan.ok and plan.approach in ("descent", "insertion"), plan.tried
    assert 0 < plan.straight_start < plan.push_start
    assert path_is_valid(
        panda, plan.path[: plan.straight_start + 1], [la.body], margin=CFG.approach_clearance
    )
    axis = np.array(p.getMatrixFromQuaternion(plan.quaternion.tolist())).reshape(3, 3)[:, 2]
    pre = wps[0] - CFG.insertion * axis
    tips = []
    for q in plan.path[plan.straight_start : plan.push_start + 1]:
        panda.set_config(q[0], q[1:])
        tip, orn = panda.ee_pose(TOOL_TIP_LINK)
        assert np.dot(orn, plan.quaternion) ** 2 > 0.99  # the push's orientation throughout
        tips.append(tip)
    tips_a = np.asarray(tips)
    # the insertion: along the tool axis, within max_deviation of the line into the waypoint
    k0 = int(np.argmin(np.linalg.norm(tips_a - pre, axis=1)))  # where the descent ends
    assert np.linalg.norm(tips_a[k0] - pre) <= CFG.pos_tol + 1e-9
    ins = tips_a[k0:]
    assert len(ins) >= 2
    seg = wps[0] - pre
    t = np.clip((ins - pre) @ seg / (seg @ seg), 0.0, 1.0)
    off = np.linalg.norm(ins - (pre + t[:, None] * seg), axis=1)
    assert np.max(off) <= CFG.max_deviation + 1e-9
    if plan.approach == "descent":  # straight down onto the insertion's start
        assert CFG.descent_clearance is not None
        top = panda.client.getAABB(la.body)[1][2] + CFG.descent_clearance
        assert abs(tips_a[0][2] - top) < 0.01 and top > pre[2]
        np.testing.assert_allclose(tips_a[0][:2], pre[:2], atol=0.006)
    panda.set_config(plan.path[plan.push_start][0], plan.path[plan.push_start][1:])
    hand_side = {panda.link[n] for n in ("panda_hand", "panda_leftfinger", "panda_rightfinger")}
    hand_side |= {panda.link[n] for n in TOOL_LINKS}
    close = panda.client.getClosestPoints(panda.body, la.body, CFG.arm_clearance)
    assert all(pt[3] in hand_side for pt in close if pt[8] < CFG.arm_clearance)
    panda.set_config(home[0], home[1:])
