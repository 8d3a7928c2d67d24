"""Stage `collision`: the pairwise collision model (object latent x box obstacle) on the
dataset's collision split, obstacles read in the door frame its frame head predicts."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from services.models.collision import PairwiseCollision
from services.models.encoder import PointNet2Encoder
from services.training.config import CollisionStageConfig
from services.training.context import StageContext, encode_clouds
from services.training.data import TrajectoryData, load_collision
from services.training.frame_heads import fit_frame_head
from services.training.loop import pick_device, to_tensor


def run(ctx: StageContext, cfg: CollisionStageConfig) -> dict:
    return train_collision(ctx, cfg, ctx.latents())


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


def train_collision(
    ctx: StageContext,
    cfg: CollisionStageConfig,
    traj: tuple[TrajectoryData, np.ndarray],
) -> dict:
    """`traj`: the trajectory split and its latents, whose hinge labels the door-frame head
    learns from (the collision split has none)."""
    dev = pick_device()
    torch.manual_seed(cfg.seed + 3)
    model = PairwiseCollision(cfg.configs(ctx.dims)["collision"]).to(dev)
    cd = load_collision(ctx.data_dir, "train")
    if cd is None:
        raise FileNotFoundError(f"no collision_*.npz under {ctx.data_dir / 'train'}")
    enc = PointNet2Encoder.from_pretrained(ctx.out / "encoder", dev)
    Z = to_tensor(encode_clouds(enc, cd.clouds, progress=cfg.progress), dev)
    P = to_tensor(np.concatenate([cd.obstacle_pos, cd.obstacle_yaw[:, None]], -1), dev)
    S, Y = to_tensor(cd.obstacle_size, dev), to_tensor(cd.label, dev)
    frame_m = None
    if model.frame_head is not None:
        tdata, tz = traj
        frame_m = fit_frame_head(
            ctx, cfg, "collision_frame", model.frame_head, tdata, to_tensor(tz, dev)
        )
    rng = np.random.default_rng(cfg.seed)
    perm = rng.permutation(len(cd))
    nval = max(1, len(cd) // 5)
    va, tr = to_tensor(perm[:nval], dev), to_tensor(perm[nval:], dev)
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

    m = ctx.fit(
        "collision",
        model,
        loss_fn,
        cfg.collision_steps,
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
    model.save_pretrained(ctx.out / "collision", extra={"metrics": m})
    return m
