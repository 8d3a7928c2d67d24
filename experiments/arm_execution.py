"""Executing a sampled push with the Panda instead of the floating tool (the paper's Table III
execution): `plan_arm_push` (checked IK over q_1..q_{T-1}, an RRTConnect approach from the
robot's home configuration around the object) then `execute_arm_path` under physics.

The approach is planned against the object's true body: a motion planner with a good model
of the object in its initial state (the paper checks that state against the partial cloud).
What is learned is the push. A push the arm cannot plan is not executed: the door stays where
it was, and the start counts as unreachable.
"""

from __future__ import annotations

import functools
import inspect
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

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
F = TypeVar("F", bound=Callable[..., Any])


def check_executor(executor: str) -> None:
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")


@dataclass
class ArmRun:
    """A push planned for the Panda and, when it could be planned, executed."""

    plan: ArmPushPlan
    result: ArmExecutionResult | None  # None: not plannable, nothing executed
    exec_s: float  # wall time of the execution (nan when not executed)


def plan_and_execute(
    asset: Any, pose: np.ndarray, theta: float, q: np.ndarray, cfg: PushMotionConfig
) -> ArmRun:
    """The robot waits at home on its rail at the object's x; plan the push q [K, 3] with
    `cfg` around the object's true body, execute it if planned, park the arm either way."""
    world = get_world()
    la = world.activate(asset, pose, theta)
    panda = place_arm(world, ARM_BASE_Y)
    panda.set_config(float(np.clip(pose[0], *RAIL_LIMITS)), HOME, 0.0)
    plan = plan_arm_push(panda, np.asarray(q, dtype=np.float64), [la.body], cfg)
    if not plan.ok:
        # nothing moved; park the arm, or the next observation would see it
        park_arm(world)
        return ArmRun(plan, None, float("nan"))
    t0 = time.perf_counter()
    res = execute_arm_path(world, la, theta, plan.path, base_y=ARM_BASE_Y, times=plan.times)
    return ArmRun(plan, res, time.perf_counter() - t0)


def execute_with_arm(
    asset: Any, pose: np.ndarray, theta: float, q: np.ndarray, seed: int = 0
) -> dict[str, Any]:
    """The keys of experiments.common.execute, plus the arm's: `arm_failure` (None, "ik",
    "deviation" or "approach"), `arm_orientation`, `arm_unexpected_links` (links other than
    the fingers and hand that touched the object)."""
    run = plan_and_execute(asset, pose, theta, q, PushMotionConfig(seed=seed))
    res = run.result
    out: dict[str, Any] = {
        "blocked": False,
        "max_penetration": 0.0,
        "start_enclosed": False,
        "start_penetration": 0.0,
        "arm_failure": run.plan.failure,
        "arm_orientation": run.plan.orientation,
        "arm_unexpected_links": [] if res is None else list(res.unexpected_links),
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


def release_arm() -> None:
    """Unload the Panda from the shared world: parked, it still slows every later
    floating-tool push in this process about threefold."""
    unload_arm(get_world())


def uses_executor(fn: F) -> F:
    """For a harness taking an `executor` argument: refuse an unknown one before any work,
    and release the Panda when the run ends (however it ends)."""
    sig = inspect.signature(fn)

    @functools.wraps(fn)
    def run(*args: Any, **kwargs: Any) -> Any:
        bound = sig.bind(*args, **kwargs)
        bound.apply_defaults()
        executor = bound.arguments["executor"]
        check_executor(executor)
        try:
            return fn(*args, **kwargs)
        finally:
            if executor == "arm":
                release_arm()

    return run  # type: ignore[return-value]
