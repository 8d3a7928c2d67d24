"""Table I: bidirectional sampling p(q_1..q_{T-1} | o, z_1, z_T), executed in PyBullet.

For each episode: random held-out asset, pose, initial / target angle (the data collection's
distribution) and two random viewpoints; encode both clouds; sample q with each method; execute
q_1..q_{T-1} from theta_1 and report |theta_final - theta_target| (mean, standard error).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

import numpy as np
import torch

from experiments.arm_execution import ARM_FALLBACKS, arm_failures, arm_fallbacks, uses_executor
from experiments.common import (
    DOOR_VISIBLE_POINTS,
    Branch,
    SamplingSpec,
    batched,
    check_views,
    door_points,
    draw_by_branch,
    execute_preferred,
    frame_report,
    gens,
    load_assets,
    make_episodes,
    mean_se,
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

ArrayT = TypeVar("ArrayT", torch.Tensor, np.ndarray)

SELECTIONS = {
    "outcome": "among candidates whose q_1 is clear of the observed initial cloud, the one the "
    "push-outcome model expects to end nearest the angle read from the target cloud",
    "clearance": "first candidate whose q_1 is clear of the observed initial cloud",
    "medoid": "medoid of candidates' q",
}


def medoid(q: torch.Tensor) -> int:
    """Index of the candidate with the smallest summed distance to the others."""
    flat = q.flatten(1)
    return int(torch.cdist(flat, flat).sum(1).argmin())


@uses_executor
def run(
    bundle: ModelBundle,
    episodes: int = 100,
    seed: int = 0,
    assets: list[str] | None = None,
    sampler: str = "ddpm",
    steps: int | None = None,
    candidates: int = 1,
    select: str = "auto",
    methods: tuple[str, ...] = ("diffusion", "regression", "ebm"),
    plots: Path | None = None,
    n_plots: int = 4,
    batch: int = 64,
    retries: int = 0,
    at_target_tol: float = 0.06,
    outcome_scale: float = 0.0,
    views: int = 1,
    mirror: bool = False,
    surface_check: bool = True,
    executor: str = "tool",
) -> dict[str, Any]:
    """`views` = 2: every observation (initial, target and each closed-loop check) is two
    clouds from two viewpoints. The first conditions the sampler; the angle is read from
    both together, both latents also locate the door frame the samples are placed and scored
    in, both initial latents predict each candidate's outcome, and both initial clouds are
    the clearance test's cloud. 1 is the paper's protocol.

    `mirror`: every observation is also read through the scene's mirror plane (the same
    clouds, no extra view; SamplingSpec.mirror).

    `surface_check`: among the candidates whose q_1 is clear of the observed cloud, prefer
    those whose q_1 also keeps off the complete surface the decoder reconstructs from z_1
    (SamplingSpec.surface_check).

    `executor` "arm": the Panda executes every push, every method's, the closed loop's and
    the scripted pusher's (experiments.arm_execution; the paper's Table III execution),
    instead of the floating tool teleported to q_1. It plans around the observed cloud and,
    when it cannot plan the pick, executes the next diffusion candidate it can."""
    t0 = time.time()
    T = bundle.dims.horizon
    check_views(views)
    select = resolve_selection(bundle, select, SELECTIONS, "clearance")
    spec = SamplingSpec(
        sampler, steps, candidates, select, outcome_scale, batch, mirror, surface_check
    )
    eps = make_episodes(load_assets(assets), episodes, seed)
    obs = observe_episodes(bundle, eps)
    z1, zT = obs["z1"], obs["zT"]
    clouds1, aT, branches = observe_views(bundle, eps, obs, views, mirror)
    results: dict[str, Any] = {}
    per: dict[str, list[dict]] = {}
    for method in methods:
        if (
            method not in ("diffusion", "regression", "ebm")
            or method not in bundle.models
            and method != "diffusion"
        ):
            continue
        ts = time.time()
        zs = None
        if method == "diffusion":
            g = gens(seed, len(eps) * candidates)
            zs, q, planes, ranked = _candidates(bundle, branches, aT, clouds1, g, spec)
        elif method == "regression":
            with torch.no_grad():
                q = bundle.models["regression"](z1, zT)
        else:
            q = bundle.models["ebm"].sample(z1, zT, gens(seed, len(eps), 7_000_000))
        sample_s = time.time() - ts
        if method != "diffusion":
            ranked = q[:, None]  # one sample: nothing to fall back on
        rows = []
        for i, e in enumerate(eps):
            # the arm falls back on the next diffusion candidates when it cannot plan the pick
            cands = ranked[i, :, : T - 1].numpy()
            r, _ = execute_preferred(e, cands, np.arange(len(cands)), None, executor, clouds1[i])
            r["error"] = abs(r["final_angle"] - e.thetaT)
            r.update(theta1=e.theta1, thetaT=e.thetaT, asset=e.asset.asset_id)
            rows.append(r)
        m, se = mean_se([r["error"] for r in rows])
        results[method] = {
            "mean_error": m,
            "stderr": se,
            "median_error": float(np.median([r["error"] for r in rows])),
            "within_0.1rad": float(np.mean([r["error"] < 0.1 for r in rows])),
            "sample_seconds": round(sample_s, 2),
            "contact_rate": float(np.mean([r["contact"] for r in rows])),
            # q_1 behind a door whose gap is narrower than the tool (teleported there)
            "enclosed_start_rate": float(np.mean([r["start_enclosed"] for r in rows])),
            # enclosed, or the tool's centre inside the object (see Table II); the strict
            # error scores such a push as not executed: the door stays where it was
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
        per[method] = rows
        if method == "diffusion" and retries > 0:
            results[method]["closed_loop"] = _closed_loop(
                bundle, eps, branches, aT, rows, retries, seed, at_target_tol, spec, views,
                executor,
            )  # fmt: skip
        if plots is not None and zs is not None:
            for i in range(min(n_plots, len(eps))):
                plot_trajectory(
                    bundle,
                    zs[i],
                    q[i],
                    plots / f"table1_{method}_ep{i:03d}.png",
                    f"Table I {method}: theta1={eps[i].theta1:.2f} target={eps[i].thetaT:.2f} "
                    f"final={rows[i]['final_angle']:.2f}",
                    rows[i]["states"],
                    planes[i],
                )
    return {
        "table": "I (bidirectional)",
        "episodes": episodes,
        "seed": seed,
        "sampler": sampler,
        "steps": steps or bundle.diffpush.cfg.n_steps,
        "candidates": candidates,
        "selection": SELECTIONS[select] if candidates > 1 else "single sample",
        "outcome_guidance_scale": outcome_scale,
        "views": views,
        "mirror": mirror,
        "surface_check": surface_check,
        "executor": executor,
        "angle_reader": _reader_name(bundle),
        # how far the angle read from the target cloud is from the true target: no push
        # aimed at the reading can do better on average
        "target_reading_error": float(np.mean(np.abs(aT.numpy() - [e.thetaT for e in eps]))),
        "assets": sorted({e.asset.asset_id for e in eps}),
        "model_version": bundle.version,
        "results": results,
        "scripted_expert": _scripted_expert(eps, seed, T, executor),
        "mean_abs_angle_change": float(np.mean([abs(e.thetaT - e.theta1) for e in eps])),
        "door_frame_error": frame_report(bundle, eps, z1, zT),
        "door_visibility": _door_visibility(bundle, eps, obs, aT, per),
        "seconds": round(time.time() - t0, 1),
        "per_episode": per,
    }


class Chosen(NamedTuple):
    """Table I's diffusion candidates for n episodes, after the selection."""

    zs: torch.Tensor  # [n, T, d_z] the chosen candidate's latents
    q: torch.Tensor  # [n, T, 3] its world waypoints
    planes: list[float | None]  # the mirror plane its latents are reflected through
    ranked: torch.Tensor  # [n, m, T, 3] the first m candidates by preference (q first)


