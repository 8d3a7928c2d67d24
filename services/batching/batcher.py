"""Dynamic batcher: merges compatible requests into one forward pass on a worker thread.

Any thread (the asyncio loop of the HTTP app, Zenoh's callback threads) calls ``submit``
and gets a ``concurrent.futures.Future``; one worker thread forms batches and runs the
model, so the event loop never blocks on compute.

A batch is formed from the group (same ``key``) whose oldest request has waited longest.
It is taken as soon as it holds its target rows or its oldest request has waited
``max_delay_s``; a single request larger than ``max_batch`` runs alone. The target is
``max_batch``, or with ``adaptive=True`` (default) the recent peak of that key's rows in the
system (queued + running, over the last second or three batch times), capped by
``max_batch``: a lone client never waits for company; N closed-loop clients are taken as soon
as all N are back (no idle wait, and two half-batches that ping-pong merge again, because
while one runs the other queues and the peak counts both); after load drops the full
``max_delay_s`` is paid until the peak expires. With ``enabled=False`` every batch holds
exactly one request (the "batching off" baseline).

The queue is bounded (``max_queue`` requests): ``submit`` raises ``Overloaded`` when full.
Requests whose future was cancelled (client gone) or whose deadline passed are dropped
before they reach the model.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Hashable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

log = logging.getLogger("dimsam.batching")

P = TypeVar("P")
R = TypeVar("R")


class Overloaded(RuntimeError):
    """The queue is full; retry later."""

    def __init__(self, depth: int, retry_after_s: float) -> None:
        super().__init__(f"sampler queue is full ({depth} requests waiting)")
        self.depth = depth
        self.retry_after_s = retry_after_s


class DeadlineExceeded(TimeoutError):
    """The request's deadline passed before the model could run it."""


class BatcherStopped(RuntimeError):
    """The batcher was stopped while the request waited."""


@dataclass
class BatchStats:
    """What one executed batch looked like (for metrics and timing headers)."""

    key: Hashable
    requests: int
    rows: int
    queue_s: float  # oldest request's wait
    model_s: float


@dataclass
class _Item(Generic[P, R]):
    key: Hashable
    payload: P
    rows: int
    deadline: float
    enqueued: float
    future: Future[tuple[R, BatchStats]] = field(default_factory=Future)


Executor = Callable[[Hashable, Sequence[P]], Sequence[R]]


