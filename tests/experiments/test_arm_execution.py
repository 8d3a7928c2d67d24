"""experiments.arm_execution: a sampled push executed by the Panda, or left unexecuted with
the arm parked when it cannot be planned."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.arm_execution import (
    arm_failures,
    arm_fallbacks,
    check_executor,
    execute_with_arm,
    release_arm,
)
from planner_client.motion.push import ORIENTATIONS
from sim.perception.observe import observe
from sim.push.arm import _ARMS
from sim.world import get_world
from tests.push_scenes import closing_push


def _parked(world) -> bool:  # type: ignore[no-untyped-def]
    base = world.client.getBasePositionAndOrientation(_ARMS[world].body)[0]
    return bool(np.linalg.norm(base) > 100)


def _closing_push():  # type: ignore[no-untyped-def]
    world = get_world()
    s = closing_push(world)
    return world, s["asset"], s["pose"], s["wps"]


def test_push_executed_or_left_with_the_arm_parked() -> None:
    world, asset, pose, wps = _closing_push()
    try:
        done = execute_with_arm(asset, pose, 1.0, wps)
        assert done["arm_failure"] is None and done["start_reachable"] and done["contact"]
        assert done["final_angle"] < 0.7 and _parked(world)
        # the push tool (and the hand it is on) pushed: no other link touched the door
        assert done["arm_unexpected_links"] == []
        assert done["arm_orientation"] in ORIENTATIONS
        # 2 m above the object: no IK; the door stays, the arm goes back out of view
        fail = execute_with_arm(asset, pose, 1.0, wps + np.array([0.0, 0.0, 2.0]))
        assert fail["arm_failure"] == "ik" and not fail["start_reachable"]
        assert fail["final_angle"] == 1.0 and not fail["contact"] and _parked(world)
        assert arm_failures([done, fail]) == {"ik": 1}
        assert done["arm_choice"] == 0 and fail["arm_choice"] is None
    finally:
        release_arm()
    assert world not in _ARMS
    with pytest.raises(ValueError, match="executor"):
        check_executor("gripper")


def test_the_arm_falls_back_on_the_next_candidate_planned_around_the_observed_cloud() -> None:
    """Candidates in order of preference: the arm skips the one it cannot plan and executes
    the next; planned around the partial cloud it observed, the closing push still closes
    the door under physics; bad candidate arrays are refused by name."""
    world, asset, pose, wps = _closing_push()
    cloud = observe(asset, pose, 1.0, viewpoint=0, n_points=1024, seed=0)
    try:
        cands = np.stack([wps + np.array([0.0, 0.0, 2.0]), wps])
        r = execute_with_arm(asset, pose, 1.0, cands, cloud=cloud)
        assert r["arm_choice"] == 1 and r["arm_tried"] == 2 and r["arm_failure"] is None
        assert r["start_reachable"] and r["contact"] and r["final_angle"] < 0.7
        assert _parked(world)
        assert arm_fallbacks([r, {"arm_choice": 0}, {"arm_choice": None}]) == 1
        # the cloud's obstacle body is gone again: the world holds what it held before
        n = world.client.getNumBodies()
        execute_with_arm(asset, pose, 1.0, cands[:1], cloud=cloud)
        assert world.client.getNumBodies() == n
        with pytest.raises(ValueError, match="q must be"):
            execute_with_arm(asset, pose, 1.0, np.zeros((0, 7, 3)))
    finally:
        release_arm()
