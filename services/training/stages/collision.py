"""Stage `collision`: the pairwise collision model (object latent x box obstacle) on the
dataset's collision split, obstacles read in the door frame its frame head predicts.

The frame head learns from the trajectories' hinge labels, or, for a collision-only dataset
(`dimsam collect --collision-only`: no trajectories), from those the collision samples carry.
Reported: the labels of 20 % of the training split held back (training assets), and when the
dataset has a held-out split with collision labels, those (held-out assets); each overall and
per obstacle kind (door_sweep, around, cavity).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from services.models.collision import PairwiseCollision
from services.training.config import CollisionStageConfig
from services.training.context import StageContext
from services.training.data import (
    COLLISION_KINDS,
    CollisionData,
    TrajectoryData,
    data_manifest_sha256,
    load_collision,
)
from services.training.frame_heads import fit_frame_head
from services.training.loop import pick_device, to_tensor


def run(ctx: StageContext, cfg: CollisionStageConfig) -> dict:
    # a collision-only dataset has no trajectories: the frame head then reads the labels'
    return train_collision(ctx, cfg, ctx.latents() if len(ctx.data) else None)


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


def classification_metrics(p: np.ndarray, y: np.ndarray) -> dict:
    """Accuracy, precision and recall at P > 0.5, AUROC, count and positive rate."""
    y = np.asarray(y) > 0.5
    pred = np.asarray(p) > 0.5
    tp = int((pred & y).sum())
    return {
        "accuracy": float((pred == y).mean()) if len(y) else float("nan"),
        "auroc": auroc(p, y),
        "precision": tp / int(pred.sum()) if pred.any() else float("nan"),
        "recall": tp / int(y.sum()) if y.any() else float("nan"),
        "n": int(len(y)),
        "positive_rate": float(y.mean()) if len(y) else float("nan"),
    }


def report_by_kind(p: np.ndarray, y: np.ndarray, kind: np.ndarray) -> dict:
    """`classification_metrics` of all labels ("all") and of each obstacle kind present."""
    res = {"all": classification_metrics(p, y)}
    for i, name in enumerate(COLLISION_KINDS):
        if (kind == i).any():
            res[name] = classification_metrics(p[kind == i], y[kind == i])
    return res


@torch.no_grad()
def predict(
    model: PairwiseCollision, z: Tensor, cd: CollisionData, batch: int = 4096
) -> np.ndarray:
    """P(collision) of every label of `cd`, its clouds' latents `z` [M, d_z]."""
    dev = z.device
    P = to_tensor(np.concatenate([cd.obstacle_pos, cd.obstacle_yaw[:, None]], -1), dev)
    S = to_tensor(cd.obstacle_size, dev)
    out = [
        model(z[i : i + batch], P[i : i + batch], S[i : i + batch]) for i in range(0, len(z), batch)
    ]
    return torch.cat(out).cpu().numpy() if out else np.zeros(0, np.float32)


def collision_latents(ctx: StageContext, split: str, cd: CollisionData) -> np.ndarray:
    """The frozen encoder's latents of a split's collision clouds, cached in the work dir."""
    key = f"collision_{split}_{data_manifest_sha256(ctx.data_dir, split)[:12]}"
    return ctx.cached_latents(key, cd.clouds)


def _frame_labels(cd: CollisionData) -> TrajectoryData:
    """The collision samples as one-step "trajectories", for the frame head's hinge labels."""
    m = len(cd)
    return TrajectoryData(
        clouds=cd.clouds[:, None],
        full_clouds=np.zeros((m, 1, 0, 3), np.float32),
        angles=cd.angles[:, None],
        q=np.zeros((m, 1, 3), np.float32),
        object_pose=cd.object_pose,
        asset_index=np.zeros(m, np.int64),
        traj_seed=np.zeros(m, np.int64),
        direction=np.zeros(m, np.int64),
        hinge_origin=cd.hinge_origin,
        hinge_basis=cd.hinge_basis,
    )


def train_collision(
    ctx: StageContext,
    cfg: CollisionStageConfig,
    traj: tuple[TrajectoryData, np.ndarray] | None,
) -> dict:
    """`traj`: the trajectory split and its latents, whose hinge labels the door-frame head
    learns from; None (no trajectories) uses the hinge labels of the collision samples."""
    dev = pick_device()
    torch.manual_seed(cfg.seed + 3)
    model = PairwiseCollision(cfg.configs(ctx.dims)["collision"]).to(dev)
    cd = load_collision(ctx.data_dir, "train")
    if cd is None:
        raise FileNotFoundError(f"no collision_*.npz under {ctx.data_dir / 'train'}")
    Z = to_tensor(collision_latents(ctx, "train", cd), dev)
    P = to_tensor(np.concatenate([cd.obstacle_pos, cd.obstacle_yaw[:, None]], -1), dev)
    S, Y = to_tensor(cd.obstacle_size, dev), to_tensor(cd.label, dev)
    frame_m = None
    if model.frame_head is not None:
        if traj is not None and len(traj[0]):
            tdata, tz = traj
        elif cd.has_frames:
            tdata, tz = _frame_labels(cd), Z[:, None].cpu().numpy()
        else:
            raise ValueError(
                "the door-frame head needs hinge labels: the dataset has no trajectories and "
                "its collision samples none (collected before they recorded them)"
            )
        frame_m = fit_frame_head(
            ctx, cfg, "collision_frame", model.frame_head, tdata, to_tensor(tz, dev)
        )
        if traj is None or not len(traj[0]):
            frame_m["labels"] = "collision samples"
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
    vi = perm[:nval]
    y = cd.label[vi]
    kind = cd.kind if cd.kind is not None else np.zeros(len(cd), np.int64)
    val = classification_metrics(p, y)
    m["val"] = {k: val[k] for k in ("accuracy", "auroc", "n", "positive_rate")}
    m["val_by_kind"] = report_by_kind(p, y, kind[vi])
    hd = load_collision(ctx.data_dir, "heldout") if ctx.has_heldout else None
    if hd is not None and len(hd):
        zh = to_tensor(collision_latents(ctx, "heldout", hd), dev)
        hk = hd.kind if hd.kind is not None else np.zeros(len(hd), np.int64)
        m["heldout_assets"] = report_by_kind(predict(model, zh, hd), hd.label, hk)
    if frame_m is not None:
        m["frame_head"] = frame_m
    model.save_pretrained(ctx.out / "collision", extra={"metrics": m})
    return m
