"""Table II: classifier-guided sampling p(q_1..q_{T-1} | o, z_1, c(z_T) = True).

Random held-out asset, pose, initial angle (uniform on [0, theta_max]) and viewpoint; guided
DiffPush samples; execute q_1..q_{T-1}; success = the goal predicate on the final true angle.

That open-loop success is the paper's protocol and the headline figure. With ``retries`` > 0
the run also reports a closed loop a robot would use: after executing, observe the door again
from a fresh viewpoint, ask the learned goal classifier whether the goal holds, and if it does
not, sample and execute again from the observed state (the true angle is never consulted).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from experiments.arm_execution import arm_failures, arm_fallbacks, uses_executor
from experiments.common import (
    Branch,
    SamplingSpec,
    batched,
    check_views,
    draw_by_branch,
    execute_preferred,
    gens,
    load_assets,
    make_episodes,
    mirror_branch,
    observe_cloud,
    observe_episodes,
    plot_trajectory,
    pool_outcomes,
    rank_clear_starts,
    resolve_selection,
    scripted_expert,
    second_view,
    start_surfaces,
)
from services.models.bundle import ModelBundle
from services.models.classifiers import DOOR_RULES
from services.models.outcome import goal_log_probability, goal_probability

SELECTIONS = {
    "outcome": "q_1 clear of the observed cloud, then max log-probability of the goal under the "
    "push-outcome model's predicted final angle",
    "classifier": "q_1 clear of the observed cloud, then max clean-classifier probability of "
    "the sampled z_T",
}


def satisfied(goal: str, theta: float) -> bool:
    op, thr = DOOR_RULES[goal]
    return theta < thr if op == "<" else theta > thr


@uses_executor
def run(
    bundle: ModelBundle,
    goal: str,
    episodes: int = 100,
    seed: int = 0,
    assets: list[str] | None = None,
    scale: float = 1.0,
    sampler: str = "ddpm",
    steps: int | None = None,
    candidates: int = 1,
    plots: Path | None = None,
    n_plots: int = 3,
    batch: int = 64,
    retries: int = 0,
    select: str = "auto",
    outcome_scale: float = 0.0,
    views: int = 1,
    mirror: bool = False,
    surface_check: bool = False,
    executor: str = "tool",
) -> dict[str, Any]:
    """`views` = 2: every observation (the first and each closed-loop check) is two clouds
    from two viewpoints. The first conditions the sampler and answers the goal check; the
    second also locates the door frame the samples are placed and scored in, and both are
    the clearance test's cloud. 1 is the paper's protocol.

    `mirror`: every observation is also read through the scene's mirror plane (the same
    clouds, no extra view; SamplingSpec.mirror).

    `surface_check`: among the candidates whose q_1 is clear of the observed cloud, prefer
    those whose q_1 also keeps off the complete surface the decoder reconstructs from z_1
    (SamplingSpec.surface_check). Off by default here: an opening start has to sit in the gap
    between door and body, near that surface, and with the check the opening goals measured
    90 / 90 % against 95 / 95 % (seed 0; docs/RESULTS.md, session 14).

    `executor` "arm": the Panda executes every push, the learned ones, the closed loop's and
    the scripted pusher's (experiments.arm_execution; the paper's Table III execution), instead
    of the floating tool teleported to q_1. It plans around the observed cloud and, when it
    cannot plan the pick, executes the next candidate it can."""
    t0 = time.time()
    T = bundle.dims.horizon
    bundle.door.index(goal)
    check_views(views)
    select = resolve_selection(bundle, select, SELECTIONS, "classifier")
    spec = SamplingSpec(
        sampler, steps, candidates, select, outcome_scale, batch, mirror, surface_check
    )
    eps = make_episodes(load_assets(assets), episodes, seed, need_target=False)
    obs = observe_episodes(bundle, eps, target=False)
    branches, clouds = observe_branches(bundle, eps, obs["cloud1"], obs["z1"], spec, views)
    draw = _guided_samples(bundle, goal, branches, clouds, seed, 0, scale, spec)
    zs, qs, p, src = draw.zs, draw.qs, draw.p, draw.src
    rows = []
    for i, e in enumerate(eps):
        # the arm falls back on the next candidates when it cannot plan the pick
        r, j = execute_preferred(
            e, qs[i, :, : T - 1].numpy(), draw.order[i].numpy(), None, executor, clouds[i]
        )
        r.update(
            theta1=e.theta1,
            success=satisfied(goal, r["final_angle"]),
            trivial=satisfied(goal, e.theta1),
            p_goal=float(p[i, j]),
            asset=e.asset.asset_id,
            **_door_gap(e),
        )
        rows.append(r)
        if plots is not None and i < n_plots:
            plot_trajectory(
                bundle,
                zs[i, j],
                qs[i, j],
                plots / f"table2_{goal}_ep{i:03d}.png",
                f"Table II {goal}: theta1={e.theta1:.2f} final={r['final_angle']:.2f} "
                f"success={r['success']}",
                r["states"],
                branches[src[j]].plane_x,
            )
    closed = _closed_loop(bundle, goal, eps, rows, retries, seed, scale, spec, views, executor)
    succ = np.array([r["success"] for r in rows])
    triv = np.array([r["trivial"] for r in rows])
    feasible = _feasible(goal, rows)
    return {
        "table": "II (guided)",
        "goal": goal,
        "episodes": episodes,
        "seed": seed,
        "scale": scale,
        "sampler": sampler,
        "steps": steps or bundle.diffpush.cfg.n_steps,
        "candidates": candidates,
        "selection": SELECTIONS[select] if candidates > 1 else "single sample",
        "outcome_guidance_scale": outcome_scale,
        "views": views,
        "mirror": mirror,
        "surface_check": surface_check,
        "executor": executor,
        # pushes the arm could not plan (left unexecuted), by stage
        "arm_plan_failures": arm_failures(rows) if executor == "arm" else None,
        # pushes the arm executed instead of the pick, which it could not plan
        "arm_fallbacks": arm_fallbacks(rows) if executor == "arm" else None,
        "success_rate": float(succ.mean()),
        "success_rate_nontrivial": float(succ[~triv].mean()) if (~triv).any() else None,
        "n_nontrivial": int((~triv).sum()),
        "success_rate_feasible": float(succ[feasible].mean()) if feasible.any() else None,
        "n_infeasible_starts": int((~feasible).sum()),
        "scripted_expert": _scripted_expert(goal, eps, seed, T, executor),
        "mean_p_goal_sampled": float(np.mean([r["p_goal"] for r in rows])),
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
        "model_version": bundle.version,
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


def observe_branches(
    bundle: ModelBundle,
    eps: list,
    cloud1: np.ndarray,
    z1: torch.Tensor,
    spec: SamplingSpec,
    views: int,
    thetas: list[float] | None = None,
    view_seeds: list[int] | None = None,
) -> tuple[list[Branch], np.ndarray]:
    """The branches one observation of each episode gives (first-view clouds `cloud1`,
    their latents z1; with views = 2 a second view of the door at `thetas`, default theta_1,
    from `view_seeds`, default the first view's), and the clouds the clearance test sees."""
    extra, c1b, clouds = None, None, cloud1
    if views == 2:
        thetas = [e.theta1 for e in eps] if thetas is None else thetas
        view_seeds = [e.view1 for e in eps] if view_seeds is None else view_seeds
        extra, c1b = second_view(bundle, eps, thetas, view_seeds)
        clouds = np.concatenate([cloud1, c1b], 1)  # the clearance test sees both
    # a second view locates the door frame and joins the outcome prediction
    branches = [Branch(z1, extra=extra, views1=None if extra is None else extra[:, None])]
    if spec.mirror:
        m = mirror_branch(bundle, cloud1)
        ex = None if c1b is None else bundle.encode_mirrored(torch.from_numpy(c1b))
        views1 = None if ex is None else ex[:, None]
        branches.append(Branch(m.z1, extra=ex, views1=views1, plane_x=m.plane_x))
    return branches, clouds


class GuidedDraw(NamedTuple):
    """One round of Table II's candidates for n episodes, k each."""

    zs: torch.Tensor  # [n, k, T, d_z], in each candidate's branch's latent space
    qs: torch.Tensor  # [n, k, T, 3], world frame
    p: torch.Tensor  # [n, k] the goal's probability (outcome model or clean classifier)
    score: torch.Tensor  # [n, k] what the pick maximises (outcome: log p)
    pick: torch.Tensor  # [n] the candidate executed (by the floating tool; order[:, 0])
    src: list[int]  # [k] the branch each candidate was drawn from
    order: torch.Tensor  # [n, k] every candidate by preference, what an arm falls back on


def _guided_samples(
    bundle: ModelBundle,
    goal: str,
    branches: list[Branch],
    clouds: np.ndarray,
    seed: int,
    round_: int,
    scale: float,
    spec: SamplingSpec,
) -> GuidedDraw:
    """k = spec.candidates guided samples per episode (classifier guidance on z_T at
    `scale`, plus outcome guidance on q when spec.outcome_scale > 0), split between the
    branches (draw_by_branch); among those whose q_1 is clear of the observed cloud, picks
    the one the selection rule (SELECTIONS) scores best. A branch's `extra` [n, d_z] (a
    second view) also locates the door frame, and its `views1` join the outcome prediction.
    See GuidedDraw for what it returns."""
    n, k = len(branches[0].z1), spec.candidates
    og = spec.outcome_scale
    g = gens(seed, n * k, 3_000_000 + 100_000 * round_)

    def draw(br: Branch, c: int, gb: list[torch.Generator]):
        Z1 = br.z1.repeat_interleave(c, 0)
        ZB = None if br.extra is None else br.extra.repeat_interleave(c, 0)
        return batched(
            lambda a, b: bundle.sample_trajectories(
                "guided",
                Z1[a:b],
                None,
                gb[a:b],
                steps=spec.steps,
                sampler=spec.sampler,  # type: ignore[arg-type]
                guidance=[(goal, scale)],
                outcome_guidance=[(goal, og)] if og > 0 else (),
                frame_latents=None if ZB is None else ZB[a:b],
            ),
            len(Z1),
            spec.batch,
        )

    zs, qs, src = draw_by_branch(branches, k, g, draw)
    if spec.select == "outcome":
        # what executing each candidate is predicted to do, not what it claims to do
        # (a second view of the initial state also joins the prediction: its own reading
        # of where the door is, pooled with the first's; so does the reflected branch)
        def rep(t: torch.Tensor | None) -> torch.Tensor | None:
            return None if t is None else t.repeat_interleave(k, 0)

        preds = []
        for br in branches:
            mu, std = bundle.predict_outcome(
                rep(br.z1), br.world(qs).flatten(0, 1), rep(br.extra), rep(br.views1)
            )
            preds.append((mu.view(n, k), std.view(n, k)))
        mu, std = pool_outcomes(bundle, preds)
        p = goal_probability(mu, std, goal)
        # ranked by log P: P itself rounds to 1.0 for most confident candidates, and ties
        # would fall to seed order; log P still orders them by their margin over the
        # threshold in predicted standard deviations
        score = goal_log_probability(mu, std, goal)
    else:
        # the clean classifier on the sampled final state (learned criterion; the door
        # predicates do not change under the reflection)
        p = bundle.classify(zs[:, :, -1].reshape(n * k, -1), [goal])[goal].view(n, k)
        score = p
    p, score = p.cpu(), score.cpu()
    if k == 1:
        first = torch.zeros(n, 1, dtype=torch.long)
        return GuidedDraw(zs, qs, p, score, first[:, 0], src, first)
    surf = start_surfaces(bundle, branches, spec)
    order = torch.from_numpy(
        np.stack(
            [
                rank_clear_starts(
                    qs[i], clouds[i], score[i].numpy(), None if surf is None else surf[i]
                )
                for i in range(n)
            ]
        )
    )
    return GuidedDraw(zs, qs, p, score, order[:, 0], src, order)


def _closed_loop(
    bundle: ModelBundle,
    goal: str,
    eps: list,
    rows: list[dict[str, Any]],
    retries: int,
    seed: int,
    scale: float,
    spec: SamplingSpec,
    n_views: int = 1,
    executor: str = "tool",
) -> dict[str, Any] | None:
    """Re-observe, check the goal with the learned classifier, re-plan from the observed state
    (with n_views = 2 each check also takes the second view, see `run`)."""
    if retries <= 0:
        return None
    T = bundle.dims.horizon
    n_pts = bundle.dims.n_points
    theta = [r["final_angle"] for r in rows]
    attempts = [1] * len(eps)
    done = [False] * len(eps)
    # an episode any of whose executed starts was teleported where no move leads
    unreachable = [not r["start_reachable"] for r in rows]
    for rnd in range(1, retries + 1):
        # a fresh viewpoint per check: the robot cannot reuse the episode's first view's noise
        views = [int(e.view1 + 7919 * rnd) % (2**31) for e in eps]
        todo = [i for i in range(len(eps)) if not done[i]]
        if not todo:
            break
        clouds = np.stack([observe_cloud(eps[i], theta[i], views[i], n_pts) for i in todo])
        z = bundle.encode(torch.from_numpy(clouds))
        ok = bundle.classify(z, [goal])[goal] > 0.5
        for i, o in zip(todo, ok.tolist(), strict=True):
            done[i] = bool(o)
        replan = [i for i, o in zip(todo, ok.tolist(), strict=True) if not o]
        if not replan:
            break
        rows_r = [todo.index(i) for i in replan]
        branches, cl = observe_branches(
            bundle, [eps[i] for i in replan], clouds[rows_r], z[rows_r], spec, n_views,
            [theta[i] for i in replan], [views[i] for i in replan],
        )  # fmt: skip
        draw = _guided_samples(bundle, goal, branches, cl, seed, rnd, scale, spec)
        for m, i in enumerate(replan):
            r, _ = execute_preferred(
                eps[i], draw.qs[m, :, : T - 1].numpy(), draw.order[m].numpy(), theta[i],
                executor, cl[m],
            )  # fmt: skip
            theta[i] = r["final_angle"]
            unreachable[i] = unreachable[i] or not r["start_reachable"]
            attempts[i] += 1
    succ = np.array([satisfied(goal, t) for t in theta])
    feasible = _feasible(goal, rows)
    unr = np.array(unreachable)
    return {
        "retries": retries,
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
