"""Panda execution of joint paths (sim.push.arm): the push tool on the hand pushes a door
(its links expected contacts, its tip the recorded trace), the floating tool's results are
unchanged by the parked Panda, malformed input is refused."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from sim.push.arm import execute_arm_path, get_arm, park_arm, place_arm, unload_arm
from sim.push.execute import execute_loaded
from sim.robot.panda import TOOL_LINKS, TOOL_TIP_LINK, Panda
from sim.world import World
from tests.push_scenes import START, closing_push


def _quat(z: np.ndarray) -> np.ndarray:
    """xyzw of a tool tip frame pointing the tool (z) along horizontal `z`, the fingers (x)
    down."""
    x = np.array([0.0, 0.0, -1.0])
    r = np.stack([x, np.cross(z, x), z], axis=1)
    w = np.sqrt(max(1e-12, 1.0 + np.trace(r))) / 2
    return np.array(
        [
            (r[2, 1] - r[1, 2]) / (4 * w),
            (r[0, 2] - r[2, 0]) / (4 * w),
            (r[1, 0] - r[0, 1]) / (4 * w),
            w,
        ]
    )


def _joint_path(panda: Panda, wps: np.ndarray) -> np.ndarray:
    """Chained damped IK (no planner on the sim side), finely interpolated."""
    d = wps[-2] - wps[1]
    d[2] = 0.0
    orn = _quat(d / np.linalg.norm(d))
    qs, q = [], panda.config()
    for wp in wps:
        for _ in range(5):
            panda.set_config(q[0], q[1:])
            q = panda.ik(wp, orn, link=TOOL_TIP_LINK)
        panda.set_config(q[0], q[1:])
        assert np.linalg.norm(panda.ee_pose(TOOL_TIP_LINK)[0] - wp) < 0.01
        qs.append(q)
    rows = [qs[0]]
    for a, b in zip(qs[:-1], qs[1:], strict=True):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / 0.01)))
        rows += [a + (b - a) * k / n for k in range(1, n + 1)]
    return np.asarray(rows)


def _scene() -> dict[str, Any]:
    world = World()  # private client: no other test's bodies, no Panda yet
    return {"world": world, **closing_push(world)}


@pytest.fixture(scope="module")
def scene() -> Iterator[dict[str, Any]]:
    s = _scene()
    try:
        yield s
    finally:
        s["world"].client.disconnect()


def _float_push(s: dict[str, Any]) -> Any:
    s["world"].activate(s["asset"], s["pose"], START)
    return execute_loaded(s["world"], s["la"], START, s["wps"])


def _arm_path(s: dict[str, Any]) -> np.ndarray:
    panda = place_arm(s["world"])
    s["world"].activate(s["asset"], s["pose"], START)
    panda.set_config(float(s["pose"][0]), [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785], 0.0)
    path = _joint_path(panda, s["wps"])
    park_arm(s["world"])
    return path


def test_floating_tool_unchanged_by_parked_panda() -> None:
    scene = _scene()
    try:
        before = _float_push(scene)
        get_arm(scene["world"])
        with_panda = _float_push(scene)
        execute_arm_path(scene["world"], scene["la"], START, _arm_path(scene))  # used, parked
        after_use = _float_push(scene)
        unload_arm(scene["world"])
        unloaded = _float_push(scene)
    finally:
        scene["world"].client.disconnect()
    assert before.contact and abs(before.final_angle - START) > 0.3  # a real push
    for res in (with_panda, after_use, unloaded):
        assert res.final_angle == before.final_angle
        assert np.array_equal(res.states, before.states)
        assert np.array_equal(res.reached, before.reached)
        assert res.sim_steps == before.sim_steps and res.contact == before.contact


def test_the_tool_pushes_the_door(scene: dict[str, Any]) -> None:
    path = _arm_path(scene)
    res = execute_arm_path(scene["world"], scene["la"], START, path, record_trace=True)
    assert res.contact and res.stable
    assert set(TOOL_LINKS) & set(res.touched_links)
    assert res.unexpected_links == []  # the tool (and hand) are the expected contacts
    # the recorded trace is the tip's: it follows the tip waypoints
    assert res.ee_trace is not None and res.ee_trace.shape == (res.sim_steps, 3)
    assert np.linalg.norm(res.ee_trace[0] - scene["wps"][0]) < 0.01
    assert min(np.linalg.norm(res.ee_trace - scene["wps"][-2], axis=1)) < 0.02
    assert res.final_angle < START - 0.3  # closed most of the way towards TARGET
    assert len(res.angle_trace) == res.sim_steps
    assert res.max_tracking_error < 0.2
    # parked again afterwards: far from the object
    panda = get_arm(scene["world"])
    base = scene["world"].client.getBasePositionAndOrientation(panda.body)[0]
    assert np.linalg.norm(np.asarray(base)) > 100


def test_bad_input_raises(scene: dict[str, Any]) -> None:
    w, la = scene["world"], scene["la"]
    good = np.zeros((3, 8))
    for bad in (np.zeros((3, 7)), np.zeros(8), np.zeros((0, 8))):
        with pytest.raises(ValueError, match="path"):
            execute_arm_path(w, la, START, bad)
    nan = good.copy()
    nan[1, 2] = np.nan
    with pytest.raises(ValueError, match="path"):
        execute_arm_path(w, la, START, nan)
    with pytest.raises(ValueError, match="initial_angle"):
        execute_arm_path(w, la, float("nan"), good)
    with pytest.raises(ValueError, match="base_y"):
        execute_arm_path(w, la, START, good, base_y=float("inf"))
    with pytest.raises(ValueError, match="times"):
        execute_arm_path(w, la, START, good, times=np.array([0.0, 0.1]))
    with pytest.raises(ValueError, match="times"):
        execute_arm_path(w, la, START, good, times=np.array([0.0, 0.1, 0.1]))
    far = good.copy()
    far[:, 0] = 5.0
    with pytest.raises(ValueError, match="rail_joint"):
        execute_arm_path(w, la, START, far)