def _candidates(
    bundle: ModelBundle,
    branches: list[Branch],
    aT: torch.Tensor,
    clouds: np.ndarray,
    g: list[torch.Generator],
    spec: SamplingSpec,
) -> Chosen:
    """spec.candidates bidirectional samples per episode (generators: that many per row),
    drawn from the branches in turn (draw_candidates), guided by the push-outcome model
    towards the target angles aT (read from the target clouds) when spec.outcome_scale > 0;
    returns the chosen one and the first ARM_FALLBACKS by preference (Chosen; the mirror
    plane is None for the observed branch)."""
    n, k = len(branches[0].z1), spec.candidates
    target = None if spec.outcome_scale <= 0 else (aT, spec.outcome_scale)
    zs, qs, src = draw_candidates(bundle, branches, g, spec, target)
    if k == 1:
        order = np.zeros((n, 1), dtype=int)
    elif spec.select == "medoid":
        order = np.array([[medoid(qs[i])] for i in range(n)])
    else:
        score = _outcome_score(bundle, branches, aT, qs) if spec.select == "outcome" else None
        surf = start_surfaces(bundle, branches, spec)
        order = np.stack(
            [
                rank_clear_starts(
                    qs[i],
                    clouds[i],
                    None if score is None else score[i],
                    None if surf is None else surf[i],
                )
                for i in range(n)
            ]
        )
    rows = torch.arange(n)
    pick = order[:, 0].tolist()
    idx = torch.tensor(pick)
    ranked = qs[rows[:, None], torch.from_numpy(order[:, :ARM_FALLBACKS])]
    return Chosen(zs[rows, idx], qs[rows, idx], [branches[src[j]].plane_x for j in pick], ranked)


