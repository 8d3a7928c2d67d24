"""Ranking audit: how much of Table I's error is the choice among DiffPush's candidates.

Table I executes one of K bidirectional candidates per episode: among those whose q_1 clears
the observed cloud, the one the push-outcome model expects to end nearest the angle read from
the target cloud. This harness draws the same candidates (same episodes, generators and
sampler as `table1_bidirectional.run`), executes *all* of them in PyBullet and splits the open
loop's error into its parts:

- `picked_by_outcome`: Table I's open-loop figure (same choice, same execution);
- `picked_with_true_target`: the same model aimed at the true target (reading error removed);
- `best_in_hindsight`: the best executed candidate (what a perfect ranking would give);
- `first_clear`: no ranking at all;
- `target_reading`: |reading - target|, the floor of any push aimed at the reading;
- `kinematic_true_geometry`: candidates ranked by a kinematic door fed the simulator's true
  geometry (experiments/kinematic_push.py), what ranking buys when geometry is known.

`run_guided` does the same for Table II: it executes all of a goal's guided candidates and
reports the success of the one picked (Table II's open loop), of the first clear one, of any
(best in hindsight) and of the one a kinematic door with the true geometry would pick.

With `save` it writes every candidate's waypoints, predictions and executed outcome (npz), so
other selection rules can be studied offline without executing again.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from experiments.common import (
    Episode,
    episode_seeds,
    execute,
    hinge_frame,
    load_assets,
    make_episodes,
    mean_se,
    observe_views,
)
from experiments.kinematic_push import sweep_final_angle, true_geometry
from experiments.table2_guided import satisfied
from planner_client.samplers import (
    HEADLINE,
    Protocol,
    PushCandidates,
    PushSampler,
    expected_error_score,
)
from services.models.classifiers import DOOR_RULES
from shared_schemas.client import SamplerClientBase
from sim.perception.clearance import pick_by_clearance, start_clearance_m

# a candidate that leaves the door within this of where it was did not move it
MOVED_RAD = 0.02


@dataclass
class AuditConfig:
    """One ranking audit: the tables' candidates (same protocol, episodes and seeds), all
    executed. `goal` set: Table II's guided candidates for it (run_guided)."""

    episodes: int = 100
    seed: int = 0
    assets: list[str] | None = None
    protocol: Protocol = HEADLINE
    goal: str | None = None
    kinematic: bool = True  # also rank by a kinematic door fed the true geometry
    save: Path | None = None  # npz of every candidate and its outcome
    plot: Path | None = None  # predicted vs executed (PNG)


