"""Stage `ebm`: the EBM baseline retrained alone (`baselines` trains it with the regression),
e.g. after changing its steps or batch without touching the regression."""

from __future__ import annotations

from services.training.config import BaselineStageConfig
from services.training.context import StageContext
from services.training.stages.baselines import train_baselines


def run(ctx: StageContext, cfg: BaselineStageConfig) -> dict:
    data, z = ctx.latents()
    return train_baselines(ctx, cfg, data, z, names=("ebm",))
