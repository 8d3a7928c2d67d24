"""Diffuser-style temporal U-Net (Janner et al. 2022) over x [B, T, C].

1-D convolutions along the horizon, residual blocks with a time (+ object type) embedding,
GroupNorm (per-sample, so batching never changes a row's output) and Mish activations.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


class SinusoidalEmbedding(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: Tensor) -> Tensor:
        half = self.dim // 2
        freq = torch.exp(-math.log(10000) * torch.arange(half, device=t.device) / max(half - 1, 1))
        a = t.float()[:, None] * freq[None]
        return torch.cat([a.sin(), a.cos()], dim=-1)


def _groups(ch: int) -> int:
    for g in (8, 4, 2):
        if ch % g == 0:
            return g
    return 1


class Conv1dBlock(nn.Module):
    def __init__(self, cin: int, cout: int, k: int) -> None:
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(cin, cout, k, padding=k // 2), nn.GroupNorm(_groups(cout), cout), nn.Mish()
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.block(x)


class ResidualTemporalBlock(nn.Module):
    def __init__(self, cin: int, cout: int, embed_dim: int, k: int = 5) -> None:
        super().__init__()
        self.b1 = Conv1dBlock(cin, cout, k)
        self.b2 = Conv1dBlock(cout, cout, k)
        self.emb = nn.Sequential(nn.Mish(), nn.Linear(embed_dim, cout))
        self.res = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: Tensor, e: Tensor) -> Tensor:
        h = self.b1(x) + self.emb(e).unsqueeze(-1)
        return self.b2(h) + self.res(x)


class TemporalUnet(nn.Module):
    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        dim: int = 64,
        dim_mults: tuple[int, ...] = (1, 2, 4),
        n_object_types: int = 1,
        kernel: int = 5,
        cond_dim: int = 0,
    ) -> None:
        super().__init__()
        dims = [in_dim, *[dim * m for m in dim_mults]]
        pairs = list(zip(dims[:-1], dims[1:], strict=True))
        ed = dim
        self.time_mlp = nn.Sequential(
            SinusoidalEmbedding(dim), nn.Linear(dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, ed)
        )
        self.obj_emb = nn.Embedding(n_object_types, ed)
        # optional global conditioning vector (e.g. the given states), added to the time embedding
        self.cond_mlp = (
            nn.Sequential(nn.Linear(cond_dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, ed))
            if cond_dim > 0
            else None
        )
        self.downs = nn.ModuleList()
        for i, (a, b) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.downs.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(a, b, ed, kernel),
                        ResidualTemporalBlock(b, b, ed, kernel),
                        nn.Conv1d(b, b, 3, 2, 1) if not last else nn.Identity(),
                    ]
                )
            )
        mid = dims[-1]
        self.mid1 = ResidualTemporalBlock(mid, mid, ed, kernel)
        self.mid2 = ResidualTemporalBlock(mid, mid, ed, kernel)
        self.ups = nn.ModuleList()
        for a, b in reversed(pairs[1:]):
            self.ups.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(b * 2, a, ed, kernel),
                        ResidualTemporalBlock(a, a, ed, kernel),
                        nn.ConvTranspose1d(a, a, 4, 2, 1),
                    ]
                )
            )
        self.final = nn.Sequential(Conv1dBlock(dim, dim, kernel), nn.Conv1d(dim, out_dim, 1))
        self.n_down = len(pairs) - 1

    def forward(self, x: Tensor, t: Tensor, obj: Tensor, cond: Tensor | None = None) -> Tensor:
        """x [B, T, in_dim], t [B], obj [B], cond [B, cond_dim] -> [B, T, out_dim]."""
        h = x.transpose(1, 2)
        e = self.time_mlp(t) + self.obj_emb(obj)
        if self.cond_mlp is not None:
            if cond is None:
                raise ValueError("this network needs a global conditioning vector")
            e = e + self.cond_mlp(cond)
        skips = []
        for r1, r2, down in self.downs:
            h = r2(r1(h, e), e)
            skips.append(h)
            h = down(h)
        h = self.mid2(self.mid1(h, e), e)
        for r1, r2, up in self.ups:
            h = torch.cat([h, skips.pop()], dim=1)
            h = r2(r1(h, e), e)
            h = up(h)
        return self.final(h).transpose(1, 2)