def run(client: SamplerClientBase, cfg: AuditConfig | None = None) -> dict[str, Any]:
    """Table I's candidates, all executed (same episodes, seeds and selection rule)."""
    cfg = cfg or AuditConfig()
    p = cfg.protocol.bidirectional
    sampler = PushSampler(client, cfg.protocol)
    _check_rankable(sampler, p.candidates)
    t0 = time.time()
    T, n_pts, k = sampler.info.dims.horizon, sampler.info.dims.n_points, p.candidates
    eps = make_episodes(load_assets(cfg.assets), cfg.episodes, cfg.seed)
    n = len(eps)
    r1 = sampler.read([observe_views(e, e.theta1, e.view1, n_pts, p.views) for e in eps])
    rT = sampler.read([observe_views(e, e.thetaT, e.viewT, n_pts, p.views) for e in eps])
    aT = np.array([r.angle for r in rT], dtype=np.float64)
    cands = sampler.toward_target(r1, rT, episode_seeds(cfg.seed, n, k))  # Table I's
    qs = np.stack([c.q for c in cands])
    mu = np.stack([c.predicted_angle for c in cands])  # type: ignore[arg-type]
    std = np.stack([c.predicted_std for c in cands])  # type: ignore[arg-type]
    tT = np.array([e.thetaT for e in eps])
    t1 = np.array([e.theta1 for e in eps])
    clearance = np.stack([c.cloud_clearance for c in cands])
    clear = clearance >= start_clearance_m()
    surface_clearance = _surface_clearances(cands)
    final, kin, enclosed, reachable = _execute_all(
        eps, qs[:, :, : T - 1], cfg.kinematic, "execute candidates"
    )

    def picks(s: np.ndarray | None) -> list[int]:
        # the start test's rule on the clearances above, ranked by another score
        sc = surface_clearance
        return [
            pick_by_clearance(
                clearance[i], None if s is None else s[i], None if sc is None else sc[i]
            )
            for i in range(n)
        ]

    def chosen(idx: list[int]) -> np.ndarray:
        return np.abs(final[np.arange(n), idx] - tT)

    def summary(err: np.ndarray) -> dict[str, float]:
        m, se = mean_se(err)
        return {"mean": m, "stderr": se, "median": float(np.median(err))}

    errors = {
        "picked_by_outcome": summary(chosen([c.best for c in cands])),
        "picked_with_true_target": summary(
            chosen(picks(np.stack([expected_error_score(mu[i], std[i], tT[i]) for i in range(n)])))
        ),
        "best_in_hindsight": summary(np.abs(final - tT[:, None]).min(1)),
        # among reachable starts only (an unreachable one counts as leaving the door still)
        "best_in_hindsight_reachable": summary(
            np.where(reachable, np.abs(final - tT[:, None]), np.abs(t1 - tT)[:, None]).min(1)
        ),
        "first_clear": summary(chosen(picks(None))),
        "target_reading": summary(np.abs(aT - tT)),
    }
    moved = np.abs(final - t1[:, None]) > MOVED_RAD
    pred_err = np.abs(mu - final)
    prediction = {
        "mae": float(pred_err.mean()),
        "median_ae": float(np.median(pred_err)),
        "within_1std": float((pred_err < std).mean()),
        "unmoved_candidates": float((~moved).mean()),
        # the failure that costs most: a push that never moves the door, predicted to move it
        "unmoved_predicted_to_move": float(
            (np.abs(mu - t1[:, None])[~moved] > 0.1).mean() if (~moved).any() else 0.0
        ),
    }
    best = [c.best for c in cands]
    res: dict[str, Any] = {
        "table": "ranking audit (Table I candidates, all executed)",
        "episodes": n,
        "seed": cfg.seed,
        "protocol": cfg.protocol.name,
        "views": p.views,
        "mirror": sampler.mirror and p.mirror,
        "surface_check": p.surface_check,
        "sampler": p.sampler,
        "steps": p.steps or sampler.info.default_steps,
        "candidates": k,
        "errors": errors,
        "outcome_prediction": prediction,
        "enclosed_starts": {
            "candidates": float(enclosed.mean()),
            "picked": float(enclosed[np.arange(n), best].mean()),
        },
    }
    if cfg.kinematic:
        errors["kinematic_true_geometry"] = summary(chosen(picks(-np.abs(kin - tT[:, None]))))
        kerr = np.abs(kin - final)
        res["kinematic_prediction"] = {
            "mae": float(kerr.mean()),
            "median_ae": float(np.median(kerr)),
        }
    res["seconds"] = round(time.time() - t0, 1)
    if cfg.save is not None:
        frames = [hinge_frame(e) for e in eps]
        _save(
            cfg.save,
            **_executed_arrays(qs, final, enclosed, reachable, kin, eps),
            mu=mu,
            std=std,
            clear=clear,
            clearance=clearance,  # m, q_1 to the observed cloud (the start test's)
            # m, q_1 to the decoded complete surface of z_1 (absent: not read)
            **({} if surface_clearance is None else {"surface_clearance": surface_clearance}),
            thetaT=tT,
            aT=aT,
            z1=np.stack([r.z[0] for r in r1]),
            # mu / std were predicted in the (z1, zT) door frame, and with two views in that
            # of the second views' latents too (second_views: [n, 2, d_z], z1's then zT's)
            zT=np.stack([r.z[0] for r in rT]),
            **(
                {}
                if p.views == 1
                else {
                    "second_views": np.stack(
                        [[a.z[1], b.z[1]] for a, b in zip(r1, rT, strict=True)]
                    )
                }
            ),
            # the reading each candidate was drawn from (0: as observed, 1: reflected)
            branch=np.array([int(b == "mirrored") for b in cands[0].branches]),
            # the simulator's door frames, so a study can score against the true frame
            hinge_origin=np.stack([f[0] for f in frames]),
            hinge_basis=np.stack([f[1] for f in frames]),
        )
    if cfg.plot is not None:
        _plot(mu, std, final, kin if cfg.kinematic else None, cfg.plot)
    return res


