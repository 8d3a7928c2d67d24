"""Zenoh front of the sampler service: queryables, point-cloud pub/sub and liveliness.

- Every operation is a queryable on ``keys.sampler_key(op)`` (any replica may answer) and on
  ``keys.replica_sampler_key(replica_id, op)`` (this replica only: clients that discovered
  replicas through liveliness spread their load this way, since queryables don't balance).
- Payloads are the binary message codec; success replies carry ``to_wire(response)`` and an
  attachment ``{"model_ms", "queue_ms", "batch_requests", "batch_rows"}``; errors are
  ``reply_err`` with the JSON error envelope, encoded ``keys.error_encoding(retry_after)``
  (``overloaded`` and ``not_ready`` name a retry-after hint there).
- The query attachment may hold ``{"token": ..., "timeout_ms": ...}`` (JSON).
- Point clouds published on ``dimsam/obs/<object_id>/pointcloud`` are encoded (through the
  same batcher) and the latent is published on ``dimsam/latent/<object_id>``.
- Once the models are ready, a liveliness token ``keys.replica_key(replica_id)`` is declared.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from concurrent.futures import Future
from typing import Any

import zenoh

from services.config import ServiceSettings
from services.engine.service import Result, SamplerService, error_envelope
from services.zenoh.config import zenoh_config
from shared_schemas import (
    OPERATIONS,
    ContractError,
    EncodeRequest,
    EncodeResponse,
    ErrorCode,
    LatentMessage,
    Operation,
    PointCloudObservation,
    from_wire,
    keys,
    to_wire,
)

log = logging.getLogger("dimsam.zenoh")


def parse_attachment(att: Any) -> dict[str, Any]:
    if att is None:
        return {}
    try:
        value = json.loads(att.to_bytes())
    except (ValueError, UnicodeDecodeError):
        raise ContractError(
            "attachment must be a JSON object", "attachment", ErrorCode.MALFORMED_PAYLOAD
        ) from None
    if not isinstance(value, dict):
        raise ContractError(
            "attachment must be a JSON object", "attachment", ErrorCode.MALFORMED_PAYLOAD
        )
    return value


class ZenohNode:
    def __init__(self, service: SamplerService, settings: ServiceSettings | None = None) -> None:
        self.service = service
        self.settings = settings or service.settings
        self.session: zenoh.Session | None = None
        self._decls: list[Any] = []
        self._token: Any = None
        self._closed = threading.Event()

    # --- lifecycle --------------------------------------------------------------------------

    def start(self) -> ZenohNode:
        s = self.settings
        # With a config file, its mode/endpoints stand unless the settings name them explicitly.
        file = str(s.zenoh_config) if s.zenoh_config else None
        explicit = s.model_fields_set

        def pick(name: str, value: Any) -> Any:
            return value if file is None or name in explicit else None

        conf = zenoh_config(
            pick("zenoh_mode", s.zenoh_mode),
            pick("zenoh_listen", s.zenoh_listen_endpoints),
            pick("zenoh_connect", s.zenoh_connect),
            file,
        )
        self.session = zenoh.open(conf)
        for op in OPERATIONS:
            for key in (
                keys.sampler_key(op.value),
                keys.replica_sampler_key(s.replica_id, op.value),
            ):
                self._decls.append(
                    self.session.declare_queryable(key, self._handler(op, key), complete=True)
                )
        if s.subscribe_observations:
            self._decls.append(self.session.declare_subscriber(keys.OBS_WILDCARD, self._on_obs))
        threading.Thread(target=self._announce, name="dimsam-liveliness", daemon=True).start()
        log.info(
            "zenoh node up (mode %s, listen %s, connect %s, replica %s)",
            s.zenoh_mode,
            s.zenoh_listen_endpoints,
            s.zenoh_connect,
            s.replica_id,
        )
        return self

    def _announce(self) -> None:
        # Discoverable only once the models are warm, so clients never pick a cold replica.
        while not self._closed.is_set():
            if self.service.wait_ready(0.2):
                if self.session is not None and not self._closed.is_set():
                    self._token = self.session.liveliness().declare_token(
                        keys.replica_key(self.settings.replica_id)
                    )
                return

    def close(self) -> None:
        self._closed.set()
        for d in [self._token, *self._decls]:
            if d is None:
                continue
            try:
                d.undeclare()
            except Exception:  # already gone with the session
                pass
        self._decls.clear()
        self._token = None
        if self.session is not None:
            self.session.close()
            self.session = None

    # --- queries ----------------------------------------------------------------------------

    def _handler(self, op: Operation, key: str) -> Any:
        def on_query(query: zenoh.Query) -> None:
            self._on_query(op, key, query)

        return on_query

    def _on_query(self, op: Operation, key: str, query: zenoh.Query) -> None:
        t0 = time.perf_counter()
        try:
            att = parse_attachment(query.attachment)
            token = att.get("token")
            self.service.authorize(token if isinstance(token, str) else None)
            if op in (Operation.MODELS, Operation.HEALTH):
                model = self.service.models() if op is Operation.MODELS else self.service.health()
                query.reply(key, to_wire(model))
                query.drop()
                self.service.metrics.record(op.value, "zenoh", "ok", time.perf_counter() - t0)
                return
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if not payload:
                raise ContractError("empty payload", "body", ErrorCode.MALFORMED_PAYLOAD)
            req = self.service.parse(op, payload, binary=True)
            timeout = None
            if "timeout_ms" in att:
                try:
                    timeout = max(0.001, float(att["timeout_ms"]) / 1000.0)
                except (TypeError, ValueError):
                    raise ContractError(
                        "must be a number", "attachment.timeout_ms", ErrorCode.INVALID_ARGUMENT
                    ) from None
            fut = self.service.submit(op, req, timeout)
        except Exception as exc:
            self._reply_error(op, query, exc, t0)
            return
        fut.add_done_callback(lambda f: self._finish(op, key, query, f, t0))

    def _finish(
        self, op: Operation, key: str, query: zenoh.Query, fut: Future[Result], t0: float
    ) -> None:
        try:
            model, stats = fut.result()
            att = json.dumps(
                {
                    "model_ms": stats.model_s * 1e3,
                    "queue_ms": stats.queue_s * 1e3,
                    "batch_requests": stats.requests,
                    "batch_rows": stats.rows,
                }
            ).encode()
            query.reply(key, to_wire(model), attachment=att)
            query.drop()
            self.service.metrics.record(op.value, "zenoh", "ok", time.perf_counter() - t0)
        except BaseException as exc:
            self._reply_error(op, query, exc, t0)

    def _reply_error(
        self, op: Operation, query: zenoh.Query, exc: BaseException, t0: float
    ) -> None:
        env, retry_after = error_envelope(exc)
        try:
            # overloaded / not_ready say when to come back (HTTP's Retry-After), in the encoding
            query.reply_err(
                env.model_dump_json().encode(), encoding=keys.error_encoding(retry_after)
            )
        except Exception:  # the querier is gone (timed out); nothing left to tell
            log.debug("could not send error reply", exc_info=True)
        finally:
            query.drop()
        self.service.metrics.record(
            op.value, "zenoh", env.error.code.value, time.perf_counter() - t0
        )

    # --- pub/sub ----------------------------------------------------------------------------

    def _on_obs(self, sample: zenoh.Sample) -> None:
        metrics = self.service.metrics
        try:
            att = parse_attachment(sample.attachment)
            token = att.get("token")
            self.service.authorize(token if isinstance(token, str) else None)
            obs = from_wire(PointCloudObservation, sample.payload.to_bytes())
            topic_id = keys.object_id_from_obs_key(str(sample.key_expr))
            if obs.object_id != topic_id:
                raise ContractError(
                    f"object_id {obs.object_id!r} != key's {topic_id!r}", "object_id"
                )
            req = EncodeRequest(object_type=obs.object_type, points=obs.points)
            fut = self.service.submit(Operation.ENCODE, req)
        except Exception as exc:
            env, _ = error_envelope(exc)
            metrics.observations.labels(env.error.code.value).inc()
            log.warning("dropped observation on %s: %s", sample.key_expr, env.error.message)
            return
        fut.add_done_callback(lambda f: self._publish_latent(obs, f))

    def _publish_latent(self, obs: PointCloudObservation, fut: Future[Result]) -> None:
        metrics = self.service.metrics
        try:
            resp, _ = fut.result()
            assert isinstance(resp, EncodeResponse)
            msg = LatentMessage(
                object_id=obs.object_id,
                latent=resp.latents[0],
                model_version=resp.model_version,
                stamp=obs.stamp,
            )
            if self.session is not None:
                self.session.put(keys.latent_key(obs.object_id), to_wire(msg))
            metrics.observations.labels("ok").inc()
        except Exception as exc:
            env, _ = error_envelope(exc)
            metrics.observations.labels(env.error.code.value).inc()
            log.warning("encoding observation of %s failed: %s", obs.object_id, env.error.message)
