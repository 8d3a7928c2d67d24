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
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from experiments.common import (
    SamplingSpec,
    check_views,
    execute,
    gens,
    hinge_frame,
    load_assets,
    make_episodes,
    mean_se,
    observe_episodes,
    pick_clear_start,
    start_surfaces,
)
from experiments.kinematic_push import sweep_final_angle, true_geometry
from experiments.table1_bidirectional import (
    draw_candidates,
    expected_error_score,
    observe_views,
    outcome_prediction,
)
from experiments.table2_guided import _guided_samples, observe_branches, satisfied
from services.models.bundle import ModelBundle
from services.models.classifiers import DOOR_RULES
from sim.perception.clearance import cloud_clearance, pick_by_clearance, start_clearance_m

# a candidate that leaves the door within this of where it was did not move it
MOVED_RAD = 0.02


def run(
    bundle: ModelBundle,
    episodes: int = 100,
    seed: int = 0,
    assets: list[str] | None = None,
    sampler: str = "ddim",
    steps: int | None = 50,
    candidates: int = 8,
    batch: int = 64,
    kinematic: bool = True,
    save: Path | None = None,
    plot: Path | None = None,
    views: int = 1,
    mirror: bool = False,
    surface_check: bool = True,
) -> dict[str, Any]:
    """Table I's candidates, all executed (same episodes, generators and selection rule;
    `views` = 2, `mirror` and `surface_check`: Table I's options, see
    table1_bidirectional.run)."""
    _check_rankable(bundle, candidates)
    check_views(views)
    t0 = time.time()
    T, k = bundle.dims.horizon, candidates
    spec = SamplingSpec(sampler, steps, candidates, "outcome", 0.0, batch, mirror, surface_check)
    eps = make_episodes(load_assets(assets), episodes, seed)
    n = len(eps)
    obs = observe_episodes(bundle, eps)
    z1, zT = obs["z1"], obs["zT"]
    clouds1, aT, branches = observe_views(bundle, eps, obs, views, mirror)  # as Table I does
    extra = branches[0].extra
    g = gens(seed, n * k)  # Table I's generators: row i's candidates are i*k .. i*k+k-1
    _, qs, src = draw_candidates(bundle, branches, g, spec)
    mu_t, std_t = outcome_prediction(bundle, branches, qs)
    mu, std = mu_t.cpu().numpy(), std_t.cpu().numpy()
    # Table I's own rule, on the predictions above (so the pick is Table I's)
    score = expected_error_score(mu, std, aT.numpy())
    tT = np.array([e.thetaT for e in eps])
    t1 = np.array([e.theta1 for e in eps])
    clearance = _q1_clearance(qs, clouds1)
    clear = clearance >= start_clearance_m()
    surf = start_surfaces(bundle, branches, spec)
    surface_clearance = None if surf is None else _q1_clearance(qs, surf)
    final, kin, enclosed, reachable = _execute_all(
        eps, qs[:, :, : T - 1], kinematic, "execute candidates"
    )

    def picks(s: np.ndarray | None) -> list[int]:
        # pick_clear_start's rule on the clearances above (computed once, not per rule)
        sc = surface_clearance
        return [
            pick_by_clearance(
                clearance[i], None if s is None else s[i], None if sc is None else sc[i]
            )
            for i in range(n)
        ]

    def chosen(s: np.ndarray | None) -> np.ndarray:
        return np.abs(final[np.arange(n), picks(s)] - tT)

    def summary(err: np.ndarray) -> dict[str, float]:
        m, se = mean_se(err)
        return {"mean": m, "stderr": se, "median": float(np.median(err))}

    errors = {
        "picked_by_outcome": summary(chosen(score)),
        "picked_with_true_target": summary(chosen(expected_error_score(mu, std, tT))),
        "best_in_hindsight": summary(np.abs(final - tT[:, None]).min(1)),
        # among reachable starts only (an unreachable one counts as leaving the door still)
        "best_in_hindsight_reachable": summary(
            np.where(reachable, np.abs(final - tT[:, None]), np.abs(t1 - tT)[:, None]).min(1)
        ),
        "first_clear": summary(chosen(None)),
        "target_reading": summary(np.abs(aT.numpy() - tT)),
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
    res: dict[str, Any] = {
        "table": "ranking audit (Table I candidates, all executed)",
        "episodes": n,
        "seed": seed,
        "views": views,
        "mirror": mirror,
        "surface_check": surface_check,
        "sampler": sampler,
        "steps": steps or bundle.diffpush.cfg.n_steps,
        "candidates": k,
        "model_version": bundle.version,
        "errors": errors,
        "outcome_prediction": prediction,
        "enclosed_starts": {
            "candidates": float(enclosed.mean()),
            "picked": float(enclosed[np.arange(n), picks(score)].mean()),
        },
    }
    if kinematic:
        errors["kinematic_true_geometry"] = summary(chosen(-np.abs(kin - tT[:, None])))
        kerr = np.abs(kin - final)
        res["kinematic_prediction"] = {
            "mae": float(kerr.mean()),
            "median_ae": float(np.median(kerr)),
        }
    res["seconds"] = round(time.time() - t0, 1)
    if save is not None:
        frames = [hinge_frame(e) for e in eps]
        _save(
            save,
            **_executed_arrays(qs, final, enclosed, reachable, kin, eps),
            mu=mu,
            std=std,
            clear=clear,
            clearance=clearance,  # m, q_1 to the observed cloud (pick_clear_start's test)
            # m, q_1 to the decoded complete surface of z_1 (its `surface`; absent: not used)
            **({} if surface_clearance is None else {"surface_clearance": surface_clearance}),
            thetaT=tT,
            aT=aT.numpy(),
            z1=z1.cpu().numpy(),
            # mu / std were predicted in the (z1, zT) door frame, and with views = 2 in that
            # of the second views' latents too (second_views: [n, 2, d_z], z1's then zT's)
            zT=zT.cpu().numpy(),
            **({} if extra is None else {"second_views": extra.cpu().numpy()}),
            # the branch each candidate was drawn from (0: as observed, 1: reflected)
            branch=np.array(src),
            # the simulator's door frames, so a study can score against the true frame
            hinge_origin=np.stack([f[0] for f in frames]),
            hinge_basis=np.stack([f[1] for f in frames]),
        )
    if plot is not None:
        _plot(mu, std, final, kin if kinematic else None, plot)
    return res


def run_guided(
    bundle: ModelBundle,
    goal: str,
    episodes: int = 100,
    seed: int = 0,
    assets: list[str] | None = None,
    scale: float = 30.0,
    sampler: str = "ddim",
    steps: int | None = 50,
    candidates: int = 8,
    batch: int = 64,
    kinematic: bool = True,
    save: Path | None = None,
    views: int = 1,
    mirror: bool = False,
    surface_check: bool = False,
    outcome_scale: float = 0.0,
) -> dict[str, Any]:
    """Table II's candidates for `goal`, all executed (same episodes, generators, guidance;
    `views` = 2, `mirror`, `surface_check` and `outcome_scale`: Table II's options, see
    table2_guided.run)."""
    _check_rankable(bundle, candidates)
    check_views(views)
    try:
        bundle.door.index(goal)  # before any work
    except KeyError:
        raise ValueError(f"unknown goal {goal!r}; expected one of {list(DOOR_RULES)}") from None
    t0 = time.time()
    T, k = bundle.dims.horizon, candidates
    spec = SamplingSpec(
        sampler, steps, candidates, "outcome", outcome_scale, batch, mirror, surface_check
    )
    eps = make_episodes(load_assets(assets), episodes, seed, need_target=False)
    n = len(eps)
    obs = observe_episodes(bundle, eps, target=False)
    # as Table II does it
    branches, clouds = observe_branches(bundle, eps, obs["cloud1"], obs["z1"], spec, views)
    draw = _guided_samples(bundle, goal, branches, clouds, seed, 0, scale, spec)
    qs, pick, src, p = draw.qs, draw.pick, draw.src, draw.p.numpy()
    final, kin, enclosed, reachable = _execute_all(
        eps, qs[:, :, : T - 1], kinematic, f"execute {goal} candidates"
    )
    ok = np.vectorize(lambda a: satisfied(goal, float(a)))(final)
    rows = np.arange(n)
    first = [pick_clear_start(qs[i], clouds[i]) for i in range(n)]
    rates = {
        "picked_by_outcome": float(ok[rows, pick.numpy()].mean()),
        "picked_by_outcome_reachable": float((ok & reachable)[rows, pick.numpy()].mean()),
        "best_in_hindsight": float(ok.any(1).mean()),
        "best_in_hindsight_reachable": float((ok & reachable).any(1).mean()),
        "first_clear": float(ok[rows, first].mean()),
    }
    predicted_ok = p >= 0.5
    res: dict[str, Any] = {
        "table": "ranking audit (Table II candidates, all executed)",
        "goal": goal,
        "views": views,
        "mirror": mirror,
        "surface_check": surface_check,
        "episodes": n,
        "seed": seed,
        "scale": scale,
        "outcome_guidance_scale": outcome_scale,
        "sampler": sampler,
        "steps": steps or bundle.diffpush.cfg.n_steps,
        "candidates": k,
        "model_version": bundle.version,
        "success": rates,
        "outcome_prediction": {
            "candidates_succeeding": float(ok.mean()),
            "mean_p_goal_of_successes": float(p[ok].mean()) if ok.any() else None,
            "mean_p_goal_of_failures": float(p[~ok].mean()) if (~ok).any() else None,
            # how often the model's call (p >= 0.5) matches the executed outcome
            "accuracy": float((predicted_ok == ok).mean()),
        },
        "enclosed_starts": {
            "candidates": float(enclosed.mean()),
            "picked": float(enclosed[rows, pick.numpy()].mean()),
            "picked_successes": int((enclosed & ok)[rows, pick.numpy()].sum()),
        },
    }
    if kinematic:
        kin_ok = np.vectorize(lambda a: satisfied(goal, float(a)))(kin)
        # the first clear candidate the kinematic door says reaches the goal (argmax: seed order)
        kpick = [pick_clear_start(qs[i], clouds[i], kin_ok[i].astype(float)) for i in range(n)]
        rates["kinematic_true_geometry"] = float(ok[rows, kpick].mean())
        res["kinematic_prediction"] = {"accuracy": float((kin_ok == ok).mean())}
    res["seconds"] = round(time.time() - t0, 1)
    if save is not None:
        _save(
            save,
            **_executed_arrays(qs, final, enclosed, reachable, kin, eps),
            p_goal=p,
            # what the pick maximised: log p_goal, which keeps confident candidates apart
            score=draw.score.numpy(),
            picked=pick.numpy(),
            branch=np.array(src),
            # the start test's inputs, so a study can redo the pick: q_1 to the clearance
            # test's cloud (m), and the initial latents
            clearance=_q1_clearance(qs, clouds),
            z1=obs["z1"].cpu().numpy(),
        )
    return res


# 2: the Table I audit's npz carries zT (its mu / std are predicted in the frame of both
# observations) and the true hinge frames; files without a format_version key are version 1.
# 3: and surface_clearance when the start test read the decoded surface; the Table II audit's
# carries its clearances and z1
# 4: the Table II audit's carries the pick's score (log p_goal)
NPZ_FORMAT_VERSION = 4


def _q1_clearance(qs: torch.Tensor, points: np.ndarray) -> np.ndarray:
    """Each candidate's q_1 distance [n, k] (m) to its row's points [n, P, 3]: the observed
    cloud, or the decoded surface."""
    q1 = qs[:, :, 0].detach().cpu().numpy()
    return np.stack([cloud_clearance(q1[i], points[i]) for i in range(len(q1))])


def _executed_arrays(
    qs: torch.Tensor,
    final: np.ndarray,
    enclosed: np.ndarray,
    reachable: np.ndarray,
    kin: np.ndarray,
    eps: list,
) -> dict[str, np.ndarray]:
    """The npz arrays both audits save: every candidate, how its execution went, and the
    episodes' initial angles."""
    return {
        "qs": qs.numpy(),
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


def _check_rankable(bundle: ModelBundle, candidates: int) -> None:
    if bundle.outcome is None:
        raise ValueError("the ranking audit needs a checkpoint with a push-outcome model")
    if candidates < 2:
        raise ValueError(f"candidates must be >= 2 to rank, got {candidates}")


def _execute_all(
    eps: list, qs: torch.Tensor, kinematic: bool, desc: str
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
            q = qs[i, j].numpy()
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