def draw_candidates(
    bundle: ModelBundle,
    branches: list[Branch],
    g: list[torch.Generator],
    spec: SamplingSpec,
    target: tuple[torch.Tensor, float] | None = None,
) -> tuple[torch.Tensor, torch.Tensor, list[int]]:
    """spec.candidates bidirectional samples per row, split between the branches
    (draw_by_branch's split, generators and returns). `target`: outcome guidance towards
    (angles [n], scale)."""

    def draw(branch: Branch, c: int, gb: list[torch.Generator]):
        assert branch.zT is not None

        def rep(t: torch.Tensor | None) -> torch.Tensor | None:
            return None if t is None else t.repeat_interleave(c, 0)

        tgt = None if target is None else (rep(target[0]), target[1])
        return _bidirectional(
            bundle, rep(branch.z1), rep(branch.zT), gb, spec, tgt, rep(branch.extra)
        )

    return draw_by_branch(branches, spec.candidates, g, draw)


def _reader_name(bundle: ModelBundle) -> str:
    return "angle estimator" if bundle.angle_estimator is not None else "encoder angle head"


def observe_views(
    bundle: ModelBundle, eps: list, obs: dict, views: int, mirror: bool = False
) -> tuple[np.ndarray, torch.Tensor, list[Branch]]:
    """What `views` observations give Table I (and its ranking audit), from observe_episodes'
    `obs`: (initial clouds [n, N*views, 3] for the clearance test, the target angles aT [n]
    read from all target clouds, the branches: the observed one, with `extra` [n, 2, d_z] =
    the second views' (z_1, z_T) latents and `views1` [n, 1, d_z] = the initial state's
    second-view latent when views = 2, then with `mirror` the same clouds reflected)."""
    clouds1, cloudsT, extra, views1 = obs["cloud1"], obs["cloudT"], None, None
    c1b = cTb = None
    if views == 2:
        z1b, c1b = second_view(bundle, eps, [e.theta1 for e in eps], [e.view1 for e in eps])
        zTb, cTb = second_view(bundle, eps, [e.thetaT for e in eps], [e.viewT for e in eps])
        clouds1 = np.concatenate([clouds1, c1b], 1)
        cloudsT = np.concatenate([cloudsT, cTb], 1)
        extra = torch.stack([z1b, zTb], 1)
        views1 = z1b[:, None]
    branches = [Branch(obs["z1"], obs["zT"], extra, views1)]
    if mirror:
        second = None if c1b is None else [c1b, cTb]
        branches.append(
            mirror_branch(
                bundle, obs["cloud1"], obs["cloudT"], second, None if c1b is None else [c1b]
            )
        )
    # the angle each target cloud asks for, as the robot reads it (selection, closed loop)
    latents = obs["zT"] if views == 1 else None
    aT = bundle.read_angle(torch.from_numpy(cloudsT), latents=latents).cpu()
    return clouds1, aT, branches


def expected_error_score(mu: ArrayT, std: ArrayT, target: ArrayT) -> ArrayT:
    """Minus the expected squared error (mean error^2 + variance) of predicted final angles
    N(mu, std^2) [n, k] to the target angles [n] (tensors or arrays alike)."""
    return -((mu - target[:, None]) ** 2 + std**2)