def run_guided(client: SamplerClientBase, cfg: AuditConfig) -> dict[str, Any]:
    """Table II's candidates for cfg.goal, all executed (same episodes, seeds, guidance)."""
    goal = cfg.goal
    if goal not in DOOR_RULES:
        raise ValueError(f"unknown goal {goal!r}; expected one of {list(DOOR_RULES)}")
    p = cfg.protocol.guided
    sampler = PushSampler(client, cfg.protocol)
    _check_rankable(sampler, p.candidates)
    t0 = time.time()
    T, n_pts, k = sampler.info.dims.horizon, sampler.info.dims.n_points, p.candidates
    eps = make_episodes(load_assets(cfg.assets), cfg.episodes, cfg.seed, need_target=False)
    n = len(eps)
    r1 = sampler.read([observe_views(e, e.theta1, e.view1, n_pts, p.views) for e in eps])
    cands = sampler.toward_goal(r1, goal, episode_seeds(cfg.seed, n, k, 3_000_000))  # Table II's
    qs = np.stack([c.q for c in cands])
    pgoal = np.stack([c.p_goal for c in cands])  # type: ignore[arg-type]
    pick = np.array([c.best for c in cands])
    final, kin, enclosed, reachable = _execute_all(
        eps, qs[:, :, : T - 1], cfg.kinematic, f"execute {goal} candidates"
    )
    ok = np.vectorize(lambda a: satisfied(goal, float(a)))(final)
    rows = np.arange(n)
    clearance = np.stack([c.cloud_clearance for c in cands])
    first = [pick_by_clearance(clearance[i]) for i in range(n)]
    rates = {
        "picked_by_outcome": float(ok[rows, pick].mean()),
        "picked_by_outcome_reachable": float((ok & reachable)[rows, pick].mean()),
        "best_in_hindsight": float(ok.any(1).mean()),
        "best_in_hindsight_reachable": float((ok & reachable).any(1).mean()),
        "first_clear": float(ok[rows, first].mean()),
    }
    predicted_ok = pgoal >= 0.5
    res: dict[str, Any] = {
        "table": "ranking audit (Table II candidates, all executed)",
        "goal": goal,
        "protocol": cfg.protocol.name,
        "views": p.views,
        "mirror": sampler.mirror and p.mirror,
        "surface_check": p.surface_check,
        "episodes": n,
        "seed": cfg.seed,
        "scale": p.scale,
        "outcome_guidance_scale": p.outcome_scale(goal),
        "sampler": p.sampler,
        "steps": p.steps or sampler.info.default_steps,
        "candidates": k,
        "success": rates,
        "outcome_prediction": {
            "candidates_succeeding": float(ok.mean()),
            "mean_p_goal_of_successes": float(pgoal[ok].mean()) if ok.any() else None,
            "mean_p_goal_of_failures": float(pgoal[~ok].mean()) if (~ok).any() else None,
            # how often the model's call (p >= 0.5) matches the executed outcome
            "accuracy": float((predicted_ok == ok).mean()),
        },
        "enclosed_starts": {
            "candidates": float(enclosed.mean()),
            "picked": float(enclosed[rows, pick].mean()),
            "picked_successes": int((enclosed & ok)[rows, pick].sum()),
        },
    }
    if cfg.kinematic:
        kin_ok = np.vectorize(lambda a: satisfied(goal, float(a)))(kin)
        # the first clear candidate the kinematic door says reaches the goal (argmax: seed order)
        kpick = [pick_by_clearance(clearance[i], kin_ok[i].astype(float)) for i in range(n)]
        rates["kinematic_true_geometry"] = float(ok[rows, kpick].mean())
        res["kinematic_prediction"] = {"accuracy": float((kin_ok == ok).mean())}
    res["seconds"] = round(time.time() - t0, 1)
    if cfg.save is not None:
        _save(
            cfg.save,
            **_executed_arrays(qs, final, enclosed, reachable, kin, eps),
            p_goal=pgoal,
            # what the pick maximised: log p_goal, which keeps confident candidates apart
            score=np.stack([c.score for c in cands]),  # type: ignore[arg-type]
            picked=pick,
            branch=np.array([int(b == "mirrored") for b in cands[0].branches]),
            # the start test's inputs, so a study can redo the pick: q_1 to the observed
            # cloud (m), and the initial latents
            clearance=clearance,
            z1=np.stack([r.z[0] for r in r1]),
        )
    return res


