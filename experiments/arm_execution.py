"""Executing a sampled push with the Panda instead of the floating tool (the paper's Table III
execution): `plan_arm_push` (checked IK of the push tool's tip over q_1..q_{T-1}, an approach
from the robot's home configuration around the object, ending in a descent and an insertion
along the tool) then `execute_arm_path` under physics. The waypoints are targets of the tip
of the thin tool on the hand (sim.robot.panda.TOOL_TIP_LINK), a sphere as large as the
floating tool's.

The tables plan around the *observed* partial cloud of the initial state, as the paper does
(planner_client.motion.cloud_obstacle); what the cloud does not show is free space to the
planner, and executing under physics is what tells. They hand over their candidates in
order of preference (the protocol's `fallbacks`, 8: each one it cannot plan costs IK over
every one of the 16 tool orientations, and up to 2 s of RRT per approach plan that fails),
and the arm executes the first it can plan: a sampler's best push is no use to an arm that
cannot get its tool where it starts. When none
can be planned nothing is executed: the door stays where it was, and the start counts as
unreachable. The scripted pusher's reference pushes are planned around the true body.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner_client.motion.cloud_obstacle import perceived_obstacle
from planner_client.motion.push import ArmPushPlan, PushMotionConfig, plan_arm_push
from sim.push.arm import (
    ARM_BASE_Y,
    ArmExecutionResult,
    execute_arm_path,
    park_arm,
    place_arm,
    unload_arm,
)
from sim.robot.panda import HOME, RAIL_LIMITS
from sim.world import get_world

EXECUTORS = ("tool", "arm")


def check_executor(executor: str) -> None:
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")


@dataclass
class ArmRun:
    """A push planned for the Panda and, when it could be planned, executed."""

    plan: ArmPushPlan  # the executed candidate's plan, else the first candidate's
    result: ArmExecutionResult | None  # None: not plannable, nothing executed
    exec_s: float  # wall time of the execution (nan when not executed)
    choice: int | None = 0  # which candidate was executed (None: none could be planned)
    tried: int = 1  # candidates planned for


def plan_and_execute(
    asset: Any,
    pose: np.ndarray,
    theta: float,
    q: np.ndarray,
    cfg: PushMotionConfig,
    cloud: np.ndarray | None = None,
) -> ArmRun:
    """The robot waits at home on its rail at the object's x; plan the push q [K, 3] with
    `cfg`, execute it if planned, park the arm either way. `q` may also be candidates
    [k, K, 3] in order of preference: the first the arm can plan is executed. Planned around
    the observed `cloud` [N, 3] when given, else around the object's true body."""
    cands = np.asarray(q, dtype=np.float64)
    cands = cands[None] if cands.ndim == 2 else cands
    if cands.ndim != 3 or len(cands) == 0:
        raise ValueError(f"q must be [K, 3] or [k, K, 3] with k >= 1, got shape {cands.shape}")
    world = get_world()
    la = world.activate(asset, pose, theta)
    panda = place_arm(world, ARM_BASE_Y)
    panda.set_config(float(np.clip(pose[0], *RAIL_LIMITS)), HOME, 0.0)
    plans: list[ArmPushPlan] = []
    with ExitStack() as stack:
        obstacles = (
            [la.body]
            if cloud is None
            else [stack.enter_context(perceived_obstacle(world.client, cloud))]
        )
        for c in cands:
            plans.append(plan_arm_push(panda, c, obstacles, cfg))
            if plans[-1].ok:
                break
    plan = plans[-1]
    if not plan.ok:
        # nothing moved; park the arm, or the next observation would see it
        park_arm(world)
        return ArmRun(plans[0], None, float("nan"), None, len(plans))
    t0 = time.perf_counter()
    res = execute_arm_path(world, la, theta, plan.path, base_y=ARM_BASE_Y, times=plan.times)
    return ArmRun(plan, res, time.perf_counter() - t0, len(plans) - 1, len(plans))


def execute_with_arm(
    asset: Any,
    pose: np.ndarray,
    theta: float,
    q: np.ndarray,
    seed: int = 0,
    cloud: np.ndarray | None = None,
) -> dict[str, Any]:
    """The keys of experiments.common.execute, plus the arm's: `arm_failure` (None, "ik",
    "deviation" or "approach"; the first candidate's when none could be planned),
    `arm_orientation`, `arm_unexpected_links` (links other than the push tool, fingers and
    hand that touched the object), `arm_choice` (the executed candidate, None) and `arm_tried`. `q`
    and `cloud`: see plan_and_execute."""
    run = plan_and_execute(asset, pose, theta, q, PushMotionConfig(seed=seed), cloud)
    res = run.result
    out: dict[str, Any] = {
        "blocked": False,
        "max_penetration": 0.0,
        "start_enclosed": False,
        "start_penetration": 0.0,
        "arm_failure": run.plan.failure,
        "arm_orientation": run.plan.orientation,
        "arm_unexpected_links": [] if res is None else list(res.unexpected_links),
        "arm_choice": run.choice,
        "arm_tried": run.tried,
    }
    if res is None:
        return {**out, "final_angle": float(theta), "states": [float(theta)], "contact": False,
                "start_reachable": False}  # fmt: skip
    return {**out, "final_angle": float(res.final_angle), "contact": bool(res.contact),
            "states": [float(theta), float(res.final_angle)], "start_reachable": True}  # fmt: skip


def arm_failures(rows: list[dict[str, Any]]) -> dict[str, int]:
    """How many of the executed rows' pushes the arm could not plan, by stage."""
    kinds = [r["arm_failure"] for r in rows if r.get("arm_failure")]
    return {k: kinds.count(k) for k in sorted(set(kinds))}


def arm_fallbacks(rows: list[dict[str, Any]]) -> int:
    """How many of the executed rows' pushes were a fallback: a later candidate, executed
    because the arm could not plan the ones before it."""
    return sum(1 for r in rows if r.get("arm_choice") not in (None, 0))


def release_arm() -> None:
    """Unload the Panda from the shared world: parked, it still slows every later
    floating-tool push in this process about threefold."""
    unload_arm(get_world())


@contextmanager
def executor_session(executor: str) -> Iterator[None]:
    """For a harness run with `executor`: refuse an unknown one before any work, and release
    the Panda when the run ends (however it ends)."""
    check_executor(executor)
    try:
        yield
    finally:
        if executor == "arm":
            release_arm()
