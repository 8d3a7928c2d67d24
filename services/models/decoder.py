"""Folding decoder: latent z + random 2-D seeds -> points on the complete surface.

Trained with the encoder (Chamfer loss against the object's complete cloud at that state), so z
describes the whole object state, not the visible part. ``num_points`` is free at inference:
each point is the image of one seed drawn from the row's generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from services.models.checkpoint import PretrainedMixin


@dataclass
class DecoderConfig:
    d_z: int = 256
    hidden: int = 128
    seed_dim: int = 2


class FoldingDecoder(nn.Module, PretrainedMixin):
    config_class = DecoderConfig
    kind = "decoder"

    def __init__(self, cfg: DecoderConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or DecoderConfig()
        self.register_buffer("center", torch.zeros(3))
        self.register_buffer("scale", torch.ones(()))
        h = cfg.hidden
        self.fold1 = nn.Sequential(
            nn.Linear(cfg.d_z + cfg.seed_dim, h),
            nn.ReLU(),
            nn.Linear(h, h),
            nn.ReLU(),
            nn.Linear(h, 3),
        )
        self.fold2 = nn.Sequential(
            nn.Linear(cfg.d_z + 3, h),
            nn.ReLU(),
            nn.Linear(h, h),
            nn.ReLU(),
            nn.Linear(h, 3),
        )

    def seeds(self, b: int, k: int, generators: list[torch.Generator] | None, device) -> Tensor:
        if generators is None:
            return torch.rand(b, k, self.cfg.seed_dim, device=device)
        if len(generators) != b:
            raise ValueError(f"need one generator per row: {b} rows, {len(generators)} generators")
        rows = [torch.rand(k, self.cfg.seed_dim, generator=g) for g in generators]
        return torch.stack(rows).to(device)

    def forward(self, z: Tensor, seeds: Tensor) -> Tensor:
        """z [B, d_z], seeds [B, K, seed_dim] -> normalised points [B, K, 3]."""
        p = self._fold(self.fold1, z, seeds)
        return p + self._fold(self.fold2, z, p)

    def _fold(self, net: nn.Sequential, z: Tensor, x: Tensor) -> Tensor:
        """net(cat([z repeated per point, x])) without repeating z: the first layer's z part
        is computed once per row (the same weights and result; ~3x fewer decoder FLOPs, the
        bulk of an encoder training step)."""
        first = net[0]
        d = self.cfg.d_z
        h = F.linear(x, first.weight[:, d:]) + F.linear(z, first.weight[:, :d], first.bias)[:, None]
        return net[1:](h)

    def decode(
        self, z: Tensor, num_points: int, generators: list[torch.Generator] | None = None
    ) -> Tensor:
        """World-frame points [B, num_points, 3]."""
        s = self.seeds(z.shape[0], num_points, generators, z.device)
        return self.forward(z, s) * self.scale + self.center


def chamfer(a: Tensor, b: Tensor) -> Tensor:
    """Symmetric mean squared Chamfer distance per row, a [B, n, 3], b [B, m, 3] -> [B]."""
    d = torch.cdist(a, b) ** 2
    return d.min(dim=2).values.mean(dim=1) + d.min(dim=1).values.mean(dim=1)