def _surface_clearances(cands: list[PushCandidates]) -> np.ndarray | None:
    sc = [c.surface_clearance for c in cands]
    return None if any(s is None for s in sc) else np.stack(sc)  # type: ignore[arg-type]


# 2: the Table I audit's npz carries zT (its mu / std are predicted in the frame of both
# observations) and the true hinge frames; files without a format_version key are version 1.
# 3: and surface_clearance when the start test read the decoded surface; the Table II audit's
# carries its clearances and z1
# 4: the Table II audit's carries the pick's score (log p_goal)
NPZ_FORMAT_VERSION = 4


def _executed_arrays(
    qs: np.ndarray,
    final: np.ndarray,
    enclosed: np.ndarray,
    reachable: np.ndarray,
    kin: np.ndarray,
    eps: list,
) -> dict[str, np.ndarray]:
    """The npz arrays both audits save: every candidate, how its execution went, and the
    episodes' initial angles."""
    return {
        "qs": qs.astype(np.float32),
        "final": final,
        "enclosed": enclosed,
        "reachable": reachable,
        "kinematic": kin,
        "theta1": np.array([e.theta1 for e in eps]),
    }


def _save(path: Path, **arrays: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, format_version=np.array(NPZ_FORMAT_VERSION), **arrays)


def _enclosed_line(es: dict[str, Any]) -> str:
    return (
        f"starts behind a door whose gap is narrower than the tool: {100 * es['candidates']:.1f} % "
        f"of candidates, {100 * es['picked']:.0f} % of picks"
    )


def _check_rankable(sampler: PushSampler, candidates: int) -> None:
    if not sampler.has_outcome:
        raise ValueError("the ranking audit needs a checkpoint with a push-outcome model")
    if candidates < 2:
        raise ValueError(f"candidates must be >= 2 to rank, got {candidates}")


