"""Stage `baselines`: the paper's regression and EBM baselines on the scripted pushes (the
`ebm` stage retrains the EBM alone)."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from services.models.baselines import EnergyModel, RegressionModel
from services.training.config import BaselineStageConfig
from services.training.context import StageContext
from services.training.data import TrajectoryData
from services.training.frame_heads import door_coordinates, fit_frame_head
from services.training.loop import pick_device, to_tensor

BASELINES = {"regression": RegressionModel, "ebm": EnergyModel}


def run(ctx: StageContext, cfg: BaselineStageConfig) -> dict:
    data, z = ctx.latents()
    return train_baselines(ctx, cfg, data, z)


def train_baselines(
    ctx: StageContext,
    cfg: BaselineStageConfig,
    data: TrajectoryData,
    z: np.ndarray,
    names: tuple[str, ...] = tuple(BASELINES),
) -> dict:
    """The paper's baselines on the scripted pushes (`names`: which of them)."""
    dev = pick_device()
    cfgs = cfg.configs(ctx.dims)
    Z, Qw = to_tensor(z, dev), to_tensor(data.q, dev)
    n = Z.shape[0]
    res = {}
    for name, klass in BASELINES.items():
        if name not in names:
            continue
        torch.manual_seed(cfg.seed + 4)
        model = klass(cfgs[name]).to(dev)
        Q = Qw
        frame_m = None
        if getattr(model, "frame_head", None) is not None:
            frame_m = fit_frame_head(ctx, cfg, f"{name}_frame", model.frame_head, data, Z)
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

        m = ctx.fit(
            name,
            model,
            loss_fn,
            cfg.ebm_steps if name == "ebm" else cfg.baseline_steps,
            lr=1e-3,
            seed=cfg.seed + 4,
            weight_decay=1e-4,
        )
        if frame_m is not None:
            m["frame_head"] = frame_m
        model.save_pretrained(ctx.out / name, extra={"metrics": m})
        res[name] = m
    return res
