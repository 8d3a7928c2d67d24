"""Measure IK and motion planning on this machine: `python -m planner_client.motion.bench`.

Scene: the Panda on its rail and one box (0.1 x 0.4 x 0.5 m) standing in front of it.
IK: random grasp-target positions in front of the robot (outside the box grown by 5 cm),
position only and pointing down, 1 cm clearance from the box.
Planning: (a) pairs of IK configurations (pointing down) on opposite sides of the box, low
and deep enough that the box is in the way; (b) pairs of uniformly random valid
configurations. Every solved path is re-checked with `path_is_valid`.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable, Sequence

import numpy as np
import pybullet as p
from tqdm import tqdm

from planner_client.motion.collision import CollisionChecker, joint_limits
from planner_client.motion.ik import solve_ik
from planner_client.motion.planner import (
    MotionConfig,
    interpolate_path,
    path_is_valid,
    plan_motion,
)
from sim.robot.panda import Panda, panda_in_new_client

DOWN = np.array([1.0, 0.0, 0.0, 0.0])
BOX_CENTER = [0.0, 0.55, 0.5]
BOX_HALF = [0.05, 0.2, 0.25]
WORKSPACE_LO = np.array([-0.8, 0.35, 0.45])
WORKSPACE_HI = np.array([0.8, 0.75, 1.0])


def _target(rng: np.random.Generator) -> np.ndarray:
    """A grasp-target position in front of the robot, not inside the box grown by 5 cm
    (such targets are correctly unreachable and would only measure the box)."""
    grown = np.asarray(BOX_HALF) + 0.05
    while True:
        t = rng.uniform(WORKSPACE_LO, WORKSPACE_HI)
        if np.any(np.abs(t - np.asarray(BOX_CENTER)) > grown):
            return t


def _pct(xs: Sequence[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q)) if len(xs) else float("nan")


def _bench_ik(panda: Panda, box: int, n: int, rng: np.random.Generator) -> None:
    for label, orn in (("position only", None), ("position + pointing down", DOWN)):
        times, ok = [], 0
        for _ in tqdm(range(n), desc=f"IK {label}", leave=False):
            target = _target(rng)
            t = time.perf_counter()
            q = solve_ik(panda, target, orn, rng=rng, obstacles=[box], margin=0.01)
            times.append(time.perf_counter() - t)
            ok += q is not None
        print(
            f"IK, {label}: {ok}/{n} solved ({100 * ok / n:.0f} %), "
            f"median {1e3 * _pct(times, 50):.1f} ms, p95 {1e3 * _pct(times, 95):.1f} ms"
        )


def _ik_pair(panda: Panda, box: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    while True:
        # Either side of the box, low enough and deep enough that the box is in the way.
        a, b = rng.uniform([0.15, 0.4, 0.45], [0.8, 0.7, 0.7], size=(2, 3))
        a[0] = -a[0]
        qa = solve_ik(panda, a, DOWN, rng=rng, obstacles=[box], margin=0.01)
        qb = solve_ik(panda, b, DOWN, rng=rng, obstacles=[box], margin=0.01)
        if qa is not None and qb is not None:
            return qa, qb


def _random_pair(checker: CollisionChecker, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    out: list[np.ndarray] = []
    while len(out) < 2:
        q = rng.uniform(checker.lower, checker.upper)
        if checker.is_valid(q):
            out.append(q)
    return tuple(out)


def _bench_plans(
    panda: Panda,
    box: int,
    label: str,
    make_pair: Callable[[], tuple[np.ndarray, ...]],
    n: int,
    cfg: MotionConfig,
) -> None:
    totals, solves, waypoints, ok, straight_collides, bad = [], [], [], 0, 0, 0
    for i in tqdm(range(n), desc=f"plan {label}", leave=False):
        qa, qb = make_pair()
        line = interpolate_path(np.stack([qa, qb]), cfg.resolution)
        straight_collides += not path_is_valid(panda, line, [box], margin=cfg.margin)
        plan = plan_motion(panda, qa, qb, [box], MotionConfig(**{**cfg.__dict__, "seed": i}))
        totals.append(plan.planning_time_s)
        solves.append(plan.stats.get("time_to_solution_s", plan.planning_time_s))
        if plan.solved:
            ok += 1
            waypoints.append(len(plan.path))
            bad += not path_is_valid(
                panda, plan.path, [box], margin=cfg.margin, max_step=cfg.resolution
            )
    print(
        f"plan, {label}: {ok}/{n} solved ({100 * ok / n:.0f} %), "
        f"straight line collides in {straight_collides}/{n}; "
        f"total time (plan + simplify + checks) median {_pct(totals, 50):.3f} s, "
        f"p95 {_pct(totals, 95):.3f} s; to first solution (RRTConnect) "
        f"median {_pct(solves, 50):.3f} s, p95 {_pct(solves, 95):.3f} s; "
        f"waypoints median {_pct(waypoints, 50):.0f}; "
        f"solved paths failing re-check: {bad}"
    )


def _bench_checks(checker: CollisionChecker, rng: np.random.Generator, n: int = 5000) -> None:
    qs = rng.uniform(checker.lower, checker.upper, size=(n, len(checker.lower)))
    t = time.perf_counter()
    valid = sum(checker.is_valid(q) for q in qs)
    dt = time.perf_counter() - t
    print(f"validity checks: {n / dt:,.0f} /s ({100 * valid / n:.0f} % of uniform samples valid)")


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=20, help="planning queries per kind")
    ap.add_argument("--ik", type=int, default=200, help="IK targets per kind")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-limit", type=float, default=2.0)
    args = ap.parse_args(argv)
    cpus = os.cpu_count()
    print(f"machine: {platform.processor() or platform.machine()}, {cpus} CPU cores, ", end="")
    print(f"Python {platform.python_version()}, single-threaded")
    panda = panda_in_new_client()
    try:
        col = panda.client.createCollisionShape(p.GEOM_BOX, halfExtents=BOX_HALF)
        box = int(panda.client.createMultiBody(0, col, basePosition=BOX_CENTER))
        rng = np.random.default_rng(args.seed)
        cfg = MotionConfig(time_limit_s=args.time_limit)
        checker = CollisionChecker(panda, [box], margin=cfg.margin)
        lo, hi = joint_limits(panda)
        print(f"config: {cfg}; joint-space extent {np.linalg.norm(hi - lo):.2f}")
        _bench_checks(checker, rng)
        _bench_ik(panda, box, args.ik, rng)
        _bench_plans(
            panda,
            box,
            "IK pairs across the box",
            lambda: _ik_pair(panda, box, rng),
            args.queries,
            cfg,
        )
        _bench_plans(
            panda,
            box,
            "uniform random valid pairs",
            lambda: _random_pair(checker, rng),
            args.queries,
            cfg,
        )
    finally:
        panda.client.disconnect()


if __name__ == "__main__":
    main()
