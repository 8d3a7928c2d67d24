"""Prometheus metrics of one service process (own registry, so tests can run many apps)."""

from __future__ import annotations

from collections.abc import Callable

from prometheus_client import CONTENT_TYPE_LATEST as PROM_CONTENT_TYPE
from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

from services.batching.batcher import BatchStats

_LATENCY_BUCKETS = (
    0.0005,
    0.001,
    0.0025,
    0.005,
    0.01,
    0.025,
    0.05,
    0.1,
    0.25,
    0.5,
    1.0,
    2.5,
    5.0,
    10.0,
    30.0,
    60.0,
)
_ROW_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024)

__all__ = ["PROM_CONTENT_TYPE", "ServiceMetrics"]


class ServiceMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter(
            "dimsam_requests",
            "Requests by operation, transport and result code",
            ["operation", "transport", "code"],
            registry=r,
        )
        self.errors = Counter(
            "dimsam_errors",
            "Error replies by operation, transport and error code",
            ["operation", "transport", "code"],
            registry=r,
        )
        self.latency = Histogram(
            "dimsam_request_duration_seconds",
            "End-to-end handling time inside the service",
            ["operation", "transport"],
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.model_time = Histogram(
            "dimsam_model_duration_seconds",
            "Model time of one executed batch",
            ["operation"],
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.queue_wait = Histogram(
            "dimsam_queue_wait_seconds",
            "Wait of a batch's oldest request before it ran",
            ["operation"],
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.batch_rows = Histogram(
            "dimsam_batch_rows",
            "Rows (samples, clouds, latents) per forward pass",
            ["operation"],
            buckets=_ROW_BUCKETS,
            registry=r,
        )
        self.batch_requests = Histogram(
            "dimsam_batch_requests",
            "Requests merged into one forward pass",
            ["operation"],
            buckets=_ROW_BUCKETS,
            registry=r,
        )
        self.queue_depth = Gauge("dimsam_queue_depth", "Requests waiting for the model", registry=r)
        self.ready = Gauge("dimsam_ready", "1 once models are loaded and warm", registry=r)
        self.observations = Counter(
            "dimsam_observations",
            "Point-cloud observations received over pub/sub",
            ["result"],
            registry=r,
        )

    def bind_queue_depth(self, fn: Callable[[], float]) -> None:
        self.queue_depth.set_function(fn)

    def on_batch(self, stats: BatchStats) -> None:
        key = stats.key
        op = (
            str(key[0].value if hasattr(key[0], "value") else key[0])
            if isinstance(key, tuple)
            else "?"
        )
        self.model_time.labels(op).observe(stats.model_s)
        self.queue_wait.labels(op).observe(stats.queue_s)
        self.batch_rows.labels(op).observe(stats.rows)
        self.batch_requests.labels(op).observe(stats.requests)

    def record(self, op: str, transport: str, code: str, seconds: float) -> None:
        self.requests.labels(op, transport, code).inc()
        self.latency.labels(op, transport).observe(seconds)
        if code != "ok":
            self.errors.labels(op, transport, code).inc()

    def render(self) -> bytes:
        return generate_latest(self.registry)
