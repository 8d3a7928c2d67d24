"""The dynamic batcher on its own (a toy executor, no models)."""

from __future__ import annotations

import threading
import time
from concurrent.futures import CancelledError, wait

import pytest

from services.batching.batcher import DeadlineExceeded, DynamicBatcher, Overloaded


class Recorder:
    def __init__(self, delay: float = 0.0, fail_on: object = None) -> None:
        self.batches: list[list[object]] = []
        self.delay = delay
        self.fail_on = fail_on
        self.gate = threading.Event()
        self.gate.set()
        self.entered = threading.Event()  # the worker has taken a batch

    def __call__(self, key: object, items: list[object]) -> list[object]:
        self.entered.set()
        self.gate.wait(5)
        self.batches.append(list(items))
        if self.fail_on is not None and self.fail_on in items:
            raise ValueError("bad item")
        time.sleep(self.delay)
        return [(key, x) for x in items]


def test_concurrent_compatible_requests_share_a_batch() -> None:
    rec = Recorder()
    b = DynamicBatcher(rec, max_batch=64, max_delay_s=0.05, adaptive=False).start()
    try:
        futs = [b.submit("k", i) for i in range(10)]
        results = [f.result(2) for f in futs]
        assert [r for r, _ in results] == [("k", i) for i in range(10)]
        assert len(rec.batches) == 1 and results[0][1].requests == 10
    finally:
        b.stop()


def test_groups_by_key_and_respects_max_batch_rows() -> None:
    rec = Recorder()
    rec.gate.clear()  # hold the worker so everything queues up first
    b = DynamicBatcher(rec, max_batch=4, max_delay_s=0.01).start()
    try:
        futs = [b.submit("a", i, rows=2) for i in range(5)] + [b.submit("b", 9)]
        rec.gate.set()
        wait(futs, 5)
        sizes = sorted(len(x) for x in rec.batches)
        assert sizes == [1, 1, 2, 2]  # a: 2+2 rows, 2+2 rows, 2 rows; b: alone
        for batch in rec.batches:
            assert len({type(x) for x in batch}) == 1
    finally:
        b.stop()


def test_oversized_request_runs_alone() -> None:
    rec = Recorder()
    b = DynamicBatcher(rec, max_batch=4, max_delay_s=0.0).start()
    try:
        assert b.submit("k", "big", rows=100).result(2)[1].rows == 100
    finally:
        b.stop()


def test_disabled_runs_one_request_per_batch() -> None:
    rec = Recorder()
    rec.gate.clear()
    b = DynamicBatcher(rec, max_batch=64, max_delay_s=0.05, enabled=False).start()
    try:
        futs = [b.submit("k", i) for i in range(5)]
        rec.gate.set()
        wait(futs, 5)
        assert all(len(x) == 1 for x in rec.batches) and len(rec.batches) == 5
    finally:
        b.stop()


def test_full_queue_raises_overloaded_with_retry_hint() -> None:
    rec = Recorder()
    rec.gate.clear()
    b = DynamicBatcher(rec, max_batch=1, max_delay_s=0.0, max_queue=2).start()
    try:
        first = b.submit("k", 0)
        assert rec.entered.wait(5)  # the worker has taken it and blocks on the gate
        b.submit("k", 1)
        b.submit("k", 2)
        with pytest.raises(Overloaded) as info:
            b.submit("k", 3)
        assert info.value.retry_after_s > 0
        rec.gate.set()
        first.result(2)
    finally:
        b.stop()


def test_cancelled_and_expired_requests_never_reach_the_model() -> None:
    rec = Recorder()
    rec.gate.clear()
    b = DynamicBatcher(rec, max_batch=1, max_delay_s=0.0).start()
    try:
        blocker = b.submit("k", "blocker")
        assert rec.entered.wait(5)
        gone = b.submit("k", "gone")
        late = b.submit("k", "late", timeout_s=0.01)
        kept = b.submit("k", "kept")
        assert gone.cancel()
        time.sleep(0.05)
        rec.gate.set()
        assert kept.result(2)[0] == ("k", "kept")
        blocker.result(2)
        with pytest.raises(DeadlineExceeded):
            late.result(2)
        with pytest.raises(CancelledError):
            gone.result(0)
        seen = [x for batch in rec.batches for x in batch]
        assert "gone" not in seen and "late" not in seen
    finally:
        b.stop()


def test_a_failing_request_fails_alone() -> None:
    rec = Recorder(fail_on="bad")
    rec.gate.clear()
    b = DynamicBatcher(rec, max_batch=8, max_delay_s=0.02).start()
    try:
        futs = [b.submit("k", x) for x in ("ok1", "bad", "ok2")]
        rec.gate.set()
        assert futs[0].result(2)[0] == ("k", "ok1")
        assert futs[2].result(2)[0] == ("k", "ok2")
        with pytest.raises(ValueError):
            futs[1].result(2)
        # and the worker survives
        assert b.submit("k", "after").result(2)[0] == ("k", "after")
    finally:
        b.stop()


def test_max_delay_bounds_the_wait_of_a_lone_request() -> None:
    b = DynamicBatcher(Recorder(), max_batch=64, max_delay_s=0.05, adaptive=False).start()
    try:
        t0 = time.monotonic()
        b.submit("k", 1).result(2)
        assert 0.04 <= time.monotonic() - t0 < 1.0
    finally:
        b.stop()


def test_adaptive_batches_closed_loop_clients_without_idle_waits() -> None:
    rec = Recorder(delay=0.03)
    b = DynamicBatcher(rec, max_batch=64, max_delay_s=1.0).start()
    try:
        t0 = time.monotonic()
        b.submit("k", "lone").result(5)
        assert time.monotonic() - t0 < 0.5  # a lone client does not wait for company

        def client(i: int) -> None:
            for k in range(6):
                b.submit("k", (i, k)).result(10)

        threads = [threading.Thread(target=client, args=(i,)) for i in range(4)]
        t0 = time.monotonic()
        for t in threads:
            t.start()
        for t in threads:
            t.join(20)
        elapsed = time.monotonic() - t0
        sizes = [len(x) for x in rec.batches[1:]]
        assert sum(sizes) == 24
        assert sizes.count(4) >= 4, sizes  # the four clients end up sharing batches
        assert elapsed < 3.0, (elapsed, sizes)  # far from one max_delay per round
    finally:
        b.stop()
