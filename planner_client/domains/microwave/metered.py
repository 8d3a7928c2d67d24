"""A sampler client that counts what the planner asks the service for, and how long it waits."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Sequence
from typing import Any

from pydantic import BaseModel

from shared_schemas import Operation
from shared_schemas.client import M, SamplerClientBase


class MeteredClient(SamplerClientBase):
    """Wraps any sampler client (in-process, HTTP, Zenoh); `calls[op]` counts requests and
    `seconds[op]` the wall time spent waiting for them."""

    def __init__(self, inner: SamplerClientBase) -> None:
        self.inner = inner
        self.object_type = inner.object_type
        self.max_in_flight = inner.max_in_flight
        self.calls: Counter[str] = Counter()
        self.seconds: Counter[str] = Counter()

    def call(self, op: Operation, request: BaseModel | None, response: type[M]) -> M:
        t0 = time.perf_counter()
        try:
            return self.inner.call(op, request, response)
        finally:
            self.calls[op.value] += 1
            self.seconds[op.value] += time.perf_counter() - t0

    def call_many(self, op: Operation, requests: Sequence[BaseModel], response: type[M]) -> list[M]:
        t0 = time.perf_counter()
        try:
            return self.inner.call_many(op, requests, response)
        finally:
            self.calls[op.value] += len(requests)
            self.seconds[op.value] += time.perf_counter() - t0

    def summary(self) -> dict[str, Any]:
        """Requests and seconds per operation (models / health lookups left out)."""
        ops = sorted(k for k in self.calls if k not in ("models", "health"))
        return {
            "requests": sum(self.calls[k] for k in ops),
            "seconds": round(sum(self.seconds[k] for k in ops), 3),
            "by_operation": {
                k: {"requests": self.calls[k], "seconds": round(self.seconds[k], 3)} for k in ops
            },
        }