def _execute_all(
    eps: list[Episode], qs: np.ndarray, kinematic: bool, desc: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Executed final angle of every candidate q_1..q_{T-1} (qs [n, k, T-1, 3]), the
    kinematic door's prediction from the true geometry (NaN without `kinematic`), whether
    its start is enclosed behind a nearly closed door (sim.push.reachability), and whether it
    is reachable at all (not enclosed, tool centre not inside the object)."""
    n, k = qs.shape[:2]
    final = np.zeros((n, k))
    kin = np.full((n, k), np.nan)
    enclosed = np.zeros((n, k), dtype=bool)
    reachable = np.ones((n, k), dtype=bool)
    for i, e in enumerate(tqdm(eps, desc=desc, leave=False)):
        geom = true_geometry(e.asset, e.pose) if kinematic else None
        for j in range(k):
            q = qs[i, j]
            r = execute(e, q)
            final[i, j], enclosed[i, j] = r["final_angle"], r["start_enclosed"]
            reachable[i, j] = r["start_reachable"]
            if geom is not None:
                kin[i, j] = sweep_final_angle(q, geom, e.theta1)
    return final, kin, enclosed, reachable


def _plot(
    mu: np.ndarray, std: np.ndarray, final: np.ndarray, kin: np.ndarray | None, path: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 2 if kin is not None else 1
    fig, axes = plt.subplots(1, cols, figsize=(5 * cols, 4.6), squeeze=False)
    ax = axes[0, 0]
    ax.scatter(final.ravel(), mu.ravel(), s=6, c=std.ravel(), cmap="viridis", alpha=0.7)
    ax.set_title("push-outcome model (colour: predicted std)")
    panels = [(ax, mu)]
    if kin is not None:
        axes[0, 1].scatter(final.ravel(), kin.ravel(), s=6, alpha=0.7, color="tab:orange")
        axes[0, 1].set_title("kinematic door, true geometry")
        panels.append((axes[0, 1], kin))
    for a, _ in panels:
        a.plot([0, 1.7], [0, 1.7], "k--", lw=0.8)
        a.set_xlabel("executed final angle (rad)")
        a.set_ylabel("predicted final angle (rad)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def format_table(res: dict[str, Any]) -> str:
    if "goal" in res:
        return _format_guided(res)
    names = {
        "picked_by_outcome": "picked by outcome (Table I open loop)",
        "picked_with_true_target": "same model, true target",
        "kinematic_true_geometry": "kinematic door, true geometry",
        "best_in_hindsight": "best in hindsight",
        "best_in_hindsight_reachable": "best in hindsight, reachable starts",
        "first_clear": "first clear candidate",
        "target_reading": "target reading error (floor)",
    }
    lines = [
        f"Ranking audit: {res['episodes']} episodes, seed {res['seed']}, "
        f"{res['candidates']} candidates each, all executed ({res['sampler']}-{res['steps']})"
        + (f", {res['views']} views" if res.get("views", 1) > 1 else ""),
        f"{'':40s} {'mean':>7s} {'+-se':>7s} {'median':>7s}",
    ]
    for key, label in names.items():
        if key in res["errors"]:
            e = res["errors"][key]
            lines.append(f"{label:40s} {e['mean']:7.3f} {e['stderr']:7.3f} {e['median']:7.3f}")
    p = res["outcome_prediction"]
    lines.append(
        f"outcome model on the candidates: MAE {p['mae']:.3f}, median {p['median_ae']:.3f}, "
        f"within 1 std {100 * p['within_1std']:.0f} %; {100 * p['unmoved_candidates']:.0f} % of "
        f"candidates leave the door still, {100 * p['unmoved_predicted_to_move']:.0f} % of those "
        "predicted to move it > 0.1 rad"
    )
    lines.append(_enclosed_line(res["enclosed_starts"]))
    if "kinematic_prediction" in res:
        kp = res["kinematic_prediction"]
        lines.append(
            f"kinematic door (true geometry): MAE {kp['mae']:.3f}, median {kp['median_ae']:.3f}"
        )
    return "\n".join(lines)


def _format_guided(res: dict[str, Any]) -> str:
    names = {
        "picked_by_outcome": "picked by outcome (Table II open loop)",
        "picked_by_outcome_reachable": "same, reachable starts only",
        "kinematic_true_geometry": "kinematic door, true geometry",
        "best_in_hindsight": "any candidate (best in hindsight)",
        "best_in_hindsight_reachable": "any candidate with a reachable start",
        "first_clear": "first clear candidate",
    }
    lines = [
        f"Ranking audit, Table II goal {res['goal']}: {res['episodes']} episodes, seed "
        f"{res['seed']}, {res['candidates']} candidates each, all executed",
    ]
    for key, label in names.items():
        if key in res["success"]:
            lines.append(f"{label:40s} {100 * res['success'][key]:6.1f} %")
    p = res["outcome_prediction"]
    lines.append(
        f"{100 * p['candidates_succeeding']:.0f} % of candidates succeed; the outcome model's "
        f"call (P >= 0.5) matches the execution for {100 * p['accuracy']:.0f} %"
    )
    es = res["enclosed_starts"]
    lines.append(f"{_enclosed_line(es)} ({es['picked_successes']} counted as successes)")
    return "\n".join(lines)
