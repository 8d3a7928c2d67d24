"""Training stages: encoder(+decoder) -> frozen latents -> diffpush, classifiers, collision,
baselines.

Every stage writes its component directory under ``out`` (safetensors + config.json whose
``extra`` holds the stage's metrics) and refreshes ``out/manifest.json``, so a partially
trained directory is still inspectable and every stage can be re-run alone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from services.models.angle_estimator import DoorAngleEstimator
from services.models.baselines import EnergyModel, RegressionModel
from services.models.bundle import (
    BUNDLE_FORMAT,
    COMPONENTS,
    MANIFEST,
    REQUIRED,
    bundle_version,
    default_configs,
    digest_config,
    small_configs,
)
from services.models.checkpoint import CONFIG_NAME, sha256_file
from services.models.classifiers import DoorClassifiers, door_labels
from services.models.collision import PairwiseCollision
from services.models.decoder import FoldingDecoder, chamfer
from services.models.diffpush import DiffPush
from services.models.door_frame import (
    DoorFrameHead,
    frame_errors,
    frame_features,
    frame_head_for,
    orthonormal_frame,
    to_door,
)
from services.models.encoder import PointNet2Encoder
from services.models.outcome import PushOutcome
from services.training.data import (
    RolloutData,
    TrajectoryData,
    data_manifest_sha256,
    load_collision,
    load_rollouts,
    load_trajectories,
    rollouts_sha256,
)
from services.training.loop import fit, pick_device
from shared_schemas import ModelDims

STAGES = ("encoder", "diffpush", "classifiers", "collision", "baselines")
# stages that `all` does not run: "frames" refits the door-frame heads of a trained
# checkpoint (DiffPush, regression; collision is retrained, its MLP reads its head's output)
# "outcome" needs rollouts of a trained DiffPush (`dimsam rollouts`, run after `all`)
# "angle" fine-tunes a copy of the trained encoder as the door-angle estimator
# "ebm" retrains the EBM baseline alone ("baselines" trains it with the regression)
EXTRA_STAGES = ("frames", "outcome", "angle", "calibrate", "ebm")
ROLLOUTS_DIR = "rollouts"  # under --data; "rollouts_heldout" beside it only measures


@dataclass
class TrainConfig:
    d_z: int = 256
    size: str = "default"  # "default" or "small" network configurations
    seed: int = 0
    # 20000 steps (runs/ck9, session 3) lowered the held-out angle-head error 0.038 -> 0.030
    # rad but not Table I / II, and took `all` to 54 min against the 60 min budget
    encoder_steps: int = 12000
    encoder_batch: int = 32
    encoder_lr: float = 1e-3
    # the Chamfer term is ~0.1 in normalised units: these weights make the angle and frame
    # terms of the same size, so z resolves the angle and hinge to what a push needs
    aux_angle_weight: float = 10.0
    aux_frame_weight: float = 3.0  # encoder door-frame head (needs dataset format v2 labels)
    frame_steps: int = 3000  # door-frame heads of DiffPush / regression on frozen latents
    decoder_points: int = 256
    diffpush_steps: int = 8000
    diffpush_batch: int = 128
    diffpush_lr: float = 3e-4
    diffpush_ema: float = 0.999  # sample with an EMA of the weights (Diffuser)
    classifier_steps: int = 2000
    collision_steps: int = 2000
    baseline_steps: int = 2000
    # EBM: 3000 steps of batch 128 x 64 counter-examples, ~2 min on 2 CPU cores
    ebm_steps: int = 3000
    ebm_batch: int = 128
    outcome_steps: int = 4000
    # door-angle estimator (a fine-tuned copy of the encoder, ~0.12 s / step on 2 cores)
    angle_steps: int = 6000
    angle_batch: int = 64
    angle_lr: float = 3e-4
    # point subsets the estimator averages at inference, per reading (the encoder's 4 -> 16:
    # target reading 0.0304 -> 0.0281 rad on 600 held-out target clouds, 13 ms per cloud on 2
    # cores), and whether it also reads each cloud's reflection (mirror_plane_x): 8 subsets of
    # both cost the same as 16 of one and read 0.0270 (initial states: 0.0312 -> 0.0284)
    angle_test_subsets: int = 8
    angle_test_mirror: bool = True
    # the plane x = c the collected scenes are mirror-symmetric about: sim.scene puts the
    # object at x = 0 with symmetric jitter and views, hinges left or right equally often.
    # Recorded in the encoder's config (services/models/mirror.py); None for other data.
    mirror_plane_x: float | None = 0.0
    # knots of the angle estimator's read-out calibration (0: raw read-out)
    angle_calibration_knots: int = 40
    # rollout directories under --data the outcome stage trains on (`dimsam rollouts`)
    outcome_rollouts: tuple[str, ...] = (ROLLOUTS_DIR,)
    batch: int = 128
    threads: int = 2
    work_dir: str | None = None  # resume state + latent cache; default <out>/_work
    progress: bool = True
    # optional wall-clock caps per stage (s); none by default, so a run is reproducible and
    # every cosine LR schedule completes (`all` takes ~40-45 min on 2 free CPU cores)
    time_budgets_s: dict[str, float] = field(default_factory=dict)

    def configs(self, dims: ModelDims) -> dict[str, Any]:
        return small_configs(dims) if self.size == "small" else default_configs(dims)


def git_commit() -> str | None:
    try:
        r = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        return r.stdout.strip() or None if r.returncode == 0 else None
    except Exception:
        return None


def _dims(cfg: TrainConfig, data: TrajectoryData) -> ModelDims:
    return ModelDims(
        d_z=cfg.d_z,
        horizon=int(data.q.shape[1]),
        d_q=int(data.q.shape[2]),
        n_points=int(data.clouds.shape[2]),
    )


def _read_extra(d: Path) -> dict[str, Any]:
    return json.loads((d / CONFIG_NAME).read_text()).get("extra", {})


def write_manifest(
    out: Path, dims: ModelDims, data_sha: str | None, object_type: str = "microwave"
) -> dict:
    entries, checksums, configs, metrics = {}, {}, {}, {"components": {}}
    for name, klass in COMPONENTS.items():
        d = out / name
        if not (d / CONFIG_NAME).exists():
            continue
        digest = sha256_file(d / "model.safetensors")
        entries[name] = {"kind": klass.kind, "path": name, "sha256": digest}
        checksums[name] = digest
        configs[name] = digest_config(json.loads((d / CONFIG_NAME).read_text())["config"])
        metrics["components"][name] = _read_extra(d).get("metrics", {})
    manifest = {
        "format": BUNDLE_FORMAT,
        "object_type": object_type,
        "version": bundle_version(object_type, checksums, configs),
        "dims": dims.model_dump(),
        "models": entries,
        "data_manifest_sha256": data_sha,
        "commit": git_commit(),
        "metrics": metrics,
        "complete": all(n in entries for n in REQUIRED),
    }
    (out / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True))
    return manifest


def work(out: Path, cfg: TrainConfig) -> Path:
    """Resume state and caches: kept out of the checkpoint directory that gets committed."""
    return Path(cfg.work_dir) if cfg.work_dir else out / "_work"


def fit_stage(
    name: str,
    model: nn.Module,
    loss_fn: Callable[[torch.Generator], Tensor],
    steps: int,
    out: Path,
    cfg: TrainConfig,
    state_key: str = "",
    **kw: Any,
) -> dict:
    """`fit` with a stage's plumbing: resume state under the work dir, progress label and
    wall-clock cap (cfg.time_budgets_s) all named `name`; `kw` goes to `fit`. `state_key`
    names inputs beyond the training data (the work dir's key) that the state belongs to."""
    return fit(
        model,
        loss_fn,
        steps,
        state_dir=work(out, cfg) / "state" / (f"{name}-{state_key}" if state_key else name),
        desc=name,
        time_budget_s=cfg.time_budgets_s.get(name),
        progress=cfg.progress,
        **kw,
    )


def _t(x: np.ndarray, dev: torch.device) -> Tensor:
    return torch.from_numpy(np.ascontiguousarray(x)).to(dev)


# --- encoder ---------------------------------------------------------------------------------


def random_points(points: Tensor, k: int, g: torch.Generator) -> Tensor:
    """k points of each cloud [B, N, 3], drawn uniformly without replacement from `g` (CPU
    generator, so a seeded run draws the same subsets on any device)."""
    b, n, _ = points.shape
    sub = torch.rand(b, n, generator=g).argsort(1)[:, :k].to(points.device)
    return torch.gather(points, 1, sub.unsqueeze(-1).expand(-1, -1, 3))


def train_encoder(
    data: TrajectoryData, out: Path, cfg: TrainConfig, val: TrajectoryData | None = None
) -> dict:
    dev = pick_device()
    dims = _dims(cfg, data)
    cfgs = cfg.configs(dims)
    torch.manual_seed(cfg.seed)
    enc_cfg = dataclasses.replace(cfgs["encoder"], mirror_plane_x=cfg.mirror_plane_x)
    enc = PointNet2Encoder(enc_cfg).to(dev)
    dec = FoldingDecoder(cfgs["decoder"]).to(dev)
    clouds = _t(data.clouds.reshape(-1, *data.clouds.shape[2:]), dev)
    full = _t(data.full_clouds.reshape(-1, *data.full_clouds.shape[2:]), dev)
    angles = _t(data.angles.reshape(-1), dev)
    use_frame = enc.frame_head is not None and cfg.aux_frame_weight > 0 and data.has_frames
    if use_frame:
        T = data.angles.shape[1]
        f_origin = _t(np.repeat(data.hinge_origin, T, axis=0), dev)  # type: ignore[arg-type]
        f_basis = _t(np.repeat(data.hinge_basis, T, axis=0), dev)  # type: ignore[arg-type]
        enc.frame_head.origin_mean.copy_(f_origin.mean(0))  # type: ignore[union-attr]
    center = full.reshape(-1, 3).mean(0)
    scale = (full.reshape(-1, 3) - center).std()
    for m in (enc, dec):
        m.center.copy_(center)
        m.scale.copy_(scale)
    n_in = min(clouds.shape[1], enc.cfg.n_points)
    k_out = min(cfg.decoder_points, full.shape[1])

    class AE(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.enc, self.dec = enc, dec

    ae = AE()
    n = clouds.shape[0]

    def loss_fn(g: torch.Generator) -> Tensor:
        idx = torch.randint(0, n, (cfg.encoder_batch,), generator=g).to(dev)
        # random subset of the partial cloud (augmentation), then the encoder's own FPS
        x = random_points(clouds[idx], n_in, g)
        target = enc.normalize(random_points(full[idx], k_out, g))
        z = enc(x, resample=False)
        seeds = torch.rand(cfg.encoder_batch, k_out, dec.cfg.seed_dim, generator=g).to(dev)
        loss = chamfer(dec(z, seeds), target).mean()
        if enc.angle_head is not None and cfg.aux_angle_weight > 0:
            a = enc.angle_head(z).squeeze(-1)
            loss = loss + cfg.aux_angle_weight * ((a - angles[idx]) ** 2).mean()
        if use_frame:
            fl = enc.frame_head.loss(z, f_origin[idx], f_basis[idx])  # type: ignore[union-attr]
            loss = loss + cfg.aux_frame_weight * fl
        return loss

    m = fit_stage(
        "encoder",
        ae,
        loss_fn,
        cfg.encoder_steps,
        out,
        cfg,
        lr=cfg.encoder_lr,
        seed=cfg.seed,
    )
    m["aux_angle_weight"] = cfg.aux_angle_weight
    m["aux_frame_weight"] = cfg.aux_frame_weight if use_frame else 0.0
    if val is not None:
        m["val"] = evaluate_encoder(enc, dec, val, k_out)
    enc.save_pretrained(out / "encoder", extra={"metrics": m})
    dec.save_pretrained(
        out / "decoder", extra={"metrics": {"chamfer_val": m.get("val", {}).get("chamfer")}}
    )
    return m


# --- door-angle estimator --------------------------------------------------------------------


def train_angle_estimator(
    data: TrajectoryData, out: Path, cfg: TrainConfig, val: TrajectoryData | None = None
) -> dict:
    """Fine-tune a copy of the checkpoint's encoder on the door angle alone (L1, random point
    subsets like the encoder's training); the encoder and z are untouched."""
    dev = pick_device()
    enc_dir = out / "encoder"
    if not (enc_dir / CONFIG_NAME).exists():
        raise FileNotFoundError(f"{enc_dir}: the angle stage starts from a trained encoder")
    enc = PointNet2Encoder.from_pretrained(enc_dir, dev)
    mirror = cfg.angle_test_mirror and enc.cfg.mirror_plane_x is not None
    est = DoorAngleEstimator.from_encoder(enc, cfg.angle_test_subsets, test_mirror=mirror)
    est.train()
    clouds = _t(data.clouds.reshape(-1, *data.clouds.shape[2:]), dev)
    angles = _t(data.angles.reshape(-1), dev)
    n, n_in, bs = clouds.shape[0], min(clouds.shape[1], est.cfg.n_points), cfg.angle_batch

    def loss_fn(g: torch.Generator) -> Tensor:
        idx = torch.randint(0, n, (bs,), generator=g).to(dev)
        x = random_points(clouds[idx], n_in, g)
        return (est(x, resample=False) - angles[idx]).abs().mean()

    m = fit_stage(
        "angle",
        est,
        loss_fn,
        cfg.angle_steps,
        out,
        cfg,
        lr=cfg.angle_lr,
        seed=cfg.seed + 11,
        weight_decay=1e-4,
    )
    m = {k: v for k, v in m.items() if k != "loss_curve"}
    m["encoder_sha256"] = sha256_file(enc_dir / "model.safetensors")
    est.eval()
    if cfg.angle_calibration_knots:
        est, m["calibration"] = calibrate_angle_estimator(est, data, cfg, val)
    if val is not None:
        m["val"] = angle_metrics(est, enc, val)
    est.save_pretrained(out / "angle_estimator", extra={"metrics": m})
    return m


def calibrate_angle_estimator(
    est: DoorAngleEstimator, data: TrajectoryData, cfg: TrainConfig, val: TrajectoryData | None
) -> tuple[DoorAngleEstimator, dict]:
    """The estimator with a monotone read-out map fitted on the training pushes' *final*
    states, whose angles are distributed like the targets a push is asked for (a tenth of
    them closed, a sixth at the limit, where the raw read-out shrinks inwards)."""
    dev = next(est.parameters()).device
    raw = est.read_raw(_t(data.clouds[:, -1], dev)).cpu().numpy()
    # at least 5 clouds per knot (a small dataset gets a coarser map, a tiny one none)
    knots = min(cfg.angle_calibration_knots, len(raw) // 5)
    m: dict[str, Any] = {"knots": knots, "fit_clouds": len(raw)}
    if knots < 2:
        m["skipped"] = f"{len(raw)} final states are too few to fit a calibration"
        return est, m
    cal = est.with_calibration(raw, data.angles[:, -1], knots).eval()
    if val is not None:  # final states of held-out pushes: raw against calibrated
        truth = val.angles[:, -1]
        vraw = est.read_raw(_t(val.clouds[:, -1], dev))  # one network pass for both figures
        m["val_final_states"] = {
            "n": len(truth),
            "raw_mae_rad": float(np.abs(vraw.cpu().numpy() - truth).mean()),
            "calibrated_mae_rad": float(np.abs(cal.calibrate(vraw).cpu().numpy() - truth).mean()),
        }
    return cal, m


def refit_angle_calibration(
    data: TrajectoryData, out: Path, cfg: TrainConfig, val: TrajectoryData | None = None
) -> dict:
    """Fit (or refit) the calibration of a checkpoint's trained angle estimator, weights kept."""
    est_dir = out / "angle_estimator"
    if not (est_dir / CONFIG_NAME).exists():
        raise FileNotFoundError(f"{est_dir}: no angle estimator to calibrate (`train angle`)")
    meta = json.loads((est_dir / CONFIG_NAME).read_text())
    est = DoorAngleEstimator.from_pretrained(est_dir, pick_device()).eval()
    # read_raw bypasses an existing map, so a refit starts from the network's own read-out
    cal, cm = calibrate_angle_estimator(est, data, cfg, val)
    m = dict(meta.get("extra", {}).get("metrics", {}))
    m["calibration"] = cm
    cal.save_pretrained(est_dir, extra={"metrics": m})
    return cm


@torch.no_grad()
def angle_metrics(
    est: DoorAngleEstimator, enc: PointNet2Encoder, val: TrajectoryData, n: int = 1024
) -> dict:
    """Mean / median absolute angle error on held-out clouds: the estimator against the
    encoder's angle head on the same clouds."""
    est.eval()
    enc.eval()
    M, T = val.angles.shape
    pick = np.random.default_rng(0).choice(M * T, size=min(n, M * T), replace=False)
    dev = next(est.parameters()).device
    clouds = val.clouds.reshape(M * T, *val.clouds.shape[2:])[pick]
    truth = val.angles.reshape(-1)[pick]
    res: dict[str, Any] = {"n": len(pick)}
    readings = {"estimator": est.read(_t(clouds, dev))}
    if enc.angle_head is not None:
        readings["encoder_head"] = enc.angle_head(_t(encode_clouds(enc, clouds), dev)).squeeze(-1)
    for name, a in readings.items():
        err = np.abs(a.cpu().numpy() - truth)
        res[f"{name}_mae_rad"] = float(err.mean())
        res[f"{name}_median_ae_rad"] = float(np.median(err))
    return res


@torch.no_grad()
def encode_clouds(
    enc: PointNet2Encoder, clouds: np.ndarray, batch: int = 128, progress: bool = False
) -> np.ndarray:
    dev = next(enc.parameters()).device
    flat = clouds.reshape(-1, *clouds.shape[-2:])
    outs = []
    from tqdm import tqdm

    for i in tqdm(range(0, len(flat), batch), desc="encode", disable=not progress):
        outs.append(enc(_t(flat[i : i + batch], dev)).cpu().numpy())
    z = np.concatenate(outs) if outs else np.zeros((0, enc.cfg.d_z), np.float32)
    return z.reshape(*clouds.shape[:-2], enc.cfg.d_z).astype(np.float32)


@torch.no_grad()
def evaluate_encoder(
    enc: PointNet2Encoder, dec: FoldingDecoder, val: TrajectoryData, k: int = 512, n: int = 256
) -> dict:
    """Held-out Chamfer and latent distances (same state, two subsets vs ~0.1 rad apart)."""
    rng = np.random.default_rng(0)
    enc.eval()
    dec.eval()
    dev = next(enc.parameters()).device
    M, T = val.angles.shape
    pick = rng.choice(M * T, size=min(n, M * T), replace=False)
    clouds = val.clouds.reshape(M * T, *val.clouds.shape[2:])[pick]
    full = val.full_clouds.reshape(M * T, *val.full_clouds.shape[2:])[pick]
    z = _t(encode_clouds(enc, clouds), dev)
    seeds = torch.rand(
        len(pick), k, dec.cfg.seed_dim, generator=torch.Generator().manual_seed(0)
    ).to(dev)
    pred = dec(z, seeds) * dec.scale + dec.center
    ks = rng.choice(full.shape[1], size=min(k, full.shape[1]), replace=False)
    cd = chamfer(pred, _t(full[:, ks], dev))
    res: dict[str, Any] = {
        "chamfer": float(cd.mean()),
        "chamfer_unit": "m^2 (mean squared NN distance, both ways)",
    }
    if enc.angle_head is not None:
        a = enc.angle_head(z).squeeze(-1).cpu().numpy()
        res["angle_head_mae"] = float(np.abs(a - val.angles.reshape(-1)[pick]).mean())
    if enc.frame_head is not None and val.has_frames:
        traj = pick // T
        res["frame_head"] = frame_errors(
            enc.frame_head(z),
            _t(val.hinge_origin[traj], dev),  # type: ignore[index]
            _t(val.hinge_basis[traj], dev),  # type: ignore[index]
        )
    res.update(latent_view_stats(enc, val))
    return res


@torch.no_grad()
def latent_view_stats(enc: PointNet2Encoder, val: TrajectoryData, n: int = 200) -> dict:
    """Two partial views of one state = two random halves of the observed cloud, vs consecutive
    states of a trajectory whose angles differ by about 0.1 rad (per-pair normalised by the
    typical latent norm)."""
    rng = np.random.default_rng(1)
    M, T = val.angles.shape
    dev = next(enc.parameters()).device
    same, diff = [], []
    for _ in range(n):
        m, t = int(rng.integers(M)), int(rng.integers(T - 1))
        c = val.clouds[m, t]
        perm = rng.permutation(len(c))
        half = len(c) // 2
        za, zb = enc(_t(np.stack([c[perm[:half]], c[perm[half:]]]), dev))
        same.append(float((za - zb).norm()))
        da = abs(val.angles[m, t + 1] - val.angles[m, t])
        if 0.05 <= da <= 0.15:
            z1, z2 = enc(_t(np.stack([val.clouds[m, t], val.clouds[m, t + 1]]), dev))
            diff.append(float((z1 - z2).norm()))
    return {
        "latent_dist_same_state_two_subsets": float(np.mean(same)),
        "latent_dist_angle_0.05_to_0.15rad": float(np.mean(diff)) if diff else None,
        "n_angle_pairs": len(diff),
    }


def load_latents(
    out: Path, data_dir: Path, split: str, cfg: TrainConfig
) -> tuple[TrajectoryData, np.ndarray]:
    """Frozen-encoder latents of a split, cached in the work dir (not the committed checkpoint
    directory) keyed by the encoder and data sha256."""
    data = load_trajectories(data_dir, split)
    key = f"latents_{split}_{data_manifest_sha256(data_dir, split)[:12]}"
    return data, cached_latents(out, cfg, key, data.clouds)


def cached_latents(out: Path, cfg: TrainConfig, key: str, clouds: np.ndarray) -> np.ndarray:
    """The checkpoint encoder's latents of `clouds`, cached in the work dir under `key` and
    the encoder's sha256 (a retrained encoder never reads stale latents)."""
    enc_sha = sha256_file(out / "encoder" / "model.safetensors")
    cache = work(out, cfg) / "cache" / f"{key}_{enc_sha[:12]}.npz"
    if cache.exists():
        with np.load(cache) as f:
            return f["z"]
    enc = PointNet2Encoder.from_pretrained(out / "encoder", pick_device())
    z = encode_clouds(enc, clouds, progress=cfg.progress)
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez(cache, z=z)
    return z


# --- door frame ------------------------------------------------------------------------------


def _label_frame(data: TrajectoryData, dev: torch.device) -> tuple[Tensor, Tensor]:
    if not data.has_frames:
        raise ValueError(
            "q_frame='door' needs the hinge labels of dataset format v2 (hinge_origin, "
            "hinge_basis); re-run `dimsam collect` or train with q_frame='world'"
        )
    o = _t(data.hinge_origin, dev)  # type: ignore[arg-type]
    b = _t(data.hinge_basis, dev)  # type: ignore[arg-type]
    return orthonormal_frame(frame_features(o, b))


def door_coordinates(data: TrajectoryData, q: Tensor) -> Tensor:
    """World waypoints [M, T, 3] -> coordinates in each trajectory's labelled door frame."""
    return to_door(q, _label_frame(data, q.device))


def fit_frame_head(
    head: DoorFrameHead,
    data: TrajectoryData,
    Z: Tensor,
    cfg: TrainConfig,
    out: Path,
    name: str,
) -> dict:
    """Train a door-frame head on frozen latents of every step (one label per trajectory);
    reports its errors on the last 10 % of trajectories, which it does not train on."""
    dev = Z.device
    o, b = _label_frame(data, dev)
    M, T = Z.shape[:2]
    n_val = max(1, M // 10) if M >= 10 else 0
    n_tr = M - n_val
    zf = Z[:n_tr].reshape(-1, Z.shape[-1])
    of = o[:n_tr].repeat_interleave(T, 0)
    bf = b[:n_tr].repeat_interleave(T, 0)
    head.set_normalizer(zf, of)

    def loss_fn(g: torch.Generator) -> Tensor:
        idx = torch.randint(0, len(zf), (256,), generator=g).to(dev)
        return head.loss(zf[idx], of[idx], bf[idx])

    m = fit_stage(
        name,
        head,
        loss_fn,
        cfg.frame_steps,
        out,
        cfg,
        lr=1e-3,
        seed=cfg.seed + 5,
        weight_decay=1e-4,
    )
    if n_val:
        with torch.no_grad():
            zv = Z[n_tr:].reshape(-1, Z.shape[-1])
            m["val"] = frame_errors(
                head(zv), o[n_tr:].repeat_interleave(T, 0), b[n_tr:].repeat_interleave(T, 0)
            )
            m["val"]["n_trajectories"] = n_val
    return {k: v for k, v in m.items() if k != "loss_curve"}


def refit_frame_heads(
    data: TrajectoryData, z: np.ndarray, data_dir: Path, out: Path, cfg: TrainConfig, dims
) -> dict:
    """Replace the door-frame heads of a trained checkpoint by fresh ones built from the
    current default configuration (e.g. with `frame_uncertainty`) fitted on the same latents;
    the diffusion and regression networks are untouched (they learn q in the labelled frame)."""
    dev = pick_device()
    Z = _t(z, dev)
    target = cfg.configs(dims)
    res: dict[str, Any] = {}
    # a refit starts from scratch: resume state of an earlier refit / collision run would
    # otherwise be picked up by `fit`
    for n in ("diffpush_frame_refit", "regression_frame_refit", "collision", "collision_frame"):
        shutil.rmtree(work(out, cfg) / "state" / n, ignore_errors=True)
    for name, klass in (("diffpush", DiffPush), ("regression", RegressionModel)):
        d = out / name
        if not (d / CONFIG_NAME).exists():
            continue
        model = klass.from_pretrained(d, dev)
        if model.frame_head is None:
            continue
        model.cfg.frame_uncertainty = target[name].frame_uncertainty
        model.cfg.frame_hidden = target[name].frame_hidden
        model.frame_head = frame_head_for(
            "door", "q_frame", model.cfg.d_z, model.cfg.frame_hidden, model.cfg.frame_uncertainty
        ).to(dev)
        torch.manual_seed(cfg.seed + 6)
        fm = fit_frame_head(model.frame_head, data, Z, cfg, out, f"{name}_frame_refit")
        extra = _read_extra(d)
        extra.setdefault("metrics", {})["frame_head"] = fm
        model.save_pretrained(d, extra=extra)
        res[name] = fm
    if (out / "collision" / CONFIG_NAME).exists():
        res["collision"] = train_collision(data_dir, out, cfg, dims, (data, z))
    return res


# --- diffpush --------------------------------------------------------------------------------


def train_diffpush(data: TrajectoryData, z: np.ndarray, out: Path, cfg: TrainConfig) -> dict:
    dev = pick_device()
    dims = _dims(cfg, data)
    torch.manual_seed(cfg.seed + 1)
    model = DiffPush(cfg.configs(dims)["diffpush"]).to(dev)
    Z, Q = _t(z, dev), _t(data.q, dev)
    frame_m = None
    if model.frame_head is not None:
        frame_m = fit_frame_head(model.frame_head, data, Z, cfg, out, "diffpush_frame")
        Q = door_coordinates(data, Q)
    model.set_normalizer(Z, Q)
    n = Z.shape[0]

    def loss_fn(g: torch.Generator) -> Tensor:
        idx = torch.randint(0, n, (cfg.diffpush_batch,), generator=g).to(dev)
        return model.loss(Z[idx], Q[idx], generator=g)

    m = fit_stage(
        "diffpush",
        model,
        loss_fn,
        cfg.diffpush_steps,
        out,
        cfg,
        lr=cfg.diffpush_lr,
        seed=cfg.seed + 1,
        ema_decay=cfg.diffpush_ema or None,
    )
    m["parameters"] = model.num_parameters()
    if frame_m is not None:
        m["frame_head"] = frame_m
    model.save_pretrained(out / "diffpush", extra={"metrics": m})
    return m


# --- classifiers -----------------------------------------------------------------------------


def _bce_metrics(logits: Tensor, labels: Tensor) -> dict[str, float]:
    acc = ((logits > 0).float() == labels).float().mean(0)
    return {"accuracy": float(acc.mean()), "per_class": [round(float(a), 4) for a in acc]}


def auroc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Rank-based AUROC (Mann-Whitney U), ties averaged."""
    scores, labels = np.asarray(scores, float), np.asarray(labels).astype(bool)
    npos, nneg = labels.sum(), (~labels).sum()
    if npos == 0 or nneg == 0:
        return float("nan")
    order = scores.argsort()
    ranks = np.empty(len(scores))
    s = scores[order]
    i = 0
    while i < len(s):
        j = i
        while j + 1 < len(s) and s[j + 1] == s[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return float((ranks[labels].sum() - npos * (npos + 1) / 2) / (npos * nneg))


def train_classifiers(
    data: TrajectoryData,
    z: np.ndarray,
    out: Path,
    cfg: TrainConfig,
    val: tuple[TrajectoryData, np.ndarray] | None = None,
) -> dict:
    dev = pick_device()
    dims = _dims(cfg, data)
    torch.manual_seed(cfg.seed + 2)
    model = DoorClassifiers(cfg.configs(dims)["door_classifiers"]).to(dev)
    dp = DiffPush.from_pretrained(out / "diffpush", dev)
    Z = _t(z.reshape(-1, z.shape[-1]), dev)
    Y = door_labels(_t(data.angles.reshape(-1), dev), model.cfg.names)
    # same per-dimension statistics as DiffPush, so noisy heads see DiffPush's x_t space
    model.z_mean.copy_(dp.z_mean)
    model.z_std.copy_(dp.z_std)
    n = Z.shape[0]
    bce = nn.functional.binary_cross_entropy_with_logits

    def loss_fn(g: torch.Generator) -> Tensor:
        idx = torch.randint(0, n, (cfg.batch,), generator=g).to(dev)
        zb, yb = Z[idx], Y[idx]
        loss = bce(model.logits(zb), yb)
        if model.cfg.noise_aware:
            t = torch.randint(0, dp.cfg.n_steps, (cfg.batch,), generator=g).to(dev)
            noise = torch.randn((zb.shape[0], dp.x_dz), generator=g).to(dev)
            # the noisy heads read DiffPush's noisy x_t z channels, mapped to d_z
            zt = dp.x_to_nz(dp.schedule.q_sample(dp.normalize_z(zb), t, noise))
            loss = loss + bce(model.noisy_logits(zt, t), yb)
        return loss

    m = fit_stage(
        "classifiers",
        model,
        loss_fn,
        cfg.classifier_steps,
        out,
        cfg,
        lr=1e-3,
        seed=cfg.seed + 2,
    )
    if val is not None:
        vd, vz = val
        with torch.no_grad():
            vZ = _t(vz.reshape(-1, vz.shape[-1]), dev)
            vY = door_labels(_t(vd.angles.reshape(-1), dev), model.cfg.names)
            m["val"] = _bce_metrics(model.logits(vZ), vY)
            if model.cfg.noise_aware:
                t = torch.full((vZ.shape[0],), 50, dtype=torch.long, device=dev)
                noise = torch.randn(
                    (vZ.shape[0], dp.x_dz), generator=torch.Generator().manual_seed(0)
                )
                zt = dp.x_to_nz(dp.schedule.q_sample(dp.normalize_z(vZ), t, noise.to(dev)))
                m["val_noisy_t50"] = _bce_metrics(model.noisy_logits(zt, t), vY)
    m["names"] = list(model.cfg.names)
    model.save_pretrained(out / "door_classifiers", extra={"metrics": m})
    return m


# --- collision -------------------------------------------------------------------------------


def train_collision(
    data_dir: Path,
    out: Path,
    cfg: TrainConfig,
    dims: ModelDims,
    traj: tuple[TrajectoryData, np.ndarray] | None = None,
) -> dict:
    """`traj`: the trajectory split and its latents when the caller already has them (the
    door-frame head learns from their hinge labels); loaded otherwise."""
    dev = pick_device()
    torch.manual_seed(cfg.seed + 3)
    model = PairwiseCollision(cfg.configs(dims)["collision"]).to(dev)
    cd = load_collision(data_dir, "train")
    if cd is None:
        raise FileNotFoundError(f"no collision_*.npz under {data_dir / 'train'}")
    enc = PointNet2Encoder.from_pretrained(out / "encoder", dev)
    Z = _t(encode_clouds(enc, cd.clouds, progress=cfg.progress), dev)
    P = _t(np.concatenate([cd.obstacle_pos, cd.obstacle_yaw[:, None]], -1), dev)
    S, Y = _t(cd.obstacle_size, dev), _t(cd.label, dev)
    frame_m = None
    if model.frame_head is not None:
        # the frame head learns from the trajectory split's hinge labels (same encoder)
        tdata, tz = traj if traj is not None else load_latents(out, data_dir, "train", cfg)
        frame_m = fit_frame_head(model.frame_head, tdata, _t(tz, dev), cfg, out, "collision_frame")
    rng = np.random.default_rng(cfg.seed)
    perm = rng.permutation(len(cd))
    nval = max(1, len(cd) // 5)
    va, tr = _t(perm[:nval], dev), _t(perm[nval:], dev)
    model.z_mean.copy_(Z[tr].mean(0))
    model.z_std.copy_(Z[tr].std(0).clamp_min(1e-3))
    with torch.no_grad():
        Pm = model.obstacle_coordinates(Z[tr], P[tr])
    model.pos_mean.copy_(Pm[:, :3].mean(0))
    model.pos_std.copy_(Pm[:, :3].std(0).clamp_min(1e-3))
    model.size_mean.copy_(S[tr].mean(0))
    model.size_std.copy_(S[tr].std(0).clamp_min(1e-3))
    pos_w = (Y[tr] == 0).sum() / (Y[tr] == 1).sum().clamp_min(1)

    def loss_fn(g: torch.Generator) -> Tensor:
        idx = tr[torch.randint(0, len(tr), (cfg.batch,), generator=g).to(dev)]
        lg = model.logits(Z[idx], P[idx], S[idx])
        return nn.functional.binary_cross_entropy_with_logits(
            lg, Y[idx], pos_weight=pos_w.clamp(0.2, 5.0)
        )

    m = fit_stage(
        "collision",
        model,
        loss_fn,
        cfg.collision_steps,
        out,
        cfg,
        lr=1e-3,
        seed=cfg.seed + 3,
        weight_decay=1e-4,
    )
    with torch.no_grad():
        p = model(Z[va], P[va], S[va]).cpu().numpy()
    y = cd.label[perm[:nval]]
    m["val"] = {
        "accuracy": float(((p > 0.5) == (y > 0.5)).mean()),
        "auroc": auroc(p, y),
        "n": int(nval),
        "positive_rate": float(y.mean()),
    }
    if frame_m is not None:
        m["frame_head"] = frame_m
    model.save_pretrained(out / "collision", extra={"metrics": m})
    return m


# --- baselines -------------------------------------------------------------------------------


def train_baselines(
    data: TrajectoryData,
    z: np.ndarray,
    out: Path,
    cfg: TrainConfig,
    names: tuple[str, ...] = ("regression", "ebm"),
) -> dict:
    """The paper's baselines on the scripted pushes (`names`: which of them)."""
    dev = pick_device()
    dims = _dims(cfg, data)
    cfgs = cfg.configs(dims)
    Z, Qw = _t(z, dev), _t(data.q, dev)
    n = Z.shape[0]
    res = {}
    for name, klass in (("regression", RegressionModel), ("ebm", EnergyModel)):
        if name not in names:
            continue
        torch.manual_seed(cfg.seed + 4)
        model = klass(cfgs[name]).to(dev)
        Q = Qw
        frame_m = None
        if getattr(model, "frame_head", None) is not None:
            frame_m = fit_frame_head(model.frame_head, data, Z, cfg, out, f"{name}_frame")
            Q = door_coordinates(data, Qw)
        model.z_mean.copy_(Z.reshape(-1, Z.shape[-1]).mean(0))
        model.z_std.copy_(Z.reshape(-1, Z.shape[-1]).std(0).clamp_min(1e-3))
        model.q_mean.copy_(Q.reshape(-1, Q.shape[-1]).mean(0))
        model.q_std.copy_(Q.reshape(-1, Q.shape[-1]).std(0).clamp_min(1e-3))
        if isinstance(model, EnergyModel) and model.has_prior:
            model.fit_prior(Q)
        bs = cfg.ebm_batch if name == "ebm" else cfg.batch

        def loss_fn(g: torch.Generator, model=model, name=name, Q=Q, bs=bs) -> Tensor:
            idx = torch.randint(0, n, (bs,), generator=g).to(dev)
            if name == "ebm":
                return model.loss(Z[idx, 0], Z[idx, -1], Q[idx], generator=g)
            return model.loss(Z[idx, 0], Z[idx, -1], Q[idx])

        m = fit_stage(
            name,
            model,
            loss_fn,
            cfg.ebm_steps if name == "ebm" else cfg.baseline_steps,
            out,
            cfg,
            lr=1e-3,
            seed=cfg.seed + 4,
            weight_decay=1e-4,
        )
        if frame_m is not None:
            m["frame_head"] = frame_m
        model.save_pretrained(out / name, extra={"metrics": m})
        res[name] = m
    return res


# --- push outcome ----------------------------------------------------------------------------


def _rollout_rows(
    out: Path, d: Path, cfg: TrainConfig, dev: torch.device
) -> tuple[RolloutData, Tensor, Tensor, Tensor]:
    """(rollouts, z_1 [R, d_z], door-frame q [R, T, 3] in the labelled frame, final [R])."""
    ro = load_rollouts(d)
    ze = _t(cached_latents(out, cfg, f"rollouts_{rollouts_sha256(d)[:12]}", ro.cloud1), dev)
    ep = torch.from_numpy(ro.episode).to(dev)
    frame = orthonormal_frame(
        frame_features(_t(ro.hinge_origin, dev)[ep], _t(ro.hinge_basis, dev)[ep])
    )
    return ro, ze[ep], to_door(_t(ro.q, dev), frame), _t(ro.final_angle, dev)


@torch.no_grad()
def outcome_metrics(model: PushOutcome, ro: RolloutData, z1: Tensor, q_world: Tensor) -> dict:
    """Prediction error of executed outcomes, and what ranking candidates by it buys: per
    episode, the bidirectional candidate whose predicted outcome is nearest its target angle
    against the first candidate and the best one in hindsight (the tables' use)."""
    mu, std = model(z1, q_world)
    mu, std = mu.cpu().numpy(), std.cpu().numpy()
    final = ro.final_angle
    err = np.abs(mu - final)
    res: dict[str, Any] = {
        "n": len(final),
        "mae_rad": float(err.mean()),
        "median_ae_rad": float(np.median(err)),
        "within_1std": float(np.mean(err < std)),
    }
    target = ro.thetaT
    first, picked, oracle = [], [], []
    for e in np.unique(ro.episode):
        rows = np.flatnonzero((ro.episode == e) & (ro.mode == 0))
        if len(rows) < 2:
            continue
        real = np.abs(final[rows] - target[e])
        first.append(real[0])
        picked.append(real[np.argmin(np.abs(mu[rows] - target[e]))])
        oracle.append(real.min())
    if first:
        res["bidirectional_selection"] = {
            "episodes": len(first),
            "first_candidate_err_rad": float(np.mean(first)),
            "picked_by_outcome_err_rad": float(np.mean(picked)),
            "best_in_hindsight_err_rad": float(np.mean(oracle)),
        }
    return res


def train_outcome(
    data: TrajectoryData, z: np.ndarray, data_dir: Path, out: Path, cfg: TrainConfig
) -> dict:
    """PushOutcome on the scripted pushes plus executed DiffPush samples (`dimsam rollouts`,
    the directories cfg.outcome_rollouts under data_dir); 10 % of each directory's episodes
    are held back, and rollouts on held-out assets (when present) measure the model."""
    dev = pick_device()
    dims = _dims(cfg, data)
    torch.manual_seed(cfg.seed + 7)
    model = PushOutcome(cfg.configs(dims)["outcome"]).to(dev)
    rdirs = [data_dir / d for d in cfg.outcome_rollouts]
    for rdir in rdirs:
        if not (rdir / "manifest.json").exists():
            raise FileNotFoundError(
                f"{rdir} has no rollouts: run `dimsam rollouts --checkpoint {out} --out {rdir}`"
                " first"
            )
    Z = _t(z, dev)
    frame_m = None
    if model.frame_head is not None:
        frame_m = fit_frame_head(model.frame_head, data, Z, cfg, out, "outcome_frame")
    T1 = dims.horizon - 1
    # scripted pushes: z_1 and q in the labelled door frame, executed final angle
    if data.final_angle is None:
        raise ValueError("the outcome stage needs the dataset's final_angle (re-run collect)")
    door = model.frame_head is not None
    zs = Z[:, 0]
    qs = (door_coordinates(data, _t(data.q, dev)) if door else _t(data.q, dev))[:, :T1]
    parts_z, parts_q, parts_f = [zs], [qs], [_t(data.final_angle, dev)]
    held: list[tuple[str, RolloutData, Tensor]] = []
    for rdir in rdirs:
        ro, zr, qr, fr = _rollout_rows(out, rdir, cfg, dev)
        qr = (qr if door else _t(ro.q, dev))[:, :T1]
        # hold back whole episodes: validation candidates share no initial cloud with training
        n_ep = len(ro.theta1)
        val_ep = np.random.default_rng(cfg.seed).permutation(n_ep)[: max(1, n_ep // 10)]
        is_val = torch.isin(torch.from_numpy(ro.episode), torch.from_numpy(val_ep)).to(dev)
        parts_z.append(zr[~is_val])
        parts_q.append(qr[~is_val])
        parts_f.append(fr[~is_val])
        held.append((rdir.name, _subset(ro, is_val.cpu().numpy()), zr[is_val]))
    Zt, Qt, Ft = torch.cat(parts_z), torch.cat(parts_q), torch.cat(parts_f)
    model.z_mean.copy_(Zt.mean(0))
    model.z_std.copy_(Zt.std(0).clamp_min(1e-3))
    model.q_mean.copy_(Qt.reshape(-1, Qt.shape[-1]).mean(0))
    model.q_std.copy_(Qt.reshape(-1, Qt.shape[-1]).std(0).clamp_min(1e-3))
    n = len(Zt)

    def loss_fn(g: torch.Generator) -> Tensor:
        idx = torch.randint(0, n, (256,), generator=g).to(dev)
        return model.loss(Zt[idx], Qt[idx], Ft[idx])

    ro_sha = {d.name: rollouts_sha256(d) for d in rdirs}
    m = fit_stage(
        "outcome",
        model,
        loss_fn,
        cfg.outcome_steps,
        out,
        cfg,
        # other rollouts are other training data: a finished run on them must not resume
        state_key=hashlib.sha256(json.dumps(ro_sha, sort_keys=True).encode()).hexdigest()[:12],
        lr=1e-3,
        seed=cfg.seed + 7,
        weight_decay=1e-4,
    )
    m = {k: v for k, v in m.items() if k != "loss_curve"}
    m["train_rows"] = {"scripted": len(zs), "rollouts": int(n - len(zs))}
    m["rollouts_sha256"] = ro_sha
    model.eval()
    # metrics on world q through the model's own predicted frame, as it is used
    m["val"] = {name: outcome_metrics(model, sub, zv, _t(sub.q, dev)) for name, sub, zv in held}
    hdir = data_dir / f"{ROLLOUTS_DIR}_heldout"
    if (hdir / "manifest.json").exists():
        rh, zh, _, _ = _rollout_rows(out, hdir, cfg, dev)
        m["heldout_assets"] = outcome_metrics(model, rh, zh, _t(rh.q, dev))
    if frame_m is not None:
        m["frame_head"] = frame_m
    model.save_pretrained(out / "outcome", extra={"metrics": m})
    return m


def _subset(ro: RolloutData, rows: np.ndarray) -> RolloutData:
    """The rollouts under a row mask (episode arrays kept whole, so indices stay valid)."""
    return dataclasses.replace(
        ro,
        episode=ro.episode[rows],
        mode=ro.mode[rows],
        goal=ro.goal[rows],
        q=ro.q[rows],
        final_angle=ro.final_angle[rows],
    )


# --- orchestration ---------------------------------------------------------------------------


def train(
    stage: str, data_dir: str | Path, out: str | Path, cfg: TrainConfig | None = None
) -> dict:
    """Run one stage (or "all") and refresh the manifest; returns the stages' metrics."""
    cfg = cfg or TrainConfig()
    torch.set_num_threads(cfg.threads)
    data_dir, out = Path(data_dir), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    # resume state and caches belong to one training set: a finished run's state would
    # otherwise stand in for training on other data in the same work dir (0 steps trained)
    data_sha = data_manifest_sha256(data_dir, "train")
    cfg = dataclasses.replace(cfg, work_dir=str(work(out, cfg) / f"data-{data_sha[:12]}"))
    stages = STAGES if stage == "all" else (stage,)
    if any(s not in STAGES + EXTRA_STAGES for s in stages):
        raise ValueError(
            f"unknown stage {stage!r}; expected one of {STAGES + EXTRA_STAGES + ('all',)}"
        )
    has_val = (data_dir / "heldout").exists()
    results: dict[str, Any] = {}
    timings: dict[str, float] = {}
    data = load_trajectories(data_dir, "train")
    dims = _dims(cfg, data)
    for s in stages:
        t0 = time.time()
        if s == "encoder":
            val = load_trajectories(data_dir, "heldout") if has_val else None
            results[s] = train_encoder(data, out, cfg, val)
        elif s in ("angle", "calibrate"):  # read clouds, not latents
            val = load_trajectories(data_dir, "heldout") if has_val else None
            fn = train_angle_estimator if s == "angle" else refit_angle_calibration
            results[s] = fn(data, out, cfg, val)
        else:
            data, z = load_latents(out, data_dir, "train", cfg)
            if s == "diffpush":
                results[s] = train_diffpush(data, z, out, cfg)
            elif s == "classifiers":
                val = load_latents(out, data_dir, "heldout", cfg) if has_val else None
                results[s] = train_classifiers(data, z, out, cfg, val)
            elif s == "collision":
                results[s] = train_collision(data_dir, out, cfg, dims, (data, z))
            elif s == "baselines":
                results[s] = train_baselines(data, z, out, cfg)
            elif s == "ebm":
                results[s] = train_baselines(data, z, out, cfg, names=("ebm",))
            elif s == "frames":
                results[s] = refit_frame_heads(data, z, data_dir, out, cfg, dims)
            elif s == "outcome":
                results[s] = train_outcome(data, z, data_dir, out, cfg)

        timings[s] = round(time.time() - t0, 1)
        write_manifest(out, dims, data_sha)
    log = out / "train_log.json"
    prev = json.loads(log.read_text()) if log.exists() else []
    prev.append(
        {
            "stage": stage,
            # per run, since stages of one checkpoint may be trained on different datasets
            "data_manifest_sha256": data_sha,
            "config": dataclasses.asdict(cfg),
            "timings_s": timings,
            "time": time.time(),
        }
    )
    log.write_text(json.dumps(prev, indent=2))
    results["timings_s"] = timings
    return results


def config_hash(cfg: TrainConfig) -> str:
    return hashlib.sha256(json.dumps(dataclasses.asdict(cfg), sort_keys=True).encode()).hexdigest()[
        :12
    ]
