"""Rollouts of DiffPush's own samples on training assets: the push-outcome model's data.

The scripted dataset only holds pushes that reached their target, so a model of "where does
this push leave the door" trained on it never sees the ways sampled pushes fail (a q_1 inside
the door, a push from the wrong side). Here the trained samplers, through a sampler client,
draw candidates (bidirectional towards a random target, and guided towards a random goal),
and PyBullet executes every one of them. The outcome model trains on rollouts on training assets
only; rollouts on held-out assets measure it.

Layout: ``DIR/shard_*.npz`` (per episode: cloud1 [E, N, 3], theta1, thetaT, asset_index,
object_pose, hinge_origin, hinge_basis; per rollout: episode [R], mode [R] (0 bidirectional,
1 guided), goal [R] (index into DOOR_RULES or -1), q [R, T, 3], final_angle [R], contact [R])
and ``DIR/manifest.json`` (config, checksums of the sampling models, counts, complete flag).
Shards already written are kept, so an interrupted run resumes and a larger --episodes
extends a run.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from experiments.common import execute, hinge_frame, make_episodes, observe_cloud
from services.models.classifiers import DOOR_RULES
from shared_schemas import ModelsResponse, Operation
from shared_schemas.client import SamplerClientBase

ROLLOUT_FORMAT = 1
GOALS = tuple(DOOR_RULES)
SAMPLING_COMPONENTS = ("encoder", "diffpush", "door_classifiers")


@dataclass
class RolloutConfig:
    episodes: int = 2400  # the committed outcome model's data (~18 min on 2 cores)
    bidirectional: int = 4  # candidates per episode towards its random target
    guided: int = 4  # candidates per episode towards one random goal
    scales: tuple[float, ...] = (10.0, 30.0)  # guidance scale drawn per episode
    sampler: str = "ddim"
    steps: int = 50  # the harnesses' default fast sampler
    shard_episodes: int = 50
    seed: int = 0
    # "train" feeds the outcome model; "heldout" only measures it (the tables' episodes use
    # other seeds on the held-out assets)
    split: str = "train"
    # a second round: sample the way a bundle *with* an outcome model does, with outcome
    # guidance on the guided candidates (goal) and the bidirectional ones (the angle read
    # from z_T), so the model also learns where its own guidance misleads it
    outcome_scale: float = 0.0
    target_scale: float = 0.0


def _episode_seed(cfg: RolloutConfig) -> int:
    # the harnesses' episode seeds are small integers on held-out assets; keep away from them
    return 1_000 + cfg.seed


def collect_rollouts(
    client: SamplerClientBase,
    out: str | Path,
    cfg: RolloutConfig | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    from sim.objects.assets import get_assets

    cfg = cfg or RolloutConfig()
    info = client.models()
    checksums = {m.name: m.checksum for m in info.models}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    man_path = out / "manifest.json"
    # what the rollouts depend on: the models that sample and observe, not the whole bundle
    # (training the outcome model on them changes the bundle's version, not the rollouts)
    samplers = {n: checksums[n] for n in SAMPLING_COMPONENTS}
    if cfg.target_scale > 0 and "angle_estimator" in checksums:  # it reads the targets
        samplers["angle_estimator"] = checksums["angle_estimator"]
    header = {"format": ROLLOUT_FORMAT, "config": asdict(cfg), "samplers": samplers}
    if man_path.exists():
        # more episodes extend a run (episode i and shard s do not depend on the total)
        old = json.loads(man_path.read_text())
        same = json.loads(json.dumps({**header, "config": {**asdict(cfg), "episodes": None}}))
        was = {k: old.get(k) for k in header}
        was["config"] = {**(was["config"] or {}), "episodes": None}
        if was != same:
            raise ValueError(
                f"{out} holds rollouts of another configuration or checkpoint "
                f"({old.get('model_version')}); use a fresh --out"
            )
    header["model_version"] = info.models[0].version if info.models else None
    man_path.write_text(json.dumps({**header, "complete": False}, indent=2))
    assets = get_assets(cfg.split)
    index = {a.asset_id: i for i, a in enumerate(assets)}
    eps = make_episodes(assets, cfg.episodes, _episode_seed(cfg))
    n_shards = (len(eps) + cfg.shard_episodes - 1) // cfg.shard_episodes
    t0 = time.time()
    counts = {"rollouts": 0, "episodes": 0}
    bar = tqdm(range(n_shards), desc="rollouts", disable=not progress)
    for s in bar:
        path = out / f"shard_{s:05d}.npz"
        part = eps[s * cfg.shard_episodes : (s + 1) * cfg.shard_episodes]
        if not path.exists() or _episodes_in(path) != len(part):  # new, or a shorter run's last
            arrays = _shard(client, info, part, index, cfg, s)
            tmp = out / f".{path.stem}.partial.npz"  # not matched by shard_*.npz
            np.savez(tmp, **arrays)
            tmp.replace(path)
        with np.load(path) as f:
            counts["rollouts"] += len(f["final_angle"])
            counts["episodes"] += len(f["theta1"])
        bar.set_postfix(rollouts=counts["rollouts"])
    for extra in sorted(out.glob("shard_*.npz"))[n_shards:]:  # a longer run's surplus
        extra.unlink()
    summary = {**header, **counts, "complete": True, "seconds": round(time.time() - t0, 1)}
    man_path.write_text(json.dumps(summary, indent=2))
    return summary


def _episodes_in(path: Path) -> int:
    with np.load(path) as f:
        return len(f["theta1"])


def _shard(
    client: SamplerClientBase,
    info: ModelsResponse,
    eps: list,
    index: dict[str, int],
    cfg: RolloutConfig,
    shard: int,
) -> dict[str, np.ndarray]:
    T, n_pts = info.dims.horizon, info.dims.n_points
    cloud1 = np.stack([observe_cloud(e, e.theta1, e.view1, n_pts) for e in eps])
    cloudT = np.stack([observe_cloud(e, e.thetaT, e.viewT, n_pts) for e in eps])
    enc1, encT = client.encode(cloud1), client.encode(cloudT)
    z1, zT = np.asarray(enc1.latents), np.asarray(encT.latents)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, shard, 0x0C0]))
    goal = rng.integers(0, len(GOALS), len(eps))
    scale = rng.choice(np.asarray(cfg.scales, dtype=float), len(eps))
    rows_ep, rows_mode, rows_goal, qs = [], [], [], []
    kb, kg = cfg.bidirectional, cfg.guided
    base = cfg.seed * 1_000_003 + 10_000_000 + 100_000 * shard
    common = {"steps": cfg.steps, "sampler": cfg.sampler}
    if kb:
        fields = [
            {**common, "z1": z1[i], "zT": zT[i], "num_samples": kb, "seed": base + i * kb}
            for i in range(len(eps))
        ]
        if cfg.target_scale > 0:
            if encT.door_angles is None:
                raise ValueError("target_scale needs a service that reads door angles")
            for f, a in zip(fields, encT.door_angles, strict=True):
                f.update(outcome_target=float(a), outcome_scale=cfg.target_scale)
        samples = client.sample_many(Operation.DIFFPUSH_BIDIRECTIONAL, fields)
        qs += [np.asarray(s.q) for s in samples]
        rows_ep += [i for i in range(len(eps)) for _ in range(kb)]
        rows_mode += [0] * (len(eps) * kb)
        rows_goal += [-1] * (len(eps) * kb)
    if kg:
        # one goal and scale per episode, so each guided batch shares its guidance term
        for gi, name in enumerate(GOALS):
            for sc in np.unique(scale):
                sel = [i for i in range(len(eps)) if goal[i] == gi and scale[i] == sc]
                if not sel:
                    continue
                seed0 = base + 50_000 + 1_000 * gi + int(sc)
                fields = [
                    {
                        **common,
                        "z1": z1[i],
                        "guidance": [(name, float(sc))],
                        "outcome_scale": cfg.outcome_scale,
                        "num_samples": kg,
                        "seed": seed0 + m * kg,
                    }
                    for m, i in enumerate(sel)
                ]
                samples = client.sample_many(Operation.DIFFPUSH_GUIDED, fields)
                qs += [np.asarray(s.q) for s in samples]
                rows_ep += [i for i in sel for _ in range(kg)]
                rows_mode += [1] * (len(sel) * kg)
                rows_goal += [gi] * (len(sel) * kg)
    q_all = np.concatenate(qs).astype(np.float32)
    final = np.zeros(len(q_all), np.float32)
    contact = np.zeros(len(q_all), bool)
    for r, (i, q) in enumerate(zip(rows_ep, q_all, strict=True)):
        res = execute(eps[i], q[: T - 1])
        final[r] = res["final_angle"]
        contact[r] = res["contact"]
    frames = [hinge_frame(e) for e in eps]
    return {
        "cloud1": cloud1.astype(np.float32),
        "theta1": np.array([e.theta1 for e in eps], np.float32),
        "thetaT": np.array([e.thetaT for e in eps], np.float32),
        "asset_index": np.array([index[e.asset.asset_id] for e in eps], np.int32),
        "object_pose": np.stack([e.pose for e in eps]).astype(np.float32),
        "hinge_origin": np.stack([f[0] for f in frames]).astype(np.float32),
        "hinge_basis": np.stack([f[1] for f in frames]).astype(np.float32),
        "episode": np.array(rows_ep, np.int32),
        "mode": np.array(rows_mode, np.int8),
        "goal": np.array(rows_goal, np.int8),
        "q": q_all,
        "final_angle": final,
        "contact": contact,
    }
