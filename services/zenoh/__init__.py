"""Zenoh front of the sampler service.

The names load on first use (PEP 562), so ``services.zenoh.config`` imports without the
node's engine and torch behind it (`dimsam cluster up` only opens a router session)."""

from __future__ import annotations

from typing import Any

__all__ = ["ZenohNode", "zenoh_config"]


def __getattr__(name: str) -> Any:
    if name == "ZenohNode":
        from services.zenoh.node import ZenohNode

        return ZenohNode
    if name == "zenoh_config":
        from services.zenoh.config import zenoh_config

        return zenoh_config
    raise AttributeError(f"module 'services.zenoh' has no attribute {name!r}")
