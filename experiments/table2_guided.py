"""Table II: classifier-guided sampling p(q_1..q_{T-1} | o, z_1, c(z_T) = True).

Random held-out asset, pose, initial angle (uniform on [0, theta_max]) and viewpoint; guided
DiffPush samples; execute q_1..q_{T-1}; success = the goal predicate on the final true angle.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from experiments.common import (
    batched,
    encode_episodes,
    execute,
    gens,
    load_assets,
    make_episodes,
    plot_trajectory,
)
from services.models.bundle import ModelBundle
from services.models.classifiers import DOOR_RULES


def satisfied(goal: str, theta: float) -> bool:
    op, thr = DOOR_RULES[goal]
    return theta < thr if op == "<" else theta > thr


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
) -> dict[str, Any]:
    t0 = time.time()
    T = bundle.dims.horizon
    bundle.door.index(goal)
    eps = make_episodes(load_assets(assets), episodes, seed, need_target=False)
    z1, _ = encode_episodes(bundle, eps, target=False)
    k = candidates
    Z1 = z1.repeat_interleave(k, 0)
    g = gens(seed, len(Z1), 3_000_000)
    zs, qs = batched(
        lambda a, b: bundle.sample_trajectories(
            "guided",
            Z1[a:b],
            None,
            g[a:b],
            steps=steps,
            sampler=sampler,
            guidance=[(goal, scale)],  # type: ignore[arg-type]
        ),
        len(Z1),
        batch,
    )
    zs = zs.view(len(eps), k, T, -1)
    qs = qs.view(len(eps), k, T, -1)
    # selection by the clean classifier on the sampled final state (learned criterion)
    p = bundle.classify(zs[:, :, -1].reshape(len(eps) * k, -1), [goal])[goal].view(len(eps), k)
    pick = p.argmax(1)
    rows = []
    for i, e in enumerate(eps):
        j = int(pick[i])
        r = execute(e, qs[i, j, : T - 1].numpy())
        r.update(
            theta1=e.theta1,
            success=satisfied(goal, r["final_angle"]),
            trivial=satisfied(goal, e.theta1),
            p_goal=float(p[i, j]),
            asset=e.asset.asset_id,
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
            )
    succ = np.array([r["success"] for r in rows])
    triv = np.array([r["trivial"] for r in rows])
    return {
        "table": "II (guided)",
        "goal": goal,
        "episodes": episodes,
        "seed": seed,
        "scale": scale,
        "sampler": sampler,
        "steps": steps or bundle.diffpush.cfg.n_steps,
        "candidates": candidates,
        "selection": "max clean-classifier probability of sampled z_T"
        if k > 1
        else "single sample",
        "success_rate": float(succ.mean()),
        "success_rate_nontrivial": float(succ[~triv].mean()) if (~triv).any() else None,
        "n_nontrivial": int((~triv).sum()),
        "mean_p_goal_sampled": float(np.mean([r["p_goal"] for r in rows])),
        "model_version": bundle.version,
        "seconds": round(time.time() - t0, 1),
        "per_episode": rows,
    }


def format_table(res_list: list[dict[str, Any]]) -> str:
    lines = ["Table II  goal            success  success(non-trivial start)  n_nontrivial"]
    for r in res_list:
        nt = r["success_rate_nontrivial"]
        lines.append(
            f"          {r['goal']:14s} {100 * r['success_rate']:6.1f}%  "
            f"{('%.1f%%' % (100 * nt)) if nt is not None else '-':>10s}  {r['n_nontrivial']:>12d}"
        )
    lines.append("paper: fully_closed 94%, fully_open 92%, half_closed 100%, half_open 90%")
    return "\n".join(lines)
