"""Classifier guidance (Dhariwal & Nichol), applied as a score correction on epsilon.

A guidance function returns g = grad_{x_t} sum_k s_k log p_k(y | x_t, t). Since the model's
score is -eps / sqrt(1 - abar_t), guiding the score by g means
    eps' = eps - sqrt(1 - abar_t) * g,
which both the DDPM (ancestral) and the DDIM samplers then use unchanged.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

# (x_t [B, T, C], t [B] long, eps [B, T, C]) -> gradient [B, T, C]
GuidanceFn = Callable[[Tensor, Tensor, Tensor], Tensor]


def guided_eps(
    eps: Tensor, x: Tensor, t: Tensor, abar_t: Tensor, guidance: GuidanceFn | None
) -> Tensor:
    if guidance is None:
        return eps
    with torch.enable_grad():
        g = guidance(x.detach(), t, eps.detach())
    return eps - (1 - abar_t).sqrt().to(eps.dtype).view(-1, 1, 1) * g
