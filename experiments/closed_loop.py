"""The closed loop both tables report beside the paper's open loop: after a push, observe the
door again from a fresh viewpoint, test whether the decision is done with a learned check,
and if not, re-plan from the new observation and execute again. The true angle only scores
the result."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from experiments.common import Episode, execute_preferred, observe_views
from planner_client.samplers import PushCandidates, PushSampler, Reading

# the closed loop's viewpoint of re-plan round r is drawn from the first view's seed + r * this
VIEW_STRIDE = 7919


@dataclass
class LoopResult:
    """Per episode: the final angle, pushes executed, whether the check stopped it, whether
    any executed start was unreachable, and the strict final angle (the door where it was
    before the first unreachable push: the robot could not have executed that one, nor
    planned from its result)."""

    theta: list[float]
    attempts: list[int]
    done: list[bool]
    unreachable: list[bool]
    strict: list[float]


def closed_loop(
    sampler: PushSampler,
    eps: list[Episode],
    rows: list[dict[str, Any]],
    retries: int,
    views: int,
    fallbacks: int,
    executor: str,
    accept: Callable[[list[Reading], list[int]], list[bool]],
    replan: Callable[[list[Reading], list[int], int], list[PushCandidates]],
) -> LoopResult:
    """Up to `retries` rounds after the open loop's executed `rows`. `accept(readings,
    episodes)` is the learned check on new observations of those episodes; `replan(readings,
    episodes, round)` the candidates from them (the decision's own protocol)."""
    T, n_pts = sampler.info.dims.horizon, sampler.info.dims.n_points
    theta = [r["final_angle"] for r in rows]
    attempts = [1] * len(eps)
    done = [False] * len(eps)
    unreachable = [not r["start_reachable"] for r in rows]
    strict = [e.theta1 if u else t for e, u, t in zip(eps, unreachable, theta, strict=True)]
    for rnd in range(1, retries + 1):
        todo = [i for i in range(len(eps)) if not done[i]]
        if not todo:
            break
        # a fresh viewpoint per check: the robot cannot reuse the first view's noise
        seen = [int(eps[i].view1 + VIEW_STRIDE * rnd) % (2**31) for i in todo]
        now = sampler.read(
            [
                observe_views(eps[i], theta[i], v, n_pts, views)
                for i, v in zip(todo, seen, strict=True)
            ]
        )
        ok = accept(now, todo)
        for i, o in zip(todo, ok, strict=True):
            done[i] = bool(o)
        again = [m for m, o in enumerate(ok) if not o]
        if not again:
            break
        idx = [todo[m] for m in again]
        cands = replan([now[m] for m in again], idx, rnd)
        for m, i, c in zip(again, idx, cands, strict=True):
            r, _ = execute_preferred(
                eps[i], c.q[:, : T - 1], c.preferred(fallbacks), theta[i], executor, now[m].cloud
            )
            theta[i] = r["final_angle"]
            unreachable[i] = unreachable[i] or not r["start_reachable"]
            if not unreachable[i]:
                strict[i] = theta[i]
            attempts[i] += 1
    return LoopResult(theta, attempts, done, unreachable, strict)
