"""Stage `diffpush`: the push-trajectory diffusion model on frozen latents, q learnt in the
door frame its own frame head predicts."""

from __future__ import annotations

import torch

from services.models.diffpush import DiffPush
from services.training.config import DiffPushStageConfig
from services.training.context import StageContext
from services.training.distributed import LossTerms, batch_rows
from services.training.frame_heads import door_coordinates, fit_frame_head
from services.training.loop import pick_device, to_tensor


def run(ctx: StageContext, cfg: DiffPushStageConfig) -> dict:
    data, z = ctx.latents()
    dev = pick_device()
    torch.manual_seed(cfg.seed + 1)
    model = DiffPush(cfg.configs(ctx.dims)["diffpush"]).to(dev)
    Z, Q = to_tensor(z, dev), to_tensor(data.q, dev)
    frame_m = None
    if model.frame_head is not None:
        frame_m = fit_frame_head(ctx, cfg, "diffpush_frame", model.frame_head, data, Z)
        Q = door_coordinates(data, Q)
    model.set_normalizer(Z, Q)
    n = Z.shape[0]

    def loss_fn(g: torch.Generator) -> LossTerms:
        # the global batch (the same on every rank), of which this rank trains its rows
        idx = torch.randint(0, n, (cfg.diffpush_batch,), generator=g).to(dev)
        rows = batch_rows(cfg.diffpush_batch)
        return LossTerms(*model.loss_terms(Z[idx], Q[idx], generator=g, rows=rows))

    m = ctx.fit(
        "diffpush",
        model,
        loss_fn,
        cfg.diffpush_steps,
        lr=cfg.diffpush_lr,
        seed=cfg.seed + 1,
        ema_decay=cfg.diffpush_ema or None,
    )
    m["parameters"] = model.num_parameters()
    if frame_m is not None:
        m["frame_head"] = frame_m
    model.save_pretrained(ctx.out / "diffpush", extra={"metrics": m})
    return m