def _outcome_score(
    bundle: ModelBundle, branches: list[Branch], aT: torch.Tensor, qs: torch.Tensor
) -> np.ndarray:
    """expected_error_score of the push-outcome model's prediction for each candidate [n, k]
    against the target angles aT [n] (outcome_prediction's)."""
    mu, std = outcome_prediction(bundle, branches, qs)
    return expected_error_score(mu, std, aT.to(bundle.device)).cpu().numpy()


def outcome_prediction(
    bundle: ModelBundle, branches: list[Branch], qs: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The push-outcome model's (mean, std) [n, k] for world candidates qs [n, k, T, 3]: per
    branch, q read in the door frame of both observations (and of the second views' latents
    `extra` when given), predicted from z1 and the initial state's other views `views1`
    together when given; the branches' predictions pooled (pool_outcomes)."""
    n, k = qs.shape[:2]
    preds = []
    for b in branches:
        assert b.zT is not None
        others = b.zT if b.extra is None else torch.cat([b.zT[:, None], b.extra], 1)
        mu, std = bundle.predict_outcome(  # no_grad inside
            b.z1.repeat_interleave(k, 0),
            b.world(qs).flatten(0, 1),
            others.repeat_interleave(k, 0),
            None if b.views1 is None else b.views1.repeat_interleave(k, 0),
        )
        preds.append((mu.view(n, k), std.view(n, k)))
    return pool_outcomes(bundle, preds)


def _bidirectional(
    bundle: ModelBundle,
    z1: torch.Tensor,
    zT: torch.Tensor,
    g: list[torch.Generator],
    spec: SamplingSpec,
    target: tuple[torch.Tensor, float] | None = None,
    extra: torch.Tensor | None = None,
) -> list[torch.Tensor]:
    """(zs, qs) of bidirectional samples for each row of (z1, zT), in batches (optionally
    guided towards target = (angles [rows], scale) by the push-outcome model; `extra`: other
    views' latents [rows, V, d_z] that also locate the door frame)."""
    return batched(
        lambda a, b: bundle.sample_trajectories(
            "bidirectional",
            z1[a:b],
            zT[a:b],
            g[a:b],
            steps=spec.steps,
            sampler=spec.sampler,  # type: ignore[arg-type]
            outcome_target=None if target is None else (target[0][a:b], target[1]),
            frame_latents=None if extra is None else extra[a:b],
        ),
        len(z1),
        spec.batch,
    )


def _closed_loop(
    bundle: ModelBundle,
    eps: list,
    branches: list[Branch],
    aT: torch.Tensor,
    rows: list[dict[str, Any]],
    retries: int,
    seed: int,
    tol: float,
    spec: SamplingSpec,
    n_views: int = 1,
    executor: str = "tool",
) -> dict[str, Any]:
    """What a robot would do after the open-loop push: observe the door again from a fresh
    viewpoint, test "at target" with the learned angle reading (|a(cloud') - aT| < tol, aT read
    from the target clouds), and if not, sample again bidirectionally from (z', z_T) (the same
    candidates and selection) and execute from there. The true angle only scores the result.
    `branches`: the open loop's, whose target latents (z_T, and its second view's with
    n_views = 2: each check then also takes a second view, see `run`) every re-plan keeps;
    a reflected branch reads each new observation through its mirror plane too."""
    T = bundle.dims.horizon
    n_pts = bundle.dims.n_points
    theta = [r["final_angle"] for r in rows]
    attempts = [1] * len(eps)
    done = [False] * len(eps)
    unreachable = [not r["start_reachable"] for r in rows]  # any attempt's, see Table II
    # strict: the door where it was before the first unreachable attempt (the robot could
    # not have executed that one, nor planned from its result)
    strict = [e.theta1 if u else t for e, u, t in zip(eps, unreachable, theta, strict=True)]
    for rnd in range(1, retries + 1):
        todo = [i for i in range(len(eps)) if not done[i]]
        if not todo:
            break
        views = [int(eps[i].view1 + 7919 * rnd) % (2**31) for i in todo]
        clouds = np.stack(
            [observe_cloud(eps[i], theta[i], v, n_pts) for i, v in zip(todo, views, strict=True)]
        )
        first = clouds
        z = bundle.encode(torch.from_numpy(clouds))
        zb = cb = None
        if n_views == 2:
            zb, cb = second_view(bundle, [eps[i] for i in todo], [theta[i] for i in todo], views)
            clouds = np.concatenate([clouds, cb], 1)
        a = bundle.read_angle(torch.from_numpy(clouds), latents=z if zb is None else None).cpu()
        ok = ((a - aT[todo]).abs() < tol).tolist()
        replan = [m for m, o in enumerate(ok) if not o]
        for m, o in enumerate(ok):
            done[todo[m]] = bool(o)
        if not replan:
            break
        idx = [todo[m] for m in replan]
        g = gens(seed, len(idx) * spec.candidates, 5_000_000 + 100_000 * rnd)
        now = [_replan_branch(branches[0], z, zb, replan, idx)]
        if len(branches) > 1:
            zm = bundle.encode_mirrored(torch.from_numpy(first))
            zbm = None if cb is None else bundle.encode_mirrored(torch.from_numpy(cb))
            now.append(_replan_branch(branches[1], zm, zbm, replan, idx))
        ranked = _candidates(bundle, now, aT[idx], clouds[replan], g, spec).ranked
        for m, i in enumerate(idx):
            cands = ranked[m, :, : T - 1].numpy()
            r, _ = execute_preferred(
                eps[i], cands, np.arange(len(cands)), theta[i], executor, clouds[replan[m]]
            )
            theta[i] = r["final_angle"]
            unreachable[i] = unreachable[i] or not r["start_reachable"]
            if not unreachable[i]:
                strict[i] = theta[i]
            attempts[i] += 1
    err = [abs(t - e.thetaT) for t, e in zip(theta, eps, strict=True)]
    m, se = mean_se(err)
    return {
        "retries": retries,
        "at_target_tol": tol,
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


def _replan_branch(
    start: Branch, z: torch.Tensor, zb: torch.Tensor | None, replan: list[int], idx: list[int]
) -> Branch:
    """A closed-loop re-plan's branch: the new observation's latents z (and its second
    view's zb) at rows `replan`, read like the open loop's branch `start` (as observed or
    reflected), with its target latents at episodes `idx`."""
    assert start.zT is not None
    if zb is None:
        return Branch(z[replan], start.zT[idx], plane_x=start.plane_x)
    assert start.extra is not None
    extra = torch.stack([zb[replan], start.extra[idx, 1]], 1)
    return Branch(z[replan], start.zT[idx], extra, zb[replan][:, None], start.plane_x)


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
    bundle: ModelBundle, eps: list, obs: dict, aT: torch.Tensor, per: dict[str, list[dict]]
) -> dict[str, Any] | None:
    """How the first views show the door (simulator truth): clouds with fewer than
    DOOR_VISIBLE_POINTS door points, the reading error with and without the door in view,
    and each method's error split by whether its initial cloud shows the door. Also records
    each episode's count in its `per` rows (`initial_door_points`)."""
    if not bundle.reads_angle:
        return None
    n1 = np.array([door_points(e, c, e.theta1) for e, c in zip(eps, obs["cloud1"], strict=True)])
    nT = np.array([door_points(e, c, e.thetaT) for e, c in zip(eps, obs["cloudT"], strict=True)])
    a1 = bundle.read_angle(torch.from_numpy(obs["cloud1"])).cpu().numpy()
    e1 = np.abs(a1 - [e.theta1 for e in eps])
    eT = np.abs(aT.numpy() - [e.thetaT for e in eps])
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
    fe = res.get("door_frame_error")
    if fe:
        lines.append(
            f"DiffPush door frame from (z_1, z_T): origin {100 * fe['origin_m']:.1f} cm, "
            f"e_r {fe['e_r_deg']:.1f} deg, side flips {100 * fe['side_flips']:.0f} %"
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
            f"target angle read by the {res['angle_reader']}: mean error "
            f"{res['target_reading_error']:.3f} rad (what a push aimed at the reading cannot beat)"
        )
    if res.get("executor") == "arm":
        fails = {m: r["arm_plan_failures"] or "none" for m, r in res["results"].items()}
        lines.append(f"executed by the Panda; pushes it could not plan (left unexecuted): {fails}")
    lines.append("paper: diffusion 0.094 (0.009), regression 0.127 (0.021), EBM 0.191 (0.021)")
    return "\n".join(lines)
