"""Door-frame heads on frozen latents, and waypoints in the labelled door frame.

DiffPush, the regression baseline, the collision model and the outcome model each carry a
door-frame head (z -> hinge frame) and learn q in that frame; the heads all learn from the
same per-trajectory hinge labels of dataset format v2.
"""

from __future__ import annotations

import torch
from torch import Tensor

from services.models.door_frame import (
    DoorFrameHead,
    frame_errors,
    frame_features,
    orthonormal_frame,
    to_door,
)
from services.training.config import FrameHeadConfig
from services.training.context import StageContext
from services.training.data import TrajectoryData
from services.training.loop import to_tensor, without_loss_curve


def label_frame(data: TrajectoryData, dev: torch.device) -> tuple[Tensor, Tensor]:
    """Each trajectory's labelled door frame (origin, orthonormal basis)."""
    if not data.has_frames:
        raise ValueError(
            "q_frame='door' needs the hinge labels of dataset format v2 (hinge_origin, "
            "hinge_basis); re-run `dimsam collect` or train with q_frame='world'"
        )
    o = to_tensor(data.hinge_origin, dev)  # type: ignore[arg-type]
    b = to_tensor(data.hinge_basis, dev)  # type: ignore[arg-type]
    return orthonormal_frame(frame_features(o, b))


def door_coordinates(data: TrajectoryData, q: Tensor) -> Tensor:
    """World waypoints [M, T, 3] -> coordinates in each trajectory's labelled door frame."""
    return to_door(q, label_frame(data, q.device))


def fit_frame_head(
    ctx: StageContext,
    cfg: FrameHeadConfig,
    name: str,
    head: DoorFrameHead,
    data: TrajectoryData,
    Z: Tensor,
) -> dict:
    """Train a door-frame head on frozen latents of every step (one label per trajectory);
    reports its errors on the last 10 % of trajectories, which it does not train on."""
    dev = Z.device
    o, b = label_frame(data, dev)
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

    m = ctx.fit(name, head, loss_fn, cfg.frame_steps, lr=1e-3, seed=cfg.seed + 5, weight_decay=1e-4)
    if n_val:
        with torch.no_grad():
            zv = Z[n_tr:].reshape(-1, Z.shape[-1])
            m["val"] = frame_errors(
                head(zv), o[n_tr:].repeat_interleave(T, 0), b[n_tr:].repeat_interleave(T, 0)
            )
            m["val"]["n_trajectories"] = n_val
    return without_loss_curve(m)
