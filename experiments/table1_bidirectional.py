"""Table I: bidirectional sampling p(q_1..q_{T-1} | o, z_1, z_T), executed in PyBullet.

For each episode: random held-out asset, pose, initial / target angle (the data collection's
distribution) and random viewpoints; the robot reads both observations, asks the choice rule
(planner_client.samplers.PushSampler, through a sampler client) for its pushes, executes the
preferred one's q_1..q_{T-1} from theta_1 and the table reports |theta_final - theta_target|
(mean, standard error). The regression and EBM baselines run on the same latents.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from experiments.arm_execution import arm_failures, arm_fallbacks, executor_session
from experiments.closed_loop import closed_loop
from experiments.common import (
    DOOR_VISIBLE_POINTS,
    Episode,
    door_points,
    episode_seeds,
    execute_preferred,
    gens,
    load_assets,
    make_episodes,
    mean_se,
    observe_views,
    plot_trajectory,
    scripted_expert,
)
from planner_client.samplers import HEADLINE, Protocol, PushSampler, Reading
from shared_schemas.client import SamplerClientBase

SELECTIONS = {
    "outcome": "among candidates whose q_1 is clear of the observed initial cloud, the one the "
    "push-outcome model expects to end nearest the angle read from the target cloud",
    "clearance": "first candidate whose q_1 is clear of the observed initial cloud",
    "medoid": "medoid of candidates' q",
}
METHODS = ("diffusion", "regression", "ebm")


@dataclass
class Table1Config:
    """One Table I run; the defaults are the headline protocol on 100 episodes of seed 0."""

    episodes: int = 100
    seed: int = 0
    assets: list[str] | None = None  # URDF paths; None: the held-out procedural assets
    # the named protocol (planner_client.samplers.PROTOCOLS); Table I runs its bidirectional
    # decision
    protocol: Protocol = HEADLINE
    methods: tuple[str, ...] = METHODS
    # tool: the floating tool teleported to q_1; arm: the Panda executes every push, every
    # method's, the closed loop's and the scripted pusher's (experiments.arm_execution)
    executor: str = "tool"
    plots: Path | None = None
    n_plots: int = 4


def run(client: SamplerClientBase, cfg: Table1Config | None = None) -> dict[str, Any]:
    """Table I through `client` (services.inprocess.InProcessSamplerClient, or a running
    service's HTTP / Zenoh client). The baselines need the models in process: against a
    remote service only the diffusion row is measured."""
    cfg = cfg or Table1Config()
    for m in cfg.methods:
        if m not in METHODS:
            raise ValueError(f"unknown method {m!r}; expected some of {METHODS}")
    with executor_session(cfg.executor):
        return _run(client, cfg)


def _run(client: SamplerClientBase, cfg: Table1Config) -> dict[str, Any]:
    t0 = time.time()
    p = cfg.protocol.bidirectional
    sampler = PushSampler(client, cfg.protocol)
    select = sampler.bidirectional_select()
    info = sampler.info
    T, n_pts = info.dims.horizon, info.dims.n_points
    eps = make_episodes(load_assets(cfg.assets), cfg.episodes, cfg.seed)
    r1 = sampler.read([observe_views(e, e.theta1, e.view1, n_pts, p.views) for e in eps])
    rT = sampler.read([observe_views(e, e.thetaT, e.viewT, n_pts, p.views) for e in eps])
    # the angle each target observation asks for, as the robot reads it
    aT = np.array([r.angle for r in rT], dtype=np.float64)
    bundle = getattr(client, "bundle", None)  # the baselines are not served
    results: dict[str, Any] = {}
    per: dict[str, list[dict]] = {}
    for method in cfg.methods:
        if method != "diffusion" and (bundle is None or method not in bundle.models):
            continue
        ts = time.time()
        if method == "diffusion":
            cands = sampler.toward_target(r1, rT, episode_seeds(cfg.seed, len(eps), p.candidates))
            preferred = [(c.q[:, : T - 1], c.preferred(p.fallbacks)) for c in cands]
        else:
            q = _baseline(bundle, method, r1, rT, cfg.seed)
            preferred = [(q[i : i + 1, : T - 1], np.zeros(1, dtype=int)) for i in range(len(eps))]
        sample_s = time.time() - ts
        rows = []
        for e, (qs, order), r in zip(eps, preferred, r1, strict=True):
            row, _ = execute_preferred(e, qs, order, None, cfg.executor, r.cloud)
            row["error"] = abs(row["final_angle"] - e.thetaT)
            row.update(theta1=e.theta1, thetaT=e.thetaT, asset=e.asset.asset_id)
            rows.append(row)
        results[method] = _summary(rows, eps, cfg.executor)
        results[method]["sample_seconds"] = round(sample_s, 2)
        per[method] = rows
        if method == "diffusion":
            if p.retries > 0:
                results[method]["closed_loop"] = _closed_loop(
                    sampler, eps, rT, aT, rows, cfg.seed, cfg.executor
                )
            if cfg.plots is not None:
                for i in range(min(cfg.n_plots, len(eps))):
                    c, j = cands[i], cands[i].best
                    plot_trajectory(
                        client,
                        c.z[j],
                        c.q[j],
                        cfg.plots / f"table1_{method}_ep{i:03d}.png",
                        f"Table I {method}: theta1={eps[i].theta1:.2f} "
                        f"target={eps[i].thetaT:.2f} final={rows[i]['final_angle']:.2f}",
                        rows[i]["states"],
                        c.plane_of(j),
                    )
    return {
        "table": "I (bidirectional)",
        "episodes": cfg.episodes,
        "seed": cfg.seed,
        "protocol": cfg.protocol.name,
        "config": p.model_dump(),
        "sampler": p.sampler,
        "steps": p.steps or info.default_steps,
        "candidates": p.candidates,
        "selection": SELECTIONS[select] if p.candidates > 1 else "single sample",
        "outcome_guidance_scale": p.outcome_scale,
        "views": p.views,
        "mirror": sampler.mirror and p.mirror,
        "surface_check": p.surface_check,
        "executor": cfg.executor,
        # how far the angle read from the target cloud is from the true target: no push
        # aimed at the reading can do better on average
        "target_reading_error": float(np.mean(np.abs(aT - [e.thetaT for e in eps]))),
        "assets": sorted({e.asset.asset_id for e in eps}),
        "model_version": info.models[0].version if info.models else None,
        "results": results,
        "scripted_expert": _scripted_expert(eps, cfg.seed, T, cfg.executor),
        "mean_abs_angle_change": float(np.mean([abs(e.thetaT - e.theta1) for e in eps])),
        "door_visibility": _door_visibility(eps, r1, rT, aT, per),
        "seconds": round(time.time() - t0, 1),
        "per_episode": per,
    }


def _summary(rows: list[dict[str, Any]], eps: list[Episode], executor: str) -> dict[str, Any]:
    err = [r["error"] for r in rows]
    m, se = mean_se(err)
    return {
        "mean_error": m,
        "stderr": se,
        "median_error": float(np.median(err)),
        "within_0.1rad": float(np.mean([x < 0.1 for x in err])),
        "contact_rate": float(np.mean([r["contact"] for r in rows])),
        # q_1 behind a door whose gap is narrower than the tool (teleported there)
        "enclosed_start_rate": float(np.mean([r["start_enclosed"] for r in rows])),
        # enclosed, or the tool's centre inside the object (see Table II); the strict error
        # scores such a push as not executed: the door stays where it was
        "unreachable_start_rate": float(np.mean([not r["start_reachable"] for r in rows])),
        # pushes the arm could not plan (left unexecuted), by stage
        "arm_plan_failures": arm_failures(rows) if executor == "arm" else None,
        # pushes the arm executed instead of the pick, which it could not plan
        "arm_fallbacks": arm_fallbacks(rows) if executor == "arm" else None,
        "mean_error_reachable_starts": float(
            np.mean(
                [
                    r["error"] if r["start_reachable"] else abs(e.theta1 - e.thetaT)
                    for r, e in zip(rows, eps, strict=True)
                ]
            )
        ),
    }


def _baseline(bundle: Any, method: str, r1: list[Reading], rT: list[Reading], seed: int):
    """The regression / EBM baseline's one sample per episode [n, T, 3] from the first
    views' latents (in process: the service does not serve the baselines)."""
    z1 = torch.from_numpy(np.stack([r.z[0] for r in r1]))
    zT = torch.from_numpy(np.stack([r.z[0] for r in rT]))
    with torch.no_grad():
        if method == "regression":
            q = bundle.models["regression"](z1, zT)
        else:
            q = bundle.models["ebm"].sample(z1, zT, gens(seed, len(z1), 7_000_000))
    return q.detach().cpu().numpy().astype(np.float64)


def _closed_loop(
    sampler: PushSampler,
    eps: list[Episode],
    rT: list[Reading],
    aT: np.ndarray,
    rows: list[dict[str, Any]],
    seed: int,
    executor: str,
) -> dict[str, Any]:
    """experiments.closed_loop with the "at target" test of the learned angle reading
    (PushSampler.at_target, aT read from the target observations); a re-plan samples from
    the new observation towards the same target (the same candidates and selection)."""
    p = sampler.protocol.bidirectional
    loop = closed_loop(
        sampler, eps, rows, p.retries, p.views, p.fallbacks, executor,
        accept=lambda now, todo: sampler.at_target(now, aT[todo]),
        replan=lambda now, idx, rnd: sampler.toward_target(
            now, [rT[i] for i in idx],
            episode_seeds(seed, len(idx), p.candidates, 5_000_000 + 100_000 * rnd), aT[idx],
        ),
    )  # fmt: skip
    theta, attempts, done, unreachable, strict = (
        loop.theta, loop.attempts, loop.done, loop.unreachable, loop.strict
    )  # fmt: skip
    err = [abs(t - e.thetaT) for t, e in zip(theta, eps, strict=True)]
    m, se = mean_se(err)
    return {
        "retries": p.retries,
        "at_target_tol": p.at_target_tol,
        "mean_error": m,
        "stderr": se,
        "median_error": float(np.median(err)),
        "within_0.1rad": float(np.mean([e < 0.1 for e in err])),
        "mean_attempts": float(np.mean(attempts)),
        "stopped_by_test": float(np.mean(done)),
        "unreachable_start_episodes": int(sum(unreachable)),
        "mean_error_reachable_starts": float(
            np.mean([abs(t - e.thetaT) for t, e in zip(strict, eps, strict=True)])
        ),
    }


def _scripted_expert(eps: list, seed: int, T: int, executor: str = "tool") -> dict[str, Any]:
    """The reference of experiments.common.scripted_expert (the data's demonstrator with the
    simulator's true state) on the same episodes; a refused push leaves the door where it
    was."""
    errs, refused, unreachable = [], 0, 0
    for e in eps:
        r = scripted_expert(e, e.thetaT, seed, T, executor)
        if r is None:
            refused += 1
            errs.append(abs(e.theta1 - e.thetaT))
            continue
        errs.append(abs(r["final_angle"] - e.thetaT))
        unreachable += not r["start_reachable"]
    m, se = mean_se(errs)
    return {
        "mean_error": m,
        "stderr": se,
        "median_error": float(np.median(errs)),
        "refused": refused,
        "unreachable_start_rate": unreachable / len(eps),
    }


def _door_visibility(
    eps: list[Episode],
    r1: list[Reading],
    rT: list[Reading],
    aT: np.ndarray,
    per: dict[str, list[dict]],
) -> dict[str, Any] | None:
    """How the first views show the door (simulator truth): clouds with fewer than
    DOOR_VISIBLE_POINTS door points, the reading error with and without the door in view,
    and each method's error split by whether its initial cloud shows the door. Also records
    each episode's count in its `per` rows (`initial_door_points`)."""
    if any(r.angle is None for r in r1):
        return None
    n1 = np.array([door_points(e, r.clouds[0], e.theta1) for e, r in zip(eps, r1, strict=True)])
    nT = np.array([door_points(e, r.clouds[0], e.thetaT) for e, r in zip(eps, rT, strict=True)])
    e1 = np.abs(np.array([r.angle for r in r1], dtype=np.float64) - [e.theta1 for e in eps])
    eT = np.abs(aT - [e.thetaT for e in eps])
    seen1, seenT = n1 >= DOOR_VISIBLE_POINTS, nT >= DOOR_VISIBLE_POINTS

    def mean(x: np.ndarray, m: np.ndarray) -> float | None:
        return float(x[m].mean()) if m.any() else None

    out: dict[str, Any] = {
        "min_door_points": DOOR_VISIBLE_POINTS,
        "initial_clouds_without_door": int((~seen1).sum()),
        "target_clouds_without_door": int((~seenT).sum()),
        "initial_reading_error": {"door_in_view": mean(e1, seen1), "no_door": mean(e1, ~seen1)},
        "target_reading_error": {"door_in_view": mean(eT, seenT), "no_door": mean(eT, ~seenT)},
        "mean_error_by_initial_view": {},
    }
    for method, rows in per.items():
        err = np.array([r["error"] for r in rows])
        out["mean_error_by_initial_view"][method] = {
            "door_in_view": mean(err, seen1),
            "no_door": mean(err, ~seen1),
        }
        for r, k in zip(rows, n1, strict=True):
            r["initial_door_points"] = int(k)
    return out


def format_table(res: dict[str, Any]) -> str:
    lines = [
        f"Table I  episodes={res['episodes']} seed={res['seed']} "
        f"sampler={res['sampler']}/{res['steps']} "
        f"candidates={res['candidates']} outcome guidance={res.get('outcome_guidance_scale', 0):g}",
        f"{'method':12s} {'mean err (rad)':>15s} {'stderr':>8s} {'median':>8s} {'<0.1':>6s}",
    ]
    for k, v in res["results"].items():
        lines.append(
            f"{k:12s} {v['mean_error']:15.3f} {v['stderr']:8.3f} {v['median_error']:8.3f} "
            f"{v['within_0.1rad']:6.2f}  {100 * v.get('unreachable_start_rate', 0.0):.0f} % "
            f"unreachable starts (strict {v.get('mean_error_reachable_starts', 0.0):.3f})"
        )
    for k, v in res["results"].items():
        c = v.get("closed_loop")
        if c:
            lines.append(
                f"{k + ' closed loop':12s} {c['mean_error']:15.3f} {c['stderr']:8.3f} "
                f"{c['median_error']:8.3f} {c['within_0.1rad']:6.2f}  ({c['retries']} retries, "
                f"mean attempts {c['mean_attempts']:.2f}, "
                f"{c['unreachable_start_episodes']} with an unreachable start, strict "
                f"{c['mean_error_reachable_starts']:.3f})"
            )
    ex = res.get("scripted_expert")
    if ex:
        lines.append(
            "scripted expert (true state, the data demonstrator): mean err "
            f"{ex['mean_error']:.3f} ({ex['stderr']:.3f}), median {ex['median_error']:.3f}, "
            f"refused {ex['refused']}"
        )
    dv = res.get("door_visibility")
    if dv and dv["mean_error_by_initial_view"].get("diffusion"):
        d = dv["mean_error_by_initial_view"]["diffusion"]
        seen, no = (("-" if v is None else f"{v:.3f}") for v in (d["door_in_view"], d["no_door"]))
        lines.append(
            f"initial clouds showing no door (< {dv['min_door_points']} points): "
            f"{dv['initial_clouds_without_door']}; diffusion open loop {seen} rad where the "
            f"door is in view, {no} where it is not"
        )
    if "target_reading_error" in res:
        lines.append(
            f"target angle read from the target clouds: mean error "
            f"{res['target_reading_error']:.3f} rad (what a push aimed at the reading cannot beat)"
        )
    if res.get("executor") == "arm":
        fails = {m: r["arm_plan_failures"] or "none" for m, r in res["results"].items()}
        lines.append(f"executed by the Panda; pushes it could not plan (left unexecuted): {fails}")
    lines.append("paper: diffusion 0.094 (0.009), regression 0.127 (0.021), EBM 0.191 (0.021)")
    return "\n".join(lines)
