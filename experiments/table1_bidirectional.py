"""Table I: bidirectional sampling p(q_1..q_{T-1} | o, z_1, z_T), executed in PyBullet.

For each episode: random held-out asset, pose, initial / target angle (the data collection's
distribution) and two random viewpoints; encode both clouds; sample q with each method; execute
q_1..q_{T-1} from theta_1 and report |theta_final - theta_target| (mean, standard error).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from experiments.common import (
    batched,
    encode_episodes,
    execute,
    frame_report,
    gens,
    load_assets,
    make_episodes,
    mean_se,
    plot_trajectory,
)
from services.models.bundle import ModelBundle


def medoid(q: torch.Tensor) -> int:
    """Index of the candidate with the smallest summed distance to the others."""
    flat = q.flatten(1)
    return int(torch.cdist(flat, flat).sum(1).argmin())


def run(
    bundle: ModelBundle,
    episodes: int = 100,
    seed: int = 0,
    assets: list[str] | None = None,
    sampler: str = "ddpm",
    steps: int | None = None,
    candidates: int = 1,
    methods: tuple[str, ...] = ("diffusion", "regression", "ebm"),
    plots: Path | None = None,
    n_plots: int = 4,
    batch: int = 64,
) -> dict[str, Any]:
    t0 = time.time()
    T = bundle.dims.horizon
    eps = make_episodes(load_assets(assets), episodes, seed)
    z1, zT = encode_episodes(bundle, eps)
    assert zT is not None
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
            k = candidates
            Z1 = z1.repeat_interleave(k, 0)
            ZT = zT.repeat_interleave(k, 0)
            g = gens(seed, len(Z1))
            zs, qs = batched(
                lambda a, b, Z1=Z1, ZT=ZT, g=g: bundle.sample_trajectories(
                    "bidirectional",
                    Z1[a:b],
                    ZT[a:b],
                    g[a:b],
                    steps=steps,
                    sampler=sampler,  # type: ignore[arg-type]
                ),
                len(Z1),
                batch,
            )
            zs = zs.view(len(eps), k, T, -1)
            qs = qs.view(len(eps), k, T, -1)
            pick = [medoid(qs[i]) if k > 1 else 0 for i in range(len(eps))]
            q = torch.stack([qs[i, j] for i, j in enumerate(pick)])
            zs = torch.stack([zs[i, j] for i, j in enumerate(pick)])
        elif method == "regression":
            with torch.no_grad():
                q = bundle.models["regression"](z1, zT)
        else:
            q = bundle.models["ebm"].sample(z1, zT, gens(seed, len(eps), 7_000_000))
        sample_s = time.time() - ts
        rows = []
        for i, e in enumerate(eps):
            r = execute(e, q[i, : T - 1].numpy())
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
        }
        per[method] = rows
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
                )
    return {
        "table": "I (bidirectional)",
        "episodes": episodes,
        "seed": seed,
        "sampler": sampler,
        "steps": steps or bundle.diffpush.cfg.n_steps,
        "candidates": candidates,
        "selection": "medoid of candidates' q" if candidates > 1 else "single sample",
        "assets": sorted({e.asset.asset_id for e in eps}),
        "model_version": bundle.version,
        "results": results,
        "mean_abs_angle_change": float(np.mean([abs(e.thetaT - e.theta1) for e in eps])),
        "door_frame_error": frame_report(bundle, eps, z1, zT),
        "seconds": round(time.time() - t0, 1),
        "per_episode": per,
    }


def format_table(res: dict[str, Any]) -> str:
    lines = [
        f"Table I  episodes={res['episodes']} seed={res['seed']} "
        f"sampler={res['sampler']}/{res['steps']} "
        f"candidates={res['candidates']}",
        f"{'method':12s} {'mean err (rad)':>15s} {'stderr':>8s} {'median':>8s} {'<0.1':>6s}",
    ]
    for k, v in res["results"].items():
        lines.append(
            f"{k:12s} {v['mean_error']:15.3f} {v['stderr']:8.3f} {v['median_error']:8.3f} "
            f"{v['within_0.1rad']:6.2f}"
        )
    fe = res.get("door_frame_error")
    if fe:
        lines.append(
            f"DiffPush door frame from (z_1, z_T): origin {100 * fe['origin_m']:.1f} cm, "
            f"e_r {fe['e_r_deg']:.1f} deg, side flips {100 * fe['side_flips']:.0f} %"
        )
    lines.append("paper: diffusion 0.094 (0.009), regression 0.127 (0.021), EBM 0.191 (0.021)")
    return "\n".join(lines)
