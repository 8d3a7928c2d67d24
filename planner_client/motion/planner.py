"""Collision-free joint-space motion planning for the Panda on its rail (OMPL RRTConnect).

The state space is the 8-D box of joint limits [rail, panda_joint1..7] with the Euclidean
metric (metres for the rail, radians for the arm); the fingers stay where they are. A state
is valid when it lies within the limits, has no self-collision and keeps `margin` clearance
from every obstacle body. OMPL checks motions at `resolution` (the same metric); the
returned path is the (optionally simplified) solution interpolated at that resolution, and
every one of its waypoints is checked again before the plan is reported as solved.

With an `Attachment` (an object held in the hand), the object moves rigidly with the grasp
target and must also keep `margin` from the obstacles and touch no arm link other than the
hand and fingers; without one, planning is exactly what it was.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from planner_client.motion.collision import (
    CONFIG_JOINTS,
    DOF,
    Attachment,
    CollisionChecker,
    as_config,
    preserved_configuration,
)
from sim.robot.panda import Panda


@dataclass(frozen=True)
class MotionConfig:
    """Settings of `plan_motion`.

    time_limit_s: wall-clock budget for planning plus simplification; simplification only
        gets what planning left over. Same seed gives the same path as long as neither step
        runs into this limit.
    seed: seeds OMPL's random number generator before every plan.
    resolution: largest joint-space step (Euclidean, rad / m) between checked states and
        between consecutive waypoints of the returned path.
    simplify: shorten / smooth the path with OMPL's PathSimplifier.
    margin: required clearance (m) between the robot and the obstacle bodies.
    """

    time_limit_s: float = 2.0
    seed: int = 0
    resolution: float = 0.05
    simplify: bool = True
    margin: float = 0.01

    def __post_init__(self) -> None:
        if not (math.isfinite(self.time_limit_s) and self.time_limit_s > 0):
            raise ValueError(f"time_limit_s must be a finite number > 0, got {self.time_limit_s}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(f"resolution must be a finite number > 0, got {self.resolution}")
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"margin must be a finite number >= 0, got {self.margin}")


@dataclass
class MotionPlan:
    """Result of `plan_motion`.

    path: [n, 8] waypoints [rail, 7 arm joints] from start to goal, consecutive ones at most
        `resolution` apart; empty [0, 8] when not solved.
    planning_time_s: wall time of the whole call (checks, planning, simplification,
        re-validation).
    reason: why it failed (None when solved).
    stats: diagnostics: OMPL `status`, `time_to_solution_s` (call start to end of
        RRTConnect), `simplified`, `validity_checks` (during planning and simplification),
        `waypoints` (before interpolation).
    """

    path: np.ndarray
    solved: bool
    planning_time_s: float
    reason: str | None = None
    stats: dict[str, Any] = field(default_factory=dict)


def interpolate_path(waypoints: np.ndarray, resolution: float) -> np.ndarray:
    """Insert evenly spaced states so consecutive rows are at most `resolution` apart."""
    pts = np.asarray(waypoints, dtype=np.float64)
    out = [pts[:1]]
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        d = float(np.linalg.norm(b - a))
        if d == 0.0:
            continue  # repeated waypoint: nothing to add
        n = max(1, math.ceil(d / resolution))
        t = np.arange(1, n + 1, dtype=np.float64)[:, None] / n
        seg = a + (b - a) * t
        seg[-1] = b  # exact copy, no rounding drift at the waypoints
        out.append(seg)
    return np.concatenate(out, axis=0)


def path_is_valid(
    panda: Panda,
    path: Sequence[Sequence[float]] | np.ndarray,
    obstacles: Iterable[int] = (),
    *,
    margin: float = 0.0,
    max_step: float | None = None,
    attachment: Attachment | None = None,
) -> bool:
    """Every waypoint within the limits, free of self-collision and `margin` clear of the
    obstacles; with `max_step`, also consecutive waypoints at most that far apart; with an
    `attachment`, the held object too keeps `margin` from the obstacles and touches no arm
    link but the hand and fingers. Restores the robot's configuration."""
    arr = np.asarray(path, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != DOF or len(arr) == 0:
        raise ValueError(f"path must have shape (n>=1, {DOF}), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        return False
    if max_step is not None and len(arr) > 1:
        if float(np.linalg.norm(np.diff(arr, axis=0), axis=1).max()) > max_step + 1e-9:
            return False
    checker = CollisionChecker(panda, obstacles, margin, attachment)
    try:
        with preserved_configuration(panda):
            return all(checker.is_valid(q) for q in arr)
    finally:
        checker.close()


def _state(space: ob.RealVectorStateSpace, q: np.ndarray) -> Any:
    s = space.allocState()
    s[0:DOF] = [float(v) for v in q]
    return s


class _Validity:
    """OMPL validity callback. It must return a Python bool, and an exception raised inside
    it cannot cross OMPL's C++ frames cleanly, so the first one is kept and re-raised after
    planning while every further state is reported invalid."""

    def __init__(self, checker: CollisionChecker) -> None:
        self.checker = checker
        self.error: BaseException | None = None
        self.calls = 0

    def __call__(self, state: Any) -> bool:
        if self.error is not None:
            return False
        self.calls += 1
        try:
            return bool(self.checker.is_valid(state[0:DOF]))
        except BaseException as e:  # re-raised after solve(), which _termination stops
            self.error = e
            return False


def _termination(seconds: float, validity: _Validity) -> Any:
    """Stop after `seconds`, or as soon as the validity callback has failed."""
    failed = ob.PlannerTerminationCondition(lambda: validity.error is not None)
    return ob.plannerOrTerminationCondition(ob.timedPlannerTerminationCondition(seconds), failed)


def _with_log_level(level: Any, fn: Callable[[], Any]) -> Any:
    """Run `fn` with OMPL logging at least as quiet as `level` (its default also prints
    informational lines on every solve), then restore the caller's level."""
    saved = ou.getLogLevel()
    ou.setLogLevel(max(saved, level, key=lambda lv: lv.value))
    try:
        return fn()
    finally:
        ou.setLogLevel(saved)


def _seed_ompl(seed: int) -> None:
    # OMPL ignores seed 0, and complains (harmlessly) when re-seeded after RNGs exist; the
    # seed still takes effect for every RNG created afterwards (this plan's planner and
    # simplifier), which is what makes plans reproducible.
    _with_log_level(ou.LogLevel.LOG_NONE, lambda: ou.RNG.setSeed(seed % (2**31 - 1) + 1))


def plan_motion(
    panda: Panda,
    start: Sequence[float] | np.ndarray,
    goal: Sequence[float] | np.ndarray,
    obstacles: Iterable[int] = (),
    config: MotionConfig | None = None,
    *,
    attachment: Attachment | None = None,
) -> MotionPlan:
    """A collision-free joint-space path from `start` to `goal` ([rail, 7 arm joints] each).

    Raises ValueError for malformed input (shape, NaN, outside the joint limits, unknown
    obstacle ids). A start or goal in collision, a planner timeout or a path that fails the
    final re-validation give `solved=False` with a `reason`. With `attachment`, the held
    object is checked at every state too (see `Attachment`); a start where it still rests on
    its support is invalid at a positive margin, so plan from the lifted configuration. The
    robot's configuration (and an attachment body's pose) is restored before returning.
    """
    cfg = config if config is not None else MotionConfig()
    if not isinstance(cfg, MotionConfig):
        raise TypeError(f"config must be a MotionConfig, got {type(cfg).__name__}")
    t0 = time.perf_counter()
    checker = CollisionChecker(panda, obstacles, cfg.margin, attachment)
    try:
        return _plan(panda, checker, start, goal, cfg, t0)
    finally:
        checker.close()


def _plan(
    panda: Panda,
    checker: CollisionChecker,
    start: Sequence[float] | np.ndarray,
    goal: Sequence[float] | np.ndarray,
    cfg: MotionConfig,
    t0: float,
) -> MotionPlan:
    q_start = as_config("start", start, checker.lower, checker.upper)
    q_goal = as_config("goal", goal, checker.lower, checker.upper)
    empty = np.zeros((0, DOF))

    def fail(reason: str, **stats: Any) -> MotionPlan:
        return MotionPlan(empty, False, time.perf_counter() - t0, reason, stats)

    with preserved_configuration(panda):
        for name, q in (("start", q_start), ("goal", q_goal)):
            why = checker.collision(q)
            if why is not None:
                return fail(f"{name} configuration is invalid: {why}")
        if np.array_equal(q_start, q_goal):
            return MotionPlan(np.stack([q_start, q_goal]), True, time.perf_counter() - t0)

        _seed_ompl(cfg.seed)
        space = ob.RealVectorStateSpace(DOF)
        bounds = ob.RealVectorBounds(DOF)
        for i in range(DOF):
            bounds.setLow(i, float(checker.lower[i]))
            bounds.setHigh(i, float(checker.upper[i]))
        space.setBounds(bounds)
        for i, name in enumerate(CONFIG_JOINTS):
            space.setDimensionName(i, name)
        # Motion checks every `resolution` along an edge (fraction of the space's extent).
        space.setLongestValidSegmentFraction(min(1.0, cfg.resolution / space.getMaximumExtent()))
        ss = og.SimpleSetup(space)
        validity = _Validity(checker)
        ss.setStateValidityChecker(validity)
        ss.setStartAndGoalStates(_state(space, q_start), _state(space, q_goal))
        ss.setPlanner(og.RRTConnect(ss.getSpaceInformation()))

        def solve() -> Any:
            ss.setup()
            return ss.solve(_termination(cfg.time_limit_s, validity))

        status = _with_log_level(ou.LogLevel.LOG_WARN, solve)
        if validity.error is not None:
            raise validity.error
        plan_s = time.perf_counter() - t0
        stats: dict[str, Any] = {"status": str(status), "time_to_solution_s": plan_s}
        if not ss.haveExactSolutionPath():
            stats["validity_checks"] = validity.calls
            return fail(
                f"no path found within the {cfg.time_limit_s:g} s time limit "
                f"(OMPL status {status})",
                **stats,
            )

        remaining = cfg.time_limit_s - (time.perf_counter() - t0)
        if cfg.simplify and remaining > 0:
            ptc = _termination(remaining, validity)
            _with_log_level(ou.LogLevel.LOG_WARN, lambda: ss.simplifySolution(ptc))
            if validity.error is not None:
                raise validity.error
            stats["simplified"] = True
        else:
            stats["simplified"] = False
        stats["validity_checks"] = validity.calls

        sol = ss.getSolutionPath()
        states = np.array(
            [sol.getState(i)[0:DOF] for i in range(sol.getStateCount())], dtype=np.float64
        )
        if len(states) < 2 or not (
            np.allclose(states[0], q_start, atol=1e-9)
            and np.allclose(states[-1], q_goal, atol=1e-9)
        ):
            return fail("OMPL's path does not join start and goal", **stats)
        states[0], states[-1] = q_start, q_goal
        stats["waypoints"] = len(states)
        path = interpolate_path(states, cfg.resolution)
        for i, q in enumerate(path):
            why = checker.collision(q)
            if why is not None:
                return fail(f"re-validation failed at waypoint {i} of {len(path)}: {why}", **stats)
        return MotionPlan(path, True, time.perf_counter() - t0, None, stats)
