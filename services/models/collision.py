"""PairwiseCollision(z, obstacle pose, obstacle box) -> probability that the object in state z
intersects the box. Poses are (x, y, z, yaw) in the frame of the clouds (world frame)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from services.models.checkpoint import PretrainedMixin


@dataclass
class CollisionConfig:
    d_z: int = 256
    hidden: int = 256


class PairwiseCollision(nn.Module, PretrainedMixin):
    config_class = CollisionConfig
    kind = "collision"

    def __init__(self, cfg: CollisionConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or CollisionConfig()
        for name, n in (("z", cfg.d_z), ("pos", 3), ("size", 3)):
            self.register_buffer(f"{name}_mean", torch.zeros(n))
            self.register_buffer(f"{name}_std", torch.ones(n))
        h = cfg.hidden
        self.net = nn.Sequential(
            nn.Linear(cfg.d_z + 3 + 2 + 3, h),
            nn.ReLU(),
            nn.Linear(h, h),
            nn.ReLU(),
            nn.Linear(h, h),
            nn.ReLU(),
            nn.Linear(h, 1),
        )

    def features(self, z: Tensor, pose: Tensor, size: Tensor) -> Tensor:
        yaw = pose[:, 3:4]
        # a box is symmetric under a half turn: encode yaw with period pi
        return torch.cat(
            [
                (z - self.z_mean) / self.z_std,
                (pose[:, :3] - self.pos_mean) / self.pos_std,
                torch.sin(2 * yaw),
                torch.cos(2 * yaw),
                (size - self.size_mean) / self.size_std,
            ],
            dim=-1,
        )

    def logits(self, z: Tensor, pose: Tensor, size: Tensor) -> Tensor:
        return self.net(self.features(z, pose, size)).squeeze(-1)

    def forward(self, z: Tensor, pose: Tensor, size: Tensor) -> Tensor:
        return torch.sigmoid(self.logits(z, pose, size))
