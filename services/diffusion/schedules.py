"""Beta schedules and the quantities the samplers derive from them."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import torch
from torch import Tensor


def cosine_betas(n: int, s: float = 0.008) -> Tensor:
    """Nichol & Dhariwal cosine schedule (the one Diffuser uses)."""
    steps = torch.arange(n + 1, dtype=torch.float64)
    f = torch.cos(((steps / n) + s) / (1 + s) * math.pi / 2) ** 2
    abar = f / f[0]
    return (1 - abar[1:] / abar[:-1]).clamp(0, 0.999)


def linear_betas(n: int, start: float = 1e-4, end: float = 2e-2) -> Tensor:
    # scaled so the total noise matches Ho et al.'s 1000-step schedule for any n
    scale = 1000.0 / n
    return torch.linspace(start * scale, min(end * scale, 0.999), n, dtype=torch.float64)


@dataclass
class NoiseSchedule:
    betas: Tensor  # float64 [n]

    @property
    def n_steps(self) -> int:
        return int(self.betas.shape[0])

    @property
    def alphas_cumprod(self) -> Tensor:
        return torch.cumprod(1 - self.betas, dim=0)

    @cached_property
    def _abar_table(self) -> Tensor:
        # [1, abar_0, ..., abar_{n-1}]: read a few times per denoising step, built once
        return torch.cat([torch.ones(1, dtype=torch.float64), self.alphas_cumprod])

    def abar(self, t: Tensor) -> Tensor:
        """alpha-bar at integer steps t (t = -1 means 'clean', abar = 1)."""
        return self._abar_table[t.long() + 1]

    def q_sample(self, x0: Tensor, t: Tensor, noise: Tensor) -> Tensor:
        """Forward process x_t = sqrt(abar) x0 + sqrt(1 - abar) eps; t [B] long."""
        a = self.abar(t).to(x0.dtype).view(-1, *([1] * (x0.dim() - 1)))
        return a.sqrt() * x0 + (1 - a).sqrt() * noise

    def timesteps(self, steps: int | None) -> list[int]:
        """Descending sub-sequence of training steps of length ``steps`` (None: all)."""
        n = self.n_steps
        if steps is None or steps >= n:
            return list(range(n - 1, -1, -1))
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        ts = torch.linspace(n - 1, 0, steps).round().long().tolist()
        out: list[int] = []
        for t in ts:  # strictly decreasing, unique
            if not out or t < out[-1]:
                out.append(int(t))
        return out


def make_schedule(name: str, n_steps: int) -> NoiseSchedule:
    if name == "cosine":
        return NoiseSchedule(cosine_betas(n_steps))
    if name == "linear":
        return NoiseSchedule(linear_betas(n_steps))
    raise ValueError(f"unknown beta schedule {name!r} (cosine, linear)")
