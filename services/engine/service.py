"""Transport-independent front of the engine, shared by the HTTP app and the Zenoh node.

``SamplerService`` owns the engine, the dynamic batcher and the metrics. Both transports
call ``parse`` (bytes -> validated request, errors as ``ContractError``), ``authorize``,
``submit`` (validate + queue; a ``Future`` of (response, batch stats)) and turn any
exception into the one error envelope with ``error_envelope``.
"""

from __future__ import annotations

import hmac
import json
import logging
import threading
import time
from collections.abc import Hashable, Sequence
from concurrent.futures import Future
from typing import Any

from pydantic import BaseModel, ValidationError

from services.batching.batcher import (
    BatcherStopped,
    BatchStats,
    DeadlineExceeded,
    DynamicBatcher,
    Overloaded,
)
from services.config import ServiceSettings
from services.engine.engine import COMPUTE_OPS, SamplerEngine
from services.engine.metrics import ServiceMetrics
from shared_schemas import (
    OPERATIONS,
    ContractError,
    ErrorCode,
    ErrorDetail,
    ErrorEnvelope,
    HealthResponse,
    Operation,
    envelope_from_validation,
    from_wire,
)

log = logging.getLogger("dimsam.service")

Result = tuple[BaseModel, BatchStats]


def error_envelope(exc: BaseException) -> tuple[ErrorEnvelope, float | None]:
    """Any exception -> (envelope, retry-after seconds or None). Unknown ones are INTERNAL."""
    if isinstance(exc, ContractError):
        return exc.envelope(), None
    if isinstance(exc, ValidationError):
        return envelope_from_validation(exc), None
    if isinstance(exc, Overloaded):
        return _env(ErrorCode.OVERLOADED, str(exc)), exc.retry_after_s
    if isinstance(exc, DeadlineExceeded | TimeoutError):
        return _env(ErrorCode.TIMEOUT, str(exc) or "request timed out"), None
    if isinstance(exc, BatcherStopped):
        return _env(ErrorCode.NOT_READY, str(exc)), 1.0
    if isinstance(exc, KeyError):  # the bundle's answer to an unknown classifier name
        return _env(ErrorCode.INVALID_ARGUMENT, f"unknown name {exc}"), None
    log.error("internal error: %r", exc, exc_info=exc)
    return _env(ErrorCode.INTERNAL, f"internal error: {type(exc).__name__}"), None


def _env(code: ErrorCode, message: str, field: str | None = None) -> ErrorEnvelope:
    return ErrorEnvelope(error=ErrorDetail(code=code, message=message, field=field))


