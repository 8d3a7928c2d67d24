"""Discriminative baseline: (z_1, z_T) -> q_1..q_{T-1} by an MLP (deterministic)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from services.models.checkpoint import PretrainedMixin


@dataclass
class RegressionConfig:
    d_z: int = 256
    d_q: int = 3
    horizon: int = 8
    hidden: int = 512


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

    def forward_norm(self, z1: Tensor, zT: Tensor) -> Tensor:
        x = torch.cat([(z1 - self.z_mean) / self.z_std, (zT - self.z_mean) / self.z_std], -1)
        return self.net(x).view(-1, self.cfg.horizon - 1, self.cfg.d_q)

    def forward(self, z1: Tensor, zT: Tensor) -> Tensor:
        """-> q_1..q_{T-1} [B, T-1, d_q] in data units."""
        return self.forward_norm(z1, zT) * self.q_std + self.q_mean

    def loss(self, z1: Tensor, zT: Tensor, q: Tensor) -> Tensor:
        target = (q[:, : self.cfg.horizon - 1] - self.q_mean) / self.q_std
        return ((self.forward_norm(z1, zT) - target) ** 2).mean()
