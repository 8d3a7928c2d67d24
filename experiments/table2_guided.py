"""Table II: classifier-guided sampling p(q_1..q_{T-1} | o, z_1, c(z_T) = True).

Random held-out asset, pose, initial angle (uniform on [0, theta_max]) and viewpoint; the
robot reads the observation, asks the choice rule (planner_client.samplers.PushSampler,
through a sampler client) for pushes towards the goal predicate, executes the preferred
one's q_1..q_{T-1}; success = the goal predicate on the final true angle.

That open-loop success is the paper's protocol and the headline figure. With retries > 0 the
run also reports a closed loop a robot would use: after executing, observe the door again
from a fresh viewpoint, ask the learned goal classifier whether the goal holds, and if it
does not, sample and execute again from the observed state (the true angle is never
consulted).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.arm_execution import arm_failures, arm_fallbacks, executor_session
from experiments.closed_loop import closed_loop
from experiments.common import (
    Episode,
    episode_seeds,
    execute_preferred,
    load_assets,
    make_episodes,
    observe_views,
    plot_trajectory,
    scripted_expert,
)
from planner_client.samplers import HEADLINE, Protocol, PushSampler
from services.models.classifiers import DOOR_RULES
from shared_schemas.client import SamplerClientBase

SELECTIONS = {
    "outcome": "q_1 clear of the observed cloud, then max log-probability of the goal under the "
    "push-outcome model's predicted final angle",
    "classifier": "q_1 clear of the observed cloud, then max clean-classifier probability of "
    "the sampled z_T",
}
GOALS = tuple(DOOR_RULES)


def satisfied(goal: str, theta: float) -> bool:
    op, thr = DOOR_RULES[goal]
    return theta < thr if op == "<" else theta > thr


@dataclass
class Table2Config:
    """One Table II run for one goal; the defaults are the headline protocol on 100 episodes
    of seed 0."""

    goal: str = "fully_closed"
    episodes: int = 100
    seed: int = 0
    assets: list[str] | None = None  # URDF paths; None: the held-out procedural assets
    # the named protocol (planner_client.samplers.PROTOCOLS); Table II runs its guided decision
    protocol: Protocol = HEADLINE
    # tool: the floating tool teleported to q_1; arm: the Panda executes every push, the
    # learned ones, the closed loop's and the scripted pusher's (experiments.arm_execution)
    executor: str = "tool"
    plots: Path | None = None
    n_plots: int = 3


def run(client: SamplerClientBase, cfg: Table2Config | None = None) -> dict[str, Any]:
    """Table II for cfg.goal through `client` (services.inprocess.InProcessSamplerClient, or
    a running service's HTTP / Zenoh client)."""
    cfg = cfg or Table2Config()
    if cfg.goal not in DOOR_RULES:
        raise ValueError(f"unknown goal {cfg.goal!r}; expected one of {list(DOOR_RULES)}")
    with executor_session(cfg.executor):
        return _run(client, cfg)


def _run(client: SamplerClientBase, cfg: Table2Config) -> dict[str, Any]:
    t0 = time.time()
    goal, p = cfg.goal, cfg.protocol.guided
    sampler = PushSampler(client, cfg.protocol)
    select = sampler.guided_select()
    info = sampler.info
    T, n_pts = info.dims.horizon, info.dims.n_points
    eps = make_episodes(load_assets(cfg.assets), cfg.episodes, cfg.seed, need_target=False)
    r1 = sampler.read([observe_views(e, e.theta1, e.view1, n_pts, p.views) for e in eps])
    seeds = episode_seeds(cfg.seed, len(eps), p.candidates, 3_000_000)
    cands = sampler.toward_goal(r1, goal, seeds)
    rows = []
    for i, (e, c, r) in enumerate(zip(eps, cands, r1, strict=True)):
        # the arm falls back on the next candidates when it cannot plan the pick
        row, j = execute_preferred(
            e, c.q[:, : T - 1], c.preferred(p.fallbacks), None, cfg.executor, r.cloud
        )
        row.update(
            theta1=e.theta1,
            success=satisfied(goal, row["final_angle"]),
            trivial=satisfied(goal, e.theta1),
            p_goal=float(c.p_goal[j]) if c.p_goal is not None else None,
            asset=e.asset.asset_id,
            **_door_gap(e),
        )
        rows.append(row)
        if cfg.plots is not None and i < cfg.n_plots:
            plot_trajectory(
                client,
                c.z[j],
                c.q[j],
                cfg.plots / f"table2_{goal}_ep{i:03d}.png",
                f"Table II {goal}: theta1={e.theta1:.2f} final={row['final_angle']:.2f} "
                f"success={row['success']}",
                row["states"],
                c.plane_of(j),
            )
    closed = _closed_loop(sampler, goal, eps, rows, cfg.seed, cfg.executor)
    succ = np.array([r["success"] for r in rows])
    triv = np.array([r["trivial"] for r in rows])
    feasible = _feasible(goal, rows)
    p_goal = [r["p_goal"] for r in rows if r["p_goal"] is not None]
    return {
        "table": "II (guided)",
        "goal": goal,
        "episodes": cfg.episodes,
        "seed": cfg.seed,
        "protocol": cfg.protocol.name,
        "config": p.model_dump(),
        "scale": p.scale,
        "sampler": p.sampler,
        "steps": p.steps or info.default_steps,
        "candidates": p.candidates,
        "selection": SELECTIONS[select] if p.candidates > 1 else "single sample",
        "outcome_guidance_scale": p.outcome_scale(goal) if sampler.has_outcome else 0.0,
        "views": p.views,
        "mirror": sampler.mirror and p.mirror,
        "surface_check": p.surface_check,
        "executor": cfg.executor,
        # pushes the arm could not plan (left unexecuted), by stage
        "arm_plan_failures": arm_failures(rows) if cfg.executor == "arm" else None,
        # pushes the arm executed instead of the pick, which it could not plan
        "arm_fallbacks": arm_fallbacks(rows) if cfg.executor == "arm" else None,
        "success_rate": float(succ.mean()),
        "success_rate_nontrivial": float(succ[~triv].mean()) if (~triv).any() else None,
        "n_nontrivial": int((~triv).sum()),
        "success_rate_feasible": float(succ[feasible].mean()) if feasible.any() else None,
        "n_infeasible_starts": int((~feasible).sum()),
        "scripted_expert": _scripted_expert(goal, eps, cfg.seed, T, cfg.executor),
        "mean_p_goal_sampled": float(np.mean(p_goal)) if p_goal else None,
        # executed starts behind a door whose gap is narrower than the tool (teleported
        # there), and how many of them count as successes
        "enclosed_start_rate": float(np.mean([r["start_enclosed"] for r in rows])),
        "enclosed_start_successes": int(sum(r["start_enclosed"] and r["success"] for r in rows)),
        # unreachable: enclosed, or the tool's centre inside the object at the start; the
        # success rate that scores those episodes as failures
        "unreachable_start_rate": float(np.mean([not r["start_reachable"] for r in rows])),
        "unreachable_start_successes": int(
            sum(r["success"] and not r["start_reachable"] for r in rows)
        ),
        "success_rate_reachable_starts": float(
            np.mean([r["success"] and r["start_reachable"] for r in rows])
        ),
        "closed_loop": closed,
        "model_version": info.models[0].version if info.models else None,
        "seconds": round(time.time() - t0, 1),
        "per_episode": rows,
    }


def _feasible(goal: str, rows: list[dict[str, Any]]) -> np.ndarray:
    """Starts from which pushing can reach the goal at all.

    A point pusher cannot open a door without a handle whose gap at the free edge (length x
    sin theta_1, `edge_gap`) is narrower than the tool: from such starts an opening goal is
    physically out of reach, so their share caps open-goal success whatever the sampler
    does. Doors with a handle open from closed (the handle primitive).
    """
    from sim.robot.gripper import TIP_RADIUS

    opening = DOOR_RULES[goal][0] == ">"
    return np.array(
        [
            not (
                opening
                and not r["trivial"]
                and not r.get("handle")
                and r.get("edge_gap", 0.0) < 2 * TIP_RADIUS
            )
            for r in rows
        ]
    )


def _scripted_expert(
    goal: str, eps: list, seed: int, T: int, executor: str = "tool"
) -> dict[str, Any]:
    """experiments.common.scripted_expert (the data's demonstrator with the simulator's true
    state) on the same episodes, pushing to the joint's stop on the goal's side (closed, or
    its upper limit capped at the data's 1.57 rad), where overshoot is free. A start that
    already meets the goal is left alone; a refused push fails."""
    from sim.push.scripted import PushConfig

    opening = DOOR_RULES[goal][0] == ">"
    ok, ok_reachable, refused = [], [], 0
    for e in eps:
        if satisfied(goal, e.theta1):
            ok.append(True)
            ok_reachable.append(True)
            continue
        target = min(PushConfig().max_angle, e.asset.theta_max) if opening else 0.0
        r = scripted_expert(e, target, seed, T, executor)
        refused += r is None
        ok.append(r is not None and satisfied(goal, r["final_angle"]))
        ok_reachable.append(ok[-1] and r is not None and r["start_reachable"])
    return {
        "success_rate": float(np.mean(ok)),
        "success_rate_reachable_starts": float(np.mean(ok_reachable)),
        "refused": refused,
    }


def _door_gap(ep) -> dict[str, Any]:
    """Whether the episode's door has a handle, and its gap at the free edge (m) at theta_1."""
    from sim.push.scripted import door_extent, handle_extent
    from sim.world import get_world

    la = get_world().load(ep.asset)
    length = door_extent(la)[0]
    return {
        "handle": handle_extent(la) is not None,
        "edge_gap": float(length * np.sin(max(ep.theta1, 0.0))),
    }


def _closed_loop(
    sampler: PushSampler,
    goal: str,
    eps: list[Episode],
    rows: list[dict[str, Any]],
    seed: int,
    executor: str,
) -> dict[str, Any] | None:
    """experiments.closed_loop with the goal checked by the learned classifier
    (PushSampler.goal_holds) and re-plans from the observed state."""
    p = sampler.protocol.guided
    if p.retries <= 0:
        return None
    loop = closed_loop(
        sampler, eps, rows, p.retries, p.views, p.fallbacks, executor,
        accept=lambda now, todo: sampler.goal_holds(now, goal),
        replan=lambda now, idx, rnd: sampler.toward_goal(
            now, goal, episode_seeds(seed, len(idx), p.candidates, 3_000_000 + 100_000 * rnd)
        ),
    )  # fmt: skip
    theta, attempts, done, unreachable = loop.theta, loop.attempts, loop.done, loop.unreachable
    succ = np.array([satisfied(goal, t) for t in theta])
    feasible = _feasible(goal, rows)
    unr = np.array(unreachable)
    return {
        "retries": p.retries,
        "success_rate": float(succ.mean()),
        "success_rate_feasible": float(succ[feasible].mean()) if feasible.any() else None,
        "mean_attempts": float(np.mean(attempts)),
        "stopped_by_classifier": float(np.mean(done)),
        # episodes with an unreachable start in any attempt, and the success rate that
        # scores those as failures
        "unreachable_start_episodes": int(unr.sum()),
        "success_rate_reachable_starts": float((succ & ~unr).mean()),
    }


def format_table(res_list: list[dict[str, Any]]) -> str:
    lines = [
        "Table II  goal            success  non-trivial start (n)  pushable start (n not)"
        "  reachable starts only"
    ]
    for r in res_list:
        nt = r["success_rate_nontrivial"]
        fe = r.get("success_rate_feasible")
        lines.append(
            f"          {r['goal']:14s} {100 * r['success_rate']:6.1f}%  "
            f"{('%.1f%%' % (100 * nt)) if nt is not None else '-':>10s} ({r['n_nontrivial']:3d})"
            f"  {('%.1f%%' % (100 * fe)) if fe is not None else '-':>10s} "
            f"({r.get('n_infeasible_starts', 0)})"
            f"  {100 * r['success_rate_reachable_starts']:10.1f}%"
        )
    for r in res_list:
        c = r.get("closed_loop")
        if c:
            lines.append(
                f"closed loop ({c['retries']} retries) {r['goal']:14s} "
                f"{100 * c['success_rate']:6.1f}%  pushable starts "
                f"{100 * (c['success_rate_feasible'] or 0):5.1f}%  "
                f"mean attempts {c['mean_attempts']:.2f}  "
                f"reachable starts only {100 * c['success_rate_reachable_starts']:5.1f}%"
            )
    for r in res_list:
        ex = r.get("scripted_expert")
        if ex:
            lines.append(
                f"scripted expert (true state, the data demonstrator) {r['goal']:14s} "
                f"{100 * ex['success_rate']:6.1f}%  refused {ex['refused']}  reachable starts "
                f"only {100 * ex['success_rate_reachable_starts']:5.1f}%"
            )
    for r in res_list:
        if r.get("executor") == "arm":
            lines.append(
                f"executed by the Panda: {r['goal']:14s} pushes it could not plan (left "
                f"unexecuted): {r['arm_plan_failures'] or 'none'}"
            )
    lines.append("paper: fully_closed 94%, fully_open 92%, half_closed 100%, half_open 90%")
    return "\n".join(lines)
