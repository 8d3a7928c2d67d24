"""Zenoh sampler client: queries with the binary codec, replica discovery by liveliness.

Queryables don't load-balance, so the client discovers ready replicas through their
liveliness tokens and sends each call to one of them in turn (``replica_sampler_key``);
with none discovered it queries the shared key. Zero replies are an error, never silence.
"""

from __future__ import annotations

import itertools
import json
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh
from pydantic import BaseModel, ValidationError

from shared_schemas import (
    ContractError,
    ErrorCode,
    LatentMessage,
    Operation,
    PointCloudObservation,
    from_wire,
    keys,
    to_wire,
)
from shared_schemas.client import M, SamplerClientBase, SamplerError


def client_config(endpoint: str | list[str], mode: str = "client") -> zenoh.Config:
    endpoints = [endpoint] if isinstance(endpoint, str) else list(endpoint)
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps(endpoints))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


class ZenohSamplerClient(SamplerClientBase):
    """``ZenohSamplerClient("tcp/127.0.0.1:7447", token=...)``; raises ``SamplerError``."""

    def __init__(
        self,
        endpoint: str | list[str] = "tcp/127.0.0.1:7447",
        token: str | None = None,
        timeout: float = 60.0,
        object_type: str = "microwave",
        mode: str = "client",
        balance: bool = True,
        discovery_ttl_s: float = 5.0,
        session: zenoh.Session | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.token = token
        self.timeout = timeout
        self.object_type = object_type
        self.balance = balance
        self.discovery_ttl_s = discovery_ttl_s
        self._own_session = session is None
        if session is None:
            try:
                session = zenoh.open(client_config(endpoint, mode))
            except zenoh.ZError as exc:  # client mode fails fast when nothing listens
                raise SamplerError(ErrorCode.NOT_READY, f"cannot reach {endpoint}: {exc}") from exc
        self.session = session
        self._replicas: list[str] = []
        self._discovered_at = -1e9
        self._rr = itertools.count()
        self._lock = threading.Lock()
        self._subs: list[Any] = []
        # attachment of the last successful reply: model_ms, queue_ms, batch_requests, batch_rows
        self.last_reply_meta: dict[str, Any] = {}

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._subs.clear()
        if self._own_session:
            self.session.close()

    def __enter__(self) -> ZenohSamplerClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- discovery --------------------------------------------------------------------------

    def replicas(self, refresh: bool = False, timeout: float = 1.0) -> list[str]:
        """Ready replicas (their liveliness tokens), cached for ``discovery_ttl_s``."""
        with self._lock:
            fresh = time.monotonic() - self._discovered_at < self.discovery_ttl_s
            if fresh and not refresh:
                return list(self._replicas)
        found: list[str] = []
        for reply in self.session.liveliness().get(keys.REPLICA_WILDCARD, timeout=timeout):
            if reply.ok is not None:
                try:
                    found.append(keys.replica_id_from_key(str(reply.ok.key_expr)))
                except ValueError:
                    continue
        with self._lock:
            self._replicas = sorted(set(found))
            self._discovered_at = time.monotonic()
            return list(self._replicas)

    def _key(self, op: Operation) -> tuple[str, str | None]:
        if self.balance:
            reps = self.replicas()
            if reps:
                rid = reps[next(self._rr) % len(reps)]
                return keys.replica_sampler_key(rid, op.value), rid
        return keys.sampler_key(op.value), None

    # --- calls ------------------------------------------------------------------------------

    def _attachment(self) -> bytes:
        att: dict[str, Any] = {"timeout_ms": int(self.timeout * 1000)}
        if self.token:
            att["token"] = self.token
        return json.dumps(att).encode()

    def query(self, key: str, payload: bytes | None) -> tuple[bytes, dict[str, Any]]:
        """One query; the first reply's payload and attachment, or SamplerError."""
        t0 = time.monotonic()
        replies = self.session.get(
            key, payload=payload, attachment=self._attachment(), timeout=self.timeout
        )
        for reply in replies:
            ok = reply.ok
            if ok is not None:
                meta: dict[str, Any] = {}
                if ok.attachment is not None:
                    try:
                        meta = json.loads(ok.attachment.to_bytes())
                    except ValueError:
                        meta = {}
                return ok.payload.to_bytes(), meta
            err = reply.err
            if err is not None:
                raise SamplerError.from_envelope(err.payload.to_bytes())
        if time.monotonic() - t0 >= self.timeout * 0.99:
            raise SamplerError(ErrorCode.TIMEOUT, f"no reply on {key} within {self.timeout}s")
        raise SamplerError(
            ErrorCode.NOT_READY, f"no sampler replica answered on {key} (zero replies)"
        )

    def call(self, op: Operation, request: BaseModel | None, response: type[M]) -> M:
        payload = to_wire(request) if request is not None else None
        key, rid = self._key(op)
        try:
            body, self.last_reply_meta = self.query(key, payload)
        except SamplerError as exc:
            if rid is None or exc.code is not ErrorCode.NOT_READY:
                raise
            # that replica vanished since discovery: rediscover and retry once.
            self.replicas(refresh=True)
            key, _ = self._key(op)
            body, self.last_reply_meta = self.query(key, payload)
        try:
            return from_wire(response, body)
        except (ContractError, ValidationError) as exc:
            raise SamplerError(ErrorCode.MALFORMED_PAYLOAD, f"bad reply: {exc}") from exc

    def wait_ready(self, timeout: float = 120.0, interval: float = 0.2) -> list[str]:
        """Block until at least one ready replica is discovered; returns their ids."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            reps = self.replicas(refresh=True, timeout=min(1.0, max(0.05, interval)))
            if reps:
                return reps
            time.sleep(interval)
        raise SamplerError(ErrorCode.NOT_READY, f"no sampler replica after {timeout}s")

    # --- pub/sub ----------------------------------------------------------------------------

    def publish_observation(self, obs: PointCloudObservation) -> None:
        att = json.dumps({"token": self.token}).encode() if self.token else None
        self.session.put(keys.obs_key(obs.object_id), to_wire(obs), attachment=att)

    def subscribe_latents(
        self, callback: Callable[[LatentMessage], None], object_id: str | None = None
    ) -> None:
        key = keys.latent_key(object_id) if object_id else keys.LATENT_WILDCARD

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                msg = from_wire(LatentMessage, sample.payload.to_bytes())
            except ContractError:
                return
            callback(msg)

        self._subs.append(self.session.declare_subscriber(key, on_sample))
