"""Stage `frames`: fresh door-frame heads for a trained checkpoint, built from the current
default configuration (e.g. with `frame_uncertainty`) and fitted on the same latents."""

from __future__ import annotations

import shutil
from typing import Any

import torch

from services.models.baselines import RegressionModel
from services.models.checkpoint import CONFIG_NAME
from services.models.diffpush import DiffPush
from services.models.door_frame import frame_head_for
from services.training.config import CollisionStageConfig
from services.training.context import StageContext
from services.training.frame_heads import fit_frame_head
from services.training.loop import pick_device, to_tensor
from services.training.manifest import read_extra
from services.training.stages.collision import train_collision


def run(ctx: StageContext, cfg: CollisionStageConfig) -> dict:
    """Replace the door-frame heads of DiffPush and the regression by fresh ones; the
    diffusion and regression networks are untouched (they learn q in the labelled frame).
    The collision model is retrained: its MLP reads its frame head's output."""
    data, z = ctx.latents()
    dev = pick_device()
    Z = to_tensor(z, dev)
    target = cfg.configs(ctx.dims)
    res: dict[str, Any] = {}
    # a refit starts from scratch: resume state of an earlier refit / collision run would
    # otherwise be picked up by `fit`
    for n in ("diffpush_frame_refit", "regression_frame_refit", "collision", "collision_frame"):
        shutil.rmtree(ctx.work / "state" / n, ignore_errors=True)
    for name, klass in (("diffpush", DiffPush), ("regression", RegressionModel)):
        d = ctx.out / name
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
        fm = fit_frame_head(ctx, cfg, f"{name}_frame_refit", model.frame_head, data, Z)
        extra = read_extra(d)
        extra.setdefault("metrics", {})["frame_head"] = fm
        model.save_pretrained(d, extra=extra)
        res[name] = fm
    if (ctx.out / "collision" / CONFIG_NAME).exists():
        res["collision"] = train_collision(ctx, cfg, (data, z))
    return res
