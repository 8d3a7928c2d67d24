"""Stage `angle`: the door-angle estimator, a copy of the trained encoder fine-tuned on the
door angle alone (the encoder and its latents stay untouched)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from services.models.angle_estimator import DoorAngleEstimator
from services.models.checkpoint import CONFIG_NAME, sha256_file
from services.models.encoder import PointNet2Encoder
from services.training.config import AngleStageConfig
from services.training.context import StageContext, encode_clouds
from services.training.data import TrajectoryData
from services.training.loop import pick_device, to_tensor, without_loss_curve
from services.training.stages.calibrate import calibrate_angle_estimator
from services.training.stages.encoder import random_points


def run(ctx: StageContext, cfg: AngleStageConfig) -> dict:
    """Fine-tune a copy of the checkpoint's encoder on the door angle alone (L1, random point
    subsets like the encoder's training); the encoder and z are untouched."""
    data, val = ctx.data, ctx.heldout()
    dev = pick_device()
    enc_dir = ctx.out / "encoder"
    if not (enc_dir / CONFIG_NAME).exists():
        raise FileNotFoundError(f"{enc_dir}: the angle stage starts from a trained encoder")
    enc = PointNet2Encoder.from_pretrained(enc_dir, dev)
    mirror = cfg.angle_test_mirror and enc.cfg.mirror_plane_x is not None
    est = DoorAngleEstimator.from_encoder(enc, cfg.angle_test_subsets, test_mirror=mirror)
    est.train()
    clouds = to_tensor(data.clouds.reshape(-1, *data.clouds.shape[2:]), dev)
    angles = to_tensor(data.angles.reshape(-1), dev)
    n, n_in, bs = clouds.shape[0], min(clouds.shape[1], est.cfg.n_points), cfg.angle_batch

    def loss_fn(g: torch.Generator) -> Tensor:
        idx = torch.randint(0, n, (bs,), generator=g).to(dev)
        x = random_points(clouds[idx], n_in, g)
        return (est(x, resample=False) - angles[idx]).abs().mean()

    m = ctx.fit(
        "angle",
        est,
        loss_fn,
        cfg.angle_steps,
        lr=cfg.angle_lr,
        seed=cfg.seed + 11,
        weight_decay=1e-4,
    )
    m = without_loss_curve(m)
    m["encoder_sha256"] = sha256_file(enc_dir / "model.safetensors")
    est.eval()
    if cfg.angle_calibration_knots:
        est, m["calibration"] = calibrate_angle_estimator(est, data, cfg, val)
    if val is not None:
        m["val"] = angle_metrics(est, enc, val)
    est.save_pretrained(ctx.out / "angle_estimator", extra={"metrics": m})
    return m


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
    readings = {"estimator": est.read(to_tensor(clouds, dev))}
    if enc.angle_head is not None:
        z = to_tensor(encode_clouds(enc, clouds), dev)
        readings["encoder_head"] = enc.angle_head(z).squeeze(-1)
    for name, a in readings.items():
        err = np.abs(a.cpu().numpy() - truth)
        res[f"{name}_mae_rad"] = float(err.mean())
        res[f"{name}_median_ae_rad"] = float(np.median(err))
    return res