class SamplerService:
    """Engine + batcher + metrics of one process; thread-safe entry points."""

    def __init__(self, settings: ServiceSettings, engine: SamplerEngine | None = None) -> None:
        self.settings = settings
        self.metrics = ServiceMetrics()
        self.engine = engine
        self.device = str(engine.device) if engine is not None else settings.device
        self.batcher: DynamicBatcher[Any, BaseModel] | None = None
        self.started_at = time.monotonic()
        self.load_error: str | None = None
        self._ready = threading.Event()
        self._lock = threading.Lock()

    # --- lifecycle --------------------------------------------------------------------------

    @property
    def ready(self) -> bool:
        return self._ready.is_set()

    def wait_ready(self, timeout: float | None = None) -> bool:
        return self._ready.wait(timeout)

    def load(self) -> None:
        """Load models (unless given), warm them up, start the batcher, then report ready."""
        with self._lock:
            if self.ready:
                return
            try:
                if self.engine is None:
                    from services.engine.loading import load_bundles

                    bundles, device = load_bundles(self.settings)
                    self.engine = SamplerEngine(bundles, self.settings.limits, device)
                self.device = str(self.engine.device)
                if self.settings.warmup:
                    cap = min(self.settings.max_batch, self.settings.limits.max_samples)
                    sizes = [b for b in self.settings.warmup_batch_sizes if b <= cap]
                    self.engine.warmup(batch_sizes=sizes)
                s = self.settings
                self.batcher = DynamicBatcher(
                    self._execute,
                    max_batch=s.max_batch,
                    max_delay_s=s.max_delay_ms / 1000.0,
                    max_queue=s.max_queue,
                    enabled=s.batching,
                    adaptive=s.adaptive_batching,
                    on_batch=self.metrics.on_batch,
                ).start()
                batcher = self.batcher
                self.metrics.bind_queue_depth(lambda: float(batcher.queue_depth))
            except Exception as exc:
                self.load_error = f"{type(exc).__name__}: {exc}"
                log.error("model loading failed: %s", self.load_error)
                raise
            self.metrics.ready.set(1)
            self._ready.set()
            log.info("sampler ready on %s (dims %s)", self.device, self.engine.dims)

    def load_in_background(self) -> threading.Thread:
        def target() -> None:
            try:
                self.load()
            except Exception:
                pass  # recorded in load_error, /readyz reports it

        t = threading.Thread(target=target, name="dimsam-load", daemon=True)
        t.start()
        return t

    def close(self) -> None:
        self._ready.clear()
        self.metrics.ready.set(0)
        if self.batcher is not None:
            self.batcher.stop()

    # --- requests ---------------------------------------------------------------------------

    def authorize(self, presented: str | None) -> None:
        expected = self.settings.token
        if expected is None:
            return
        if presented is None or not hmac.compare_digest(presented.encode(), expected.encode()):
            raise ContractError(
                "missing or wrong bearer token", "authorization", ErrorCode.UNAUTHENTICATED
            )

    def parse(self, op: Operation, body: bytes | bytearray | memoryview, binary: bool) -> BaseModel:
        """Bytes -> validated request; every problem becomes a ContractError naming the field."""
        spec = OPERATIONS[op]
        if spec.request is None:
            raise ContractError(f"{op.value} takes no body", "body", ErrorCode.INVALID_ARGUMENT)
        if len(body) > self.settings.limits.max_body_bytes:
            raise ContractError(
                f"body over {self.settings.limits.max_body_bytes} bytes",
                "body",
                ErrorCode.PAYLOAD_TOO_LARGE,
            )
        try:
            if binary:
                return from_wire(spec.request, body)
            try:
                obj = json.loads(bytes(body))
            except (UnicodeDecodeError, ValueError, RecursionError) as exc:
                raise ContractError(
                    f"body is not valid JSON: {exc}", "body", ErrorCode.MALFORMED_PAYLOAD
                ) from exc
            if not isinstance(obj, dict):
                raise ContractError(
                    "body must be a JSON object", "body", ErrorCode.MALFORMED_PAYLOAD
                )
            # strict: JSON says what it means; "1", true or 2.5 is no integer, "0.5" no number
            return spec.request.model_validate(obj, strict=True)
        except ContractError:
            raise
        except ValidationError as exc:
            env = envelope_from_validation(exc)
            raise ContractError(env.error.message, env.error.field) from exc
        except Exception as exc:  # e.g. RecursionError on absurd nesting: still the caller's fault
            raise ContractError(f"invalid request: {type(exc).__name__}", "body") from exc

    def _require_ready(self) -> tuple[SamplerEngine, DynamicBatcher[Any, BaseModel]]:
        if not self.ready or self.engine is None or self.batcher is None:
            msg = "models are still loading" if self.load_error is None else self.load_error
            raise ContractError(msg, None, ErrorCode.NOT_READY)
        return self.engine, self.batcher

    def submit(
        self, op: Operation, req: BaseModel, timeout_s: float | None = None
    ) -> Future[Result]:
        """Validate and queue one compute request (raises ContractError / Overloaded)."""
        engine, batcher = self._require_ready()
        if op not in COMPUTE_OPS:
            raise ContractError(f"{op.value} is not a compute operation", None, ErrorCode.NOT_FOUND)
        engine.validate(op, req)
        timeout = min(timeout_s or self.settings.request_timeout_s, self.settings.request_timeout_s)
        return batcher.submit(
            engine.batch_key(op, req), (op, req), rows=engine.rows(op, req), timeout_s=timeout
        )

    def _execute(
        self, key: Hashable, items: Sequence[tuple[Operation, BaseModel]]
    ) -> list[BaseModel]:
        assert self.engine is not None
        op = items[0][0]
        return self.engine.execute(op, [req for _, req in items])

    def models(self) -> BaseModel:
        engine, _ = self._require_ready()
        return engine.models()

    def health(self) -> HealthResponse:
        if self.ready:
            status = "ok"
        elif self.load_error is not None:
            status = "degraded"
        else:
            status = "starting"
        return HealthResponse(
            status=status,  # type: ignore[arg-type]
            ready=self.ready,
            version=self.engine.version if self.engine is not None else "unloaded",
            device=self.device,
            uptime_s=time.monotonic() - self.started_at,
        )
