"""experiments/closed_loop_load.py: the benchmarks' closed-loop driver."""

from __future__ import annotations

import time

from experiments.closed_loop_load import closed_loop, percentiles_ms
from shared_schemas.client import SamplerError
from shared_schemas.errors import ErrorCode


def test_every_client_sends_back_to_back_and_failures_are_counted() -> None:
    seen: list[tuple[int, int]] = []

    def request(i: int, c: str, k: int) -> None:
        seen.append((i, k))
        time.sleep(0.01)
        if c == "b" and k % 2:
            raise SamplerError(ErrorCode.OVERLOADED, "busy")

    run = closed_loop(["a", "b"], 0.2, request)
    per = {i: sorted(k for j, k in seen if j == i) for i in (0, 1)}
    for ks in per.values():
        assert ks == list(range(len(ks))) and len(ks) >= 5  # each client's k counts up
    assert len(run.errors) == len(per[1]) // 2
    assert len(run.latencies_s) + len(run.errors) == len(seen)
    assert run.seconds >= 0.2 and run.throughput_rps == len(run.latencies_s) / run.seconds


def test_percentiles_in_milliseconds() -> None:
    assert percentiles_ms([0.001, 0.003], (50, 100)) == {"p50_ms": 2.0, "p100_ms": 3.0}
    assert all(v != v for v in percentiles_ms([], (50,)).values())  # NaN without latencies
