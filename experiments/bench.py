"""Sampler benchmark: latency and samples/s of 250-step DDPM vs DDIM at batch 1 and 32, sample
diversity, held-out trajectory reconstruction quality, PairwiseCollision accuracy / AUROC."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from experiments.common import gens
from services.models.bundle import ModelBundle


def latency(
    bundle: ModelBundle, sampler: str, steps: int | None, batch: int, repeats: int = 2
) -> dict:
    z = torch.randn(batch, bundle.dims.d_z) * bundle.diffpush.z_std + bundle.diffpush.z_mean
    bundle.sample_trajectories(
        "bidirectional", z, z, gens(0, batch), steps=2, sampler=sampler
    )  # warm-up
    ts = []
    for r in range(repeats):
        t0 = time.perf_counter()
        bundle.sample_trajectories(
            "bidirectional", z, z, gens(r, batch), steps=steps, sampler=sampler
        )  # type: ignore[arg-type]
        ts.append(time.perf_counter() - t0)
    s = float(np.median(ts))
    return {
        "sampler": sampler,
        "steps": steps or bundle.diffpush.cfg.n_steps,
        "batch": batch,
        "latency_s": round(s, 4),
        "samples_per_s": round(batch / s, 2),
    }


def outcome_latency(bundle: ModelBundle, batch: int, repeats: int = 5) -> dict | None:
    """Cost of ranking `batch` candidates with the push-outcome model (None without one)."""
    if bundle.outcome is None:
        return None
    z = torch.randn(batch, bundle.dims.d_z) * bundle.diffpush.z_std + bundle.diffpush.z_mean
    q = torch.randn(batch, bundle.dims.horizon, bundle.dims.d_q) * 0.1
    bundle.predict_outcome(z, q)  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        bundle.predict_outcome(z, q)
        ts.append(time.perf_counter() - t0)
    return {"batch": batch, "latency_ms": round(1e3 * float(np.median(ts)), 3)}


def reconstruction_quality(
    bundle: ModelBundle, data_dir: Path, sampler: str, steps: int | None, n: int = 64, seed: int = 0
) -> dict:
    """Bidirectional samples on held-out trajectories (encoded clouds) vs the recorded q."""
    from services.training.context import encode_clouds
    from services.training.data import load_trajectories

    d = load_trajectories(data_dir, "heldout")
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(d), size=min(n, len(d)), replace=False)
    z = torch.from_numpy(encode_clouds(bundle.encoder, d.clouds[idx]))
    _, q = bundle.sample_trajectories(
        "bidirectional", z[:, 0], z[:, -1], gens(seed, len(idx)), steps=steps, sampler=sampler
    )  # type: ignore[arg-type]
    T = bundle.dims.horizon
    err = (q[:, : T - 1] - torch.from_numpy(d.q[idx, : T - 1])).norm(dim=-1)
    return {
        "sampler": sampler,
        "steps": steps or bundle.diffpush.cfg.n_steps,
        "waypoint_error_m_mean": float(err.mean()),
        "n": len(idx),
    }


def executed_quality(
    bundle: ModelBundle, sampler: str, steps: int | None, episodes: int = 40, seed: int = 0
) -> dict:
    """Table I protocol (held-out assets, executed in PyBullet) on fewer episodes: the quality
    that matters. The waypoint error above compares with one of many valid pushes (radius and
    height are free choices of the scripted pushes), so it mostly measures diversity."""
    from experiments.table1_bidirectional import Table1Config
    from experiments.table1_bidirectional import run as table1
    from planner_client.samplers import PAPER, overridden
    from services.engine.engine import SamplerEngine
    from services.inprocess import InProcessSamplerClient

    # the paper's protocol (one sample, open loop) with this sampler
    one = overridden(PAPER.bidirectional, sampler=sampler, steps=steps)
    cfg = Table1Config(
        episodes=episodes,
        seed=seed,
        protocol=PAPER.model_copy(update={"bidirectional": one}),
        methods=("diffusion",),
    )
    client = InProcessSamplerClient(SamplerEngine({bundle.object_type: bundle}))
    r = table1(client, cfg)["results"]["diffusion"]
    return {
        "sampler": sampler,
        "steps": steps or bundle.diffpush.cfg.n_steps,
        "episodes": episodes,
        "mean_angle_error_rad": r["mean_error"],
        "stderr": r["stderr"],
        "median_angle_error_rad": r["median_error"],
    }


def diversity(
    bundle: ModelBundle, data_dir: Path | None, k: int = 16, n_cond: int = 8, seed: int = 0
) -> dict:
    """Mean pairwise waypoint distance among k samples for one (z1, zT): diffusion, the EBM
    (its search from k seeds) and regression (one answer: 0)."""
    if data_dir is not None:
        from services.training.context import encode_clouds
        from services.training.data import load_trajectories

        d = load_trajectories(data_dir, "heldout")
        z = torch.from_numpy(encode_clouds(bundle.encoder, d.clouds[:n_cond]))
    else:
        z = torch.randn(n_cond, bundle.dims.horizon, bundle.dims.d_z)
    T1 = bundle.dims.horizon - 1

    def spread(q: torch.Tensor) -> float:
        flat = q[:, :T1].flatten(1)
        return float((torch.cdist(flat, flat) / np.sqrt(T1)).sum() / (k * (k - 1)))

    out, ebm = [], []
    for i in range(len(z)):
        z1 = z[i, 0:1].repeat(k, 1)
        zT = z[i, -1:].repeat(k, 1)
        _, q = bundle.sample_trajectories(
            "bidirectional", z1, zT, gens(seed + i, k), steps=50, sampler="ddim"
        )
        out.append(spread(q))
        if "ebm" in bundle.models:
            ebm.append(spread(bundle.models["ebm"].sample(z1, zT, gens(seed + i, k))))
    res = {
        "mean_pairwise_rms_waypoint_distance_m": float(np.mean(out)),
        "k": k,
        "conditions": len(z),
        "regression": 0.0,
    }
    if ebm:
        res["ebm"] = float(np.mean(ebm))
    return res


def collision_metrics(bundle: ModelBundle, data_dir: Path) -> dict:
    from services.training.context import encode_clouds
    from services.training.data import load_collision
    from services.training.stages.collision import auroc

    cd = load_collision(data_dir, "heldout")
    if cd is None:
        return {"error": "no heldout collision data"}
    z = torch.from_numpy(encode_clouds(bundle.encoder, cd.clouds))
    pose = torch.from_numpy(np.concatenate([cd.obstacle_pos, cd.obstacle_yaw[:, None]], -1))
    p = bundle.collision(z, pose, torch.from_numpy(cd.obstacle_size)).numpy()
    y = cd.label > 0.5
    return {
        "accuracy": float(((p > 0.5) == y).mean()),
        "auroc": auroc(p, y),
        "n": len(y),
        "positive_rate": float(y.mean()),
    }


def run(
    bundle: ModelBundle, data_dir: Path | None, ddim_steps: tuple[int, ...] = (10, 25, 50)
) -> dict[str, Any]:
    configs = [("ddpm", None)] + [("ddim", s) for s in ddim_steps]
    res: dict[str, Any] = {
        "model_version": bundle.version,
        "threads": torch.get_num_threads(),
        "latency": [],
    }
    for sampler, steps in configs:
        for b in (1, 32):
            res["latency"].append(
                latency(bundle, sampler, steps, b, repeats=1 if sampler == "ddpm" else 2)
            )
    res["outcome_scoring"] = [outcome_latency(bundle, b) for b in (8, 256)]
    if data_dir is not None and (Path(data_dir) / "heldout").exists():
        res["quality"] = [
            reconstruction_quality(bundle, Path(data_dir), s, st) for s, st in configs
        ]
        res["collision"] = collision_metrics(bundle, Path(data_dir))
    try:
        res["executed_quality"] = [executed_quality(bundle, s, st) for s, st in configs]
    except ImportError as e:  # sim unavailable
        res["executed_quality"] = {"error": repr(e)}
    try:
        res["latent_invariance"] = latent_invariance(bundle)
    except Exception as e:  # sim unavailable
        res["latent_invariance"] = {"error": repr(e)}
    res["diversity"] = diversity(
        bundle, data_dir if data_dir and (Path(data_dir) / "heldout").exists() else None
    )
    return res


def latent_invariance(bundle: ModelBundle, n: int = 24, seed: int = 0) -> dict:
    """Latent distance between two random viewpoints of one state vs one viewpoint of states
    0.1 rad apart (held-out assets, rendered by sim)."""
    from experiments.common import load_assets, make_episodes, observe_cloud

    eps = make_episodes(load_assets(None), n, seed, need_target=False)
    same, near = [], []
    npts = bundle.dims.n_points
    for e in eps:
        th = min(e.theta1, e.asset.theta_max - 0.11)
        a = observe_cloud(e, th, e.view1, npts)
        b = observe_cloud(e, th, e.viewT, npts)
        c = observe_cloud(e, th + 0.1, e.view1, npts)
        za, zb, zc = bundle.encode(torch.from_numpy(np.stack([a, b, c])))
        same.append(float((za - zb).norm()))
        near.append(float((za - zc).norm()))
    return {
        "two_views_same_state": float(np.mean(same)),
        "same_view_0.1rad_apart": float(np.mean(near)),
        "ratio": float(np.mean(same) / max(np.mean(near), 1e-9)),
        "n": n,
    }
