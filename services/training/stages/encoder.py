"""Stage `encoder`: the PointNet++ encoder and its folding decoder, trained as an autoencoder
from partial to full clouds, with the door angle and hinge frame as auxiliary targets."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from services.models.decoder import FoldingDecoder, chamfer
from services.models.door_frame import frame_errors
from services.models.encoder import PointNet2Encoder
from services.training.config import EncoderStageConfig
from services.training.context import StageContext, encode_clouds
from services.training.data import TrajectoryData
from services.training.distributed import LossTerms, batch_rows, row_mean
from services.training.loop import pick_device, to_tensor


def random_points(points: Tensor, k: int, g: torch.Generator) -> Tensor:
    """k points of each cloud [B, N, 3], drawn uniformly without replacement from `g` (CPU
    generator, so a seeded run draws the same subsets on any device)."""
    b, n, _ = points.shape
    sub = torch.rand(b, n, generator=g).argsort(1)[:, :k].to(points.device)
    return torch.gather(points, 1, sub.unsqueeze(-1).expand(-1, -1, 3))


def run(ctx: StageContext, cfg: EncoderStageConfig) -> dict:
    data, val = ctx.data, ctx.heldout()
    dev = pick_device()
    cfgs = cfg.configs(ctx.dims)
    torch.manual_seed(cfg.seed)
    enc_cfg = dataclasses.replace(cfgs["encoder"], mirror_plane_x=cfg.mirror_plane_x)
    enc = PointNet2Encoder(enc_cfg).to(dev)
    dec = FoldingDecoder(cfgs["decoder"]).to(dev)
    clouds = to_tensor(data.clouds.reshape(-1, *data.clouds.shape[2:]), dev)
    full = to_tensor(data.full_clouds.reshape(-1, *data.full_clouds.shape[2:]), dev)
    angles = to_tensor(data.angles.reshape(-1), dev)
    use_frame = enc.frame_head is not None and cfg.aux_frame_weight > 0 and data.has_frames
    if use_frame:
        T = data.angles.shape[1]
        f_origin = to_tensor(np.repeat(data.hinge_origin, T, axis=0), dev)  # type: ignore[arg-type]
        f_basis = to_tensor(np.repeat(data.hinge_basis, T, axis=0), dev)  # type: ignore[arg-type]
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

    def loss_fn(g: torch.Generator) -> Tensor | LossTerms:
        idx = torch.randint(0, n, (cfg.encoder_batch,), generator=g).to(dev)
        # random subset of the partial cloud (augmentation), then the encoder's own FPS
        x = random_points(clouds[idx], n_in, g)
        target = enc.normalize(random_points(full[idx], k_out, g))
        seeds = torch.rand(cfg.encoder_batch, k_out, dec.cfg.seed_dim, generator=g).to(dev)
        # every term is a mean over rows: under torchrun a rank encodes its block of the
        # global batch, drawn as one process draws it (services/training/distributed.py)
        r = batch_rows(cfg.encoder_batch)
        idx, x, target, seeds = idx[r], x[r], target[r], seeds[r]
        z = enc(x, resample=False)
        loss = chamfer(dec(z, seeds), target).mean()
        if enc.angle_head is not None and cfg.aux_angle_weight > 0:
            a = enc.angle_head(z).squeeze(-1)
            loss = loss + cfg.aux_angle_weight * ((a - angles[idx]) ** 2).mean()
        if use_frame:
            fl = enc.frame_head.loss(z, f_origin[idx], f_basis[idx])  # type: ignore[union-attr]
            loss = loss + cfg.aux_frame_weight * fl
        return row_mean(loss, len(idx))

    m = ctx.fit("encoder", ae, loss_fn, cfg.encoder_steps, lr=cfg.encoder_lr, seed=cfg.seed)
    m["aux_angle_weight"] = cfg.aux_angle_weight
    m["aux_frame_weight"] = cfg.aux_frame_weight if use_frame else 0.0
    if val is not None:
        m["val"] = evaluate_encoder(enc, dec, val, k_out)
    enc.save_pretrained(ctx.out / "encoder", extra={"metrics": m})
    dec.save_pretrained(
        ctx.out / "decoder", extra={"metrics": {"chamfer_val": m.get("val", {}).get("chamfer")}}
    )
    return m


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
    z = to_tensor(encode_clouds(enc, clouds), dev)
    seeds = torch.rand(
        len(pick), k, dec.cfg.seed_dim, generator=torch.Generator().manual_seed(0)
    ).to(dev)
    pred = dec(z, seeds) * dec.scale + dec.center
    ks = rng.choice(full.shape[1], size=min(k, full.shape[1]), replace=False)
    cd = chamfer(pred, to_tensor(full[:, ks], dev))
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
            to_tensor(val.hinge_origin[traj], dev),  # type: ignore[index]
            to_tensor(val.hinge_basis[traj], dev),  # type: ignore[index]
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
        za, zb = enc(to_tensor(np.stack([c[perm[:half]], c[perm[half:]]]), dev))
        same.append(float((za - zb).norm()))
        da = abs(val.angles[m, t + 1] - val.angles[m, t])
        if 0.05 <= da <= 0.15:
            z1, z2 = enc(to_tensor(np.stack([val.clouds[m, t], val.clouds[m, t + 1]]), dev))
            diff.append(float((z1 - z2).norm()))
    return {
        "latent_dist_same_state_two_subsets": float(np.mean(same)),
        "latent_dist_angle_0.05_to_0.15rad": float(np.mean(diff)) if diff else None,
        "n_angle_pairs": len(diff),
    }