class DynamicBatcher(Generic[P, R]):
    def __init__(
        self,
        execute: Executor[P, R],
        *,
        max_batch: int = 64,
        max_delay_s: float = 0.005,
        max_queue: int = 256,
        enabled: bool = True,
        adaptive: bool = True,
        on_batch: Callable[[BatchStats], None] | None = None,
        name: str = "dimsam-batcher",
    ) -> None:
        self._execute = execute
        self.max_batch = max(1, int(max_batch))
        self.max_delay_s = max(0.0, float(max_delay_s))
        self.max_queue = max(1, int(max_queue))
        self.enabled = enabled
        self.adaptive = adaptive
        self._inflight: dict[Hashable, int] = {}  # rows queued or running, per key
        self._peak: dict[Hashable, tuple[int, float]] = {}  # (rows, when seen)
        self._on_batch = on_batch
        self._groups: OrderedDict[Hashable, deque[_Item[P, R]]] = OrderedDict()
        self._depth = 0
        self._cond = threading.Condition()
        self._running = False
        self._busy = False
        self._ewma_batch_s = 0.05
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)

    # --- lifecycle --------------------------------------------------------------------------

    def start(self) -> DynamicBatcher[P, R]:
        with self._cond:
            if self._running:
                return self
            self._running = True
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        with self._cond:
            self._running = False
            pending = [it for g in self._groups.values() for it in g]
            self._groups.clear()
            self._depth = 0
            self._cond.notify_all()
        for it in pending:
            if it.future.set_running_or_notify_cancel():
                it.future.set_exception(BatcherStopped("the sampler is shutting down"))
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    @property
    def queue_depth(self) -> int:
        return self._depth

    @property
    def retry_after_s(self) -> float:
        """A rough estimate of how long the current queue takes to drain."""
        batches = max(1.0, self._depth * 1.0 / max(1, self.max_batch if self.enabled else 1))
        return max(0.1, batches * self._ewma_batch_s)

    # --- submission -------------------------------------------------------------------------

    def submit(
        self, key: Hashable, payload: P, rows: int = 1, timeout_s: float = 60.0
    ) -> Future[tuple[R, BatchStats]]:
        """Queue one request; the future resolves to (result, stats of its batch)."""
        now = time.monotonic()
        item: _Item[P, R] = _Item(key, payload, max(1, rows), now + timeout_s, now)
        with self._cond:
            if not self._running:
                raise BatcherStopped("the sampler is not running")
            if self._depth >= self.max_queue:
                raise Overloaded(self._depth, self.retry_after_s)
            group = self._groups.get(key)
            if group is None:
                group = self._groups[key] = deque()
            group.append(item)
            self._depth += 1
            rows_now = self._inflight.get(key, 0) + item.rows
            self._inflight[key] = rows_now
            peak, seen = self._peak.get(key, (0, 0.0))
            if rows_now >= peak or now - seen > self._peak_window():
                self._peak[key] = (rows_now, now)
            self._cond.notify()
        item.future.add_done_callback(lambda _f: self._release(key, item.rows))
        return item.future

    def _peak_window(self) -> float:
        return max(1.0, 3.0 * self._ewma_batch_s)

    def _release(self, key: Hashable, rows: int) -> None:
        with self._cond:
            left = self._inflight.get(key, 0) - rows
            if left > 0:
                self._inflight[key] = left
            else:
                self._inflight.pop(key, None)

    def _target(self, key: Hashable, now: float) -> int:
        if not self.adaptive:
            return self.max_batch
        peak, seen = self._peak.get(key, (1, now))
        if now - seen > self._peak_window():
            peak = self._inflight.get(key, 1)
        return max(1, min(self.max_batch, peak))

    # --- worker -----------------------------------------------------------------------------

    def _prune(self, now: float) -> None:
        """Drop cancelled and expired items (called with the lock held)."""
        for key in list(self._groups):
            group = self._groups[key]
            kept: deque[_Item[P, R]] = deque()
            for it in group:
                if it.future.cancelled():
                    self._depth -= 1
                elif it.deadline <= now:
                    self._depth -= 1
                    if it.future.set_running_or_notify_cancel():
                        it.future.set_exception(DeadlineExceeded("timed out waiting in the queue"))
                else:
                    kept.append(it)
            if kept:
                self._groups[key] = kept
            else:
                del self._groups[key]

    def _take(self) -> list[_Item[P, R]] | None:
        """Wait for and pop the next batch; None when stopping."""
        with self._cond:
            while self._running:
                now = time.monotonic()
                self._prune(now)
                if not self._groups:
                    self._cond.wait(timeout=1.0)
                    continue
                key, group = min(self._groups.items(), key=lambda kv: kv[1][0].enqueued)
                rows = sum(it.rows for it in group)
                due = group[0].enqueued + self.max_delay_s
                target = self._target(key, now)
                if self.enabled and rows < target and now < due:
                    self._cond.wait(timeout=due - now)
                    continue
                batch: list[_Item[P, R]] = []
                taken_rows = 0
                while group:
                    it = group[0]
                    if batch and (not self.enabled or taken_rows + it.rows > self.max_batch):
                        break
                    group.popleft()
                    self._depth -= 1
                    # False: cancelled by its client after the prune; drop it.
                    if it.future.set_running_or_notify_cancel():
                        batch.append(it)
                        taken_rows += it.rows
                if not group:
                    del self._groups[key]
                if batch:
                    if len(self._peak) > 4096:  # many one-off keys: forget them
                        self._peak = {k: v for k, v in self._peak.items() if k in self._inflight}
                    return batch
            return None

    def _run(self, batch: list[_Item[P, R]]) -> None:
        t0 = time.monotonic()
        key = batch[0].key
        try:
            results = list(self._execute(key, [it.payload for it in batch]))
            if len(results) != len(batch):
                raise RuntimeError(f"executor returned {len(results)} results for {len(batch)}")
        except Exception as exc:
            if len(batch) > 1:
                # Isolate the failing request: rerun each alone so one bad row fails alone.
                log.warning("batch of %d failed (%s); retrying one by one", len(batch), exc)
                for it in batch:
                    self._run_single(it)
                return
            batch[0].future.set_exception(exc)
            return
        model_s = time.monotonic() - t0
        self._ewma_batch_s = 0.8 * self._ewma_batch_s + 0.2 * model_s
        stats = BatchStats(
            key=key,
            requests=len(batch),
            rows=sum(it.rows for it in batch),
            queue_s=t0 - batch[0].enqueued,
            model_s=model_s,
        )
        if self._on_batch is not None:
            try:
                self._on_batch(stats)
            except Exception:  # metrics must never fail a request
                log.exception("on_batch hook failed")
        for it, res in zip(batch, results, strict=True):
            it.future.set_result((res, stats))

    def _run_single(self, it: _Item[P, R]) -> None:
        t0 = time.monotonic()
        try:
            (res,) = self._execute(it.key, [it.payload])
        except Exception as exc:
            it.future.set_exception(exc)
            return
        stats = BatchStats(it.key, 1, it.rows, t0 - it.enqueued, time.monotonic() - t0)
        it.future.set_result((res, stats))

    def _loop(self) -> None:
        while True:
            batch = self._take()
            if batch is None:
                return
            try:
                self._run(batch)
            except BaseException as exc:  # never let the worker die silently
                log.exception("batch worker error")
                for it in batch:
                    if not it.future.done():
                        it.future.set_exception(exc)


def future_result(fut: Future[Any], timeout: float | None = None) -> Any:
    """Blocking wait that cancels the future on timeout (so the worker drops it)."""
    try:
        return fut.result(timeout=timeout)
    except TimeoutError:
        fut.cancel()
        raise
