"""Inference backends of the networks (docs/decisions/0017-dense-horizon-sampler.md).

``reference`` runs the modules as they are defined; ``fast`` (the default) runs the same
function in fewer, larger kernels: the temporal U-Net's convolutions as dense matmuls over the
horizon, the encoder's point subsets as one batch, the outcome ensemble as one batched matmul
per layer. Training always takes the modules: the fast forms are built without autograd.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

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


class WeightCache:
    """A form derived from a module's weights (the fast backend's dense maps, stacked
    ensembles), rebuilt when they change: a parameter modified in place (optimizer step,
    load_state_dict: its version counter moves) or moved (`.to`: its storage moves). The check
    reads version counters only: the parameters' other properties cost ~1 ms per call on a
    network of 150 tensors, a sixth of a denoising step."""

    def __init__(self) -> None:
        self._params: list[nn.Parameter] | None = None
        self._key: tuple | None = None
        self._value: Any = None

    def get(self, module: nn.Module, extra: tuple, build: Callable[[], Any]) -> Any:
        """The cached form for `extra` (e.g. the input's shape and device), else `build()`."""
        params = self._params
        if params is None:
            params = self._params = list(module.parameters())
        key = (
            *extra,
            sum(p._version for p in params),
            params[0].data_ptr() if params else 0,
            params[-1].data_ptr() if params else 0,
        )
        if key != self._key:
            with torch.no_grad():
                self._value = build()
            self._key = key
        return self._value
