"""Closed-loop load for the service benchmarks: every client sends its next request as soon
as the last one is answered, all starting together, for a fixed time."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared_schemas.client import SamplerError


@dataclass
class LoadRun:
    latencies_s: list[float]  # every answered request's
    errors: list[str]  # every failed request's message
    seconds: float  # from the common start until the last client stopped

    @property
    def throughput_rps(self) -> float:
        return len(self.latencies_s) / self.seconds


def closed_loop(
    clients: Sequence[Any],
    duration_s: float,
    request: Callable[[int, Any, int], object],
    join_s: float = 600.0,
) -> LoadRun:
    """Each client i calls `request(i, client, k)` (its k-th request) back to back until
    `duration_s` after the common start; a SamplerError counts as a failed request."""
    n = len(clients)
    lat: list[list[float]] = [[] for _ in range(n)]
    errors: list[str] = []
    start = threading.Barrier(n + 1)
    stop_at = [0.0]

    def worker(i: int) -> None:
        c = clients[i]
        start.wait()
        k = 0
        while time.monotonic() < stop_at[0]:
            t0 = time.perf_counter()
            try:
                request(i, c, k)
                lat[i].append(time.perf_counter() - t0)
            except SamplerError as exc:
                errors.append(str(exc))
            k += 1

    threads = [threading.Thread(target=worker, args=(i,), daemon=True) for i in range(n)]
    for t in threads:
        t.start()
    stop_at[0] = time.monotonic() + duration_s
    t0 = time.monotonic()
    start.wait()
    for t in threads:
        t.join(join_s)
    return LoadRun([x for per in lat for x in per], errors, time.monotonic() - t0)


def percentiles_ms(lat: Sequence[float], ps: Sequence[int]) -> dict[str, float]:
    """{"p50_ms": ...} for each percentile p in `ps` of latencies `lat` (s); NaN when none."""
    if not len(lat):
        return {f"p{p}_ms": float("nan") for p in ps}
    a = np.asarray(lat) * 1e3
    return {f"p{p}_ms": float(np.percentile(a, p)) for p in ps}
