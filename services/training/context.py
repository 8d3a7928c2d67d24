"""What a training stage runs against: the dataset, the checkpoint directory, resume state
and the frozen encoder's latents.

Resume state and caches live in a work directory kept out of the checkpoint directory (which
gets committed); latents are cached there keyed by the data and the encoder's sha256, so a
retrained encoder never reads stale latents and every stage after the encoder reuses them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm

from services.models.checkpoint import sha256_file
from services.models.encoder import PointNet2Encoder
from services.training import distributed
from services.training.config import RunConfig
from services.training.data import TrajectoryData, data_manifest_sha256, load_trajectories
from services.training.loop import fit, pick_device, to_tensor
from shared_schemas import ModelDims


def work_root(out: Path, cfg: RunConfig) -> Path:
    """Resume state and caches: kept out of the checkpoint directory that gets committed."""
    return Path(cfg.work_dir) if cfg.work_dir else out / "_work"


@torch.no_grad()
def encode_clouds(
    enc: PointNet2Encoder, clouds: np.ndarray, batch: int = 128, progress: bool = False
) -> np.ndarray:
    """Latents [..., d_z] of clouds [..., N, 3], encoded in batches on the encoder's device."""
    dev = next(enc.parameters()).device
    flat = clouds.reshape(-1, *clouds.shape[-2:])
    outs = []
    for i in tqdm(range(0, len(flat), batch), desc="encode", disable=not progress):
        outs.append(enc(to_tensor(flat[i : i + batch], dev)).cpu().numpy())
    z = np.concatenate(outs) if outs else np.zeros((0, enc.cfg.d_z), np.float32)
    return z.reshape(*clouds.shape[:-2], enc.cfg.d_z).astype(np.float32)


@dataclass
class StageContext:
    """One training run: `data` is the training split, `cfg` the run-wide settings the
    resume state and caches follow (each stage also gets its own typed config)."""

    data_dir: Path
    out: Path
    cfg: RunConfig
    data: TrajectoryData

    @cached_property
    def dims(self) -> ModelDims:
        return ModelDims(
            d_z=self.cfg.d_z,
            horizon=int(self.data.q.shape[1]),
            d_q=int(self.data.q.shape[2]),
            n_points=int(self.data.clouds.shape[2]),
        )

    @property
    def work(self) -> Path:
        return work_root(self.out, self.cfg)

    @property
    def has_heldout(self) -> bool:
        return (self.data_dir / "heldout").exists()

    def heldout(self) -> TrajectoryData | None:
        """The held-out split, when the dataset has one (stages then report on it)."""
        return load_trajectories(self.data_dir, "heldout") if self.has_heldout else None

    def fit(
        self,
        name: str,
        model: nn.Module,
        loss_fn: Callable[[torch.Generator], Tensor],
        steps: int,
        state_key: str = "",
        **kw: Any,
    ) -> dict:
        """`fit` with a stage's plumbing: resume state under the work dir, progress label and
        wall-clock cap (cfg.time_budgets_s) all named `name` (progress on rank 0 only under
        torchrun); `kw` goes to `fit`. `state_key`
        names inputs beyond the training data (the work dir's key) that the state belongs to."""
        return fit(
            model,
            loss_fn,
            steps,
            state_dir=self.work / "state" / (f"{name}-{state_key}" if state_key else name),
            desc=name,
            time_budget_s=self.cfg.time_budgets_s.get(name),
            progress=self.cfg.progress,
            **kw,
        )

    def latents(self, split: str = "train") -> tuple[TrajectoryData, np.ndarray]:
        """A split and its frozen-encoder latents, cached in the work dir keyed by the
        encoder and data sha256."""
        data = load_trajectories(self.data_dir, split)
        key = f"latents_{split}_{data_manifest_sha256(self.data_dir, split)[:12]}"
        return data, self.cached_latents(key, data.clouds)

    def cached_latents(self, key: str, clouds: np.ndarray) -> np.ndarray:
        """The checkpoint encoder's latents of `clouds`, cached in the work dir under `key`
        and the encoder's sha256 (a retrained encoder never reads stale latents)."""
        enc_sha = sha256_file(self.out / "encoder" / "model.safetensors")
        cache = self.work / "cache" / f"{key}_{enc_sha[:12]}.npz"
        # under torchrun rank 0 encodes and writes, the others wait and read: rank 0 decides
        # whether the cache is there, or a rank seeing the new file would skip the barrier
        if not distributed.agree(float(cache.exists())):
            if distributed.is_main():
                enc = PointNet2Encoder.from_pretrained(self.out / "encoder", pick_device())
                z = encode_clouds(enc, clouds, progress=self.cfg.progress)
                cache.parent.mkdir(parents=True, exist_ok=True)
                tmp = cache.with_suffix(".tmp.npz")
                np.savez(tmp, z=z)
                tmp.replace(cache)
            distributed.barrier()
        with np.load(cache) as f:
            return f["z"]
