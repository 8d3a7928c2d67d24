"""Stage `classifiers`: the door-state classifiers on frozen latents, with noise-aware heads
that read DiffPush's noisy x_t (what classifier guidance evaluates during sampling)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from services.models.classifiers import DoorClassifiers, door_labels
from services.models.diffpush import DiffPush
from services.training.config import ClassifierStageConfig
from services.training.context import StageContext
from services.training.loop import pick_device, to_tensor


def bce_metrics(logits: Tensor, labels: Tensor) -> dict[str, float]:
    acc = ((logits > 0).float() == labels).float().mean(0)
    return {"accuracy": float(acc.mean()), "per_class": [round(float(a), 4) for a in acc]}


def run(ctx: StageContext, cfg: ClassifierStageConfig) -> dict:
    data, z = ctx.latents()
    val = ctx.latents("heldout") if ctx.has_heldout else None
    dev = pick_device()
    torch.manual_seed(cfg.seed + 2)
    model = DoorClassifiers(cfg.configs(ctx.dims)["door_classifiers"]).to(dev)
    dp = DiffPush.from_pretrained(ctx.out / "diffpush", dev)
    Z = to_tensor(z.reshape(-1, z.shape[-1]), dev)
    Y = door_labels(to_tensor(data.angles.reshape(-1), dev), model.cfg.names)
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

    m = ctx.fit("classifiers", model, loss_fn, cfg.classifier_steps, lr=1e-3, seed=cfg.seed + 2)
    if val is not None:
        vd, vz = val
        with torch.no_grad():
            vZ = to_tensor(vz.reshape(-1, vz.shape[-1]), dev)
            vY = door_labels(to_tensor(vd.angles.reshape(-1), dev), model.cfg.names)
            m["val"] = bce_metrics(model.logits(vZ), vY)
            if model.cfg.noise_aware:
                t = torch.full((vZ.shape[0],), 50, dtype=torch.long, device=dev)
                noise = torch.randn(
                    (vZ.shape[0], dp.x_dz), generator=torch.Generator().manual_seed(0)
                )
                zt = dp.x_to_nz(dp.schedule.q_sample(dp.normalize_z(vZ), t, noise.to(dev)))
                m["val_noisy_t50"] = bce_metrics(model.noisy_logits(zt, t), vY)
    m["names"] = list(model.cfg.names)
    model.save_pretrained(ctx.out / "door_classifiers", extra={"metrics": m})
    return m
