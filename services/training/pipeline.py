"""`train(stage, ...)`: run one stage of the registry, or `all` of them in dependency order.

Every stage writes its component directory under ``out`` (safetensors + config.json whose
``extra`` holds the stage's metrics) and the manifest is refreshed after each one, so a
partially trained directory is still inspectable and every stage can be re-run alone. Each
run appends its stage, data, config and timings to ``out/train_log.json``.

Under torchrun (services/training/distributed.py) every rank runs the stages, rank 0 alone
writes the manifest and the log, and the ranks meet after each stage, so that a stage
reads the components an earlier one wrote.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import torch

from services.training import distributed
from services.training.config import RunConfig, TrainConfig
from services.training.context import StageContext, work_root
from services.training.data import data_manifest_sha256, load_trajectories
from services.training.manifest import write_manifest
from services.training.stages import select


def train(
    stage: str, data_dir: str | Path, out: str | Path, cfg: RunConfig | None = None
) -> dict[str, Any]:
    """Run one stage (or "all") and refresh the manifest; returns the stages' metrics and
    their wall-clock times (`timings_s`). `cfg` must hold each stage's settings: a
    `TrainConfig` holds every stage's."""
    cfg = cfg or TrainConfig()
    torch.set_num_threads(cfg.threads)
    data_dir, out = Path(data_dir), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    # resume state and caches belong to one training set: a finished run's state would
    # otherwise stand in for training on other data in the same work dir (0 steps trained)
    data_sha = data_manifest_sha256(data_dir, "train")
    cfg = dataclasses.replace(cfg, work_dir=str(work_root(out, cfg) / f"data-{data_sha[:12]}"))
    stages = select(stage)
    for s in stages:
        if not isinstance(cfg, s.config):
            raise TypeError(f"stage {s.name!r} needs a {s.config.__name__}, not {type(cfg)}")
    ctx = StageContext(data_dir, out, cfg, load_trajectories(data_dir, "train"))
    results: dict[str, Any] = {}
    timings: dict[str, float] = {}
    for s in stages:
        t0 = time.time()
        results[s.name] = s.run(ctx, cfg)
        timings[s.name] = round(time.time() - t0, 1)
        if distributed.is_main():
            write_manifest(out, ctx.dims, data_sha)
        distributed.barrier()
    results["timings_s"] = timings
    if not distributed.is_main():
        return results
    log = out / "train_log.json"
    prev = json.loads(log.read_text()) if log.exists() else []
    prev.append(
        {
            "stage": stage,
            # per run, since stages of one checkpoint may be trained on different datasets
            "data_manifest_sha256": data_sha,
            "config": dataclasses.asdict(cfg),
            "timings_s": timings,
            "world_size": distributed.info().world_size,
            "time": time.time(),
        }
    )
    log.write_text(json.dumps(prev, indent=2))
    return results
