"""Inference backends of the networks (docs/decisions/0017-dense-horizon-sampler.md).

``reference`` runs the modules as they are defined; ``fast`` (the default) runs the same
function in fewer, larger kernels: the temporal U-Net's convolutions as dense matmuls over the
horizon, the encoder's point subsets as one batch, the outcome ensemble as one batched matmul
per layer. Training always takes the modules: the fast forms are built without autograd.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import nn

Backend = Literal["reference", "fast"]
BACKENDS: tuple[Backend, ...] = ("reference", "fast")
DEFAULT_BACKEND: Backend = "fast"


def check_backend(name: str) -> Backend:
    """`name` as a Backend; ValueError on unknown names."""
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r} ({', '.join(BACKENDS)})")
    return name  # type: ignore[return-value]


def use_fast(backend: str) -> bool:
    """Whether a module on `backend` takes its fast form now (never under autograd)."""
    return backend == "fast" and not torch.is_grad_enabled()


def weights_key(module: nn.Module) -> tuple:
    """Changes whenever a parameter is modified in place (optimizer step, load_state_dict) or
    replaced (`.to`): what a cache of forms derived from the weights is keyed on."""
    return tuple((p.data_ptr(), p._version, p.dtype, p.device) for p in module.parameters())
