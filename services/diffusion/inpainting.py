"""Inpainting conditioning: known entries of x are overwritten with their values at every step."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class Inpainting:
    mask: Tensor  # bool [B, T, C], True where the value is given
    values: Tensor  # [B, T, C]; only entries under mask are read

    def apply(self, x: Tensor) -> Tensor:
        return torch.where(self.mask, self.values.to(x.dtype), x)

    @staticmethod
    def none_like(x: Tensor) -> Inpainting:
        return Inpainting(torch.zeros_like(x, dtype=torch.bool), torch.zeros_like(x))


def apply(inpaint: Inpainting | None, x: Tensor) -> Tensor:
    return x if inpaint is None else inpaint.apply(x)
