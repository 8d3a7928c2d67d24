"""Discriminative baseline: (z_1, z_T) -> q_1..q_{T-1} by an MLP (deterministic)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from services.models.checkpoint import PretrainedMixin
from services.models.door_frame import Frame, frame_head_for, from_door


@dataclass
class RegressionConfig:
    """Defaults: the shipped baseline (checkpoints/microwave/regression)."""

    d_z: int = 256
    d_q: int = 3
    horizon: int = 8
    hidden: int = 512
    # "door": regress q in the door frame predicted from z (as DiffPush does; same data, same
    # representation, so Table I compares the methods, not the frames)
    q_frame: str = "door"
    frame_hidden: int = 256
    frame_uncertainty: bool = True  # door-frame head predicts its variance (see door_frame.py)

    # what a missing field of a config.json without config_format (format 1) means: the
    # defaults these fields had before they were made the shipped model's (checkpoint.py)
    FORMAT1_DEFAULTS: ClassVar[dict[str, Any]] = dict(q_frame="world", frame_uncertainty=False)


class RegressionModel(nn.Module, PretrainedMixin):
    config_class = RegressionConfig
    kind = "regression"

    def __init__(self, cfg: RegressionConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or RegressionConfig()
        self.register_buffer("z_mean", torch.zeros(cfg.d_z))
        self.register_buffer("z_std", torch.ones(cfg.d_z))
        self.register_buffer("q_mean", torch.zeros(cfg.d_q))
        self.register_buffer("q_std", torch.ones(cfg.d_q))
        h = cfg.hidden
        self.net = nn.Sequential(
            nn.Linear(2 * cfg.d_z, h),
            nn.ReLU(),
            nn.Linear(h, h),
            nn.ReLU(),
            nn.Linear(h, h),
            nn.ReLU(),
            nn.Linear(h, (cfg.horizon - 1) * cfg.d_q),
        )
        self.frame_head = frame_head_for(
            cfg.q_frame, "q_frame", cfg.d_z, cfg.frame_hidden, cfg.frame_uncertainty
        )

    def predict_frame(self, z1: Tensor, zT: Tensor) -> Frame:
        assert self.frame_head is not None
        return self.frame_head.combine(z1, zT)

    def forward_norm(self, z1: Tensor, zT: Tensor) -> Tensor:
        x = torch.cat([(z1 - self.z_mean) / self.z_std, (zT - self.z_mean) / self.z_std], -1)
        return self.net(x).view(-1, self.cfg.horizon - 1, self.cfg.d_q)

    def forward(self, z1: Tensor, zT: Tensor) -> Tensor:
        """-> q_1..q_{T-1} [B, T-1, d_q] in data units (world frame)."""
        q = self.forward_norm(z1, zT) * self.q_std + self.q_mean
        if self.frame_head is not None:
            q = from_door(q, self.predict_frame(z1, zT))
        return q

    def loss(self, z1: Tensor, zT: Tensor, q: Tensor) -> Tensor:
        """q in the model's q_frame (door coordinates when q_frame is "door")."""
        target = (q[:, : self.cfg.horizon - 1] - self.q_mean) / self.q_std
        return ((self.forward_norm(z1, zT) - target) ** 2).mean()
