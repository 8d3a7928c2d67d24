"""The training entry points, importable from one place: `train`, its `TrainConfig`, and
the helpers the benchmarks reuse (latents of clouds, AUROC).

The stages themselves live in `services.training.stages` (one module each, declared in its
registry) and the orchestration in `services.training.pipeline`.
"""

from __future__ import annotations

from services.training.config import TrainConfig, config_hash
from services.training.context import encode_clouds
from services.training.pipeline import train
from services.training.stages.collision import auroc

__all__ = ["TrainConfig", "auroc", "config_hash", "encode_clouds", "train"]
