"""Zenoh sampler client: queries with the binary codec, replicas found by liveliness, failover.

Queryables don't load-balance, so the client follows the replicas' liveliness tokens
(``keys.REPLICA_WILDCARD``, a subscription kept for the client's life) and sends each call to
one replica's own key (``replica_sampler_key``), drawn with odds inversely proportional to
its expected wait: its outstanding requests from this client times its recent latency for
that operation (a slow or busy replica gets less work; a draw, not the minimum, so that
independent planners do not all herd onto the replica each saw fastest). A call is
retried on another replica (the same seed: see ``shared_schemas.client.seeded``) until its
deadline, the client's ``timeout``, when

- the replica vanishes: its token's deletion cancels the queries in flight to it at once
  (a killed replica's calls move on within a second, not after the timeout);
- a query gets zero replies (the route is gone; treated as an error, never as silence);
- an attempt gets no reply within ``FailoverPolicy.attempt_timeout_s`` (a hung replica): the
  replica is skipped for ``unhealthy_s``;
- the reply is ``overloaded``, ``not_ready`` or ``timeout``: that replica is left alone for
  the retry-after hint of its error reply (``keys.retry_after_from_encoding``).

With no replica discovered, calls go to the shared key ``sampler_key(op)`` (any replica).
Other errors (invalid arguments, auth) are raised at once.
"""

from __future__ import annotations

import json
import random
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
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
from shared_schemas.client import M, SamplerClientBase, SamplerError, seeded

# Zenoh's own error reply when a query's timeout passes before any queryable answered.
_ZENOH_TIMEOUT = "Timeout"


def client_config(endpoint: str | list[str], mode: str = "client") -> zenoh.Config:
    endpoints = [endpoint] if isinstance(endpoint, str) else list(endpoint)
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps(endpoints))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


@dataclass(frozen=True)
class FailoverPolicy:
    """How a call finds a replica that answers within its deadline (the client's timeout)."""

    # An attempt with another replica to fall back on is given up after this long, or
    # `slow_factor` times the operation's recent latency if that is longer (long requests are
    # not cut short); the last replica standing gets the rest of the deadline.
    attempt_timeout_s: float = 10.0
    slow_factor: float = 4.0
    # a replica that let an attempt time out without a word is skipped this long (hung)
    unhealthy_s: float = 10.0
    # a replica whose key got zero replies is skipped this long unless its token comes back
    vanished_s: float = 2.0
    # overloaded / not_ready / timeout replies: the hint, or this default, capped
    default_retry_after_s: float = 0.25
    max_retry_after_s: float = 5.0
    # latency estimates fade with this half-life, so a replica once slow gets probed again
    latency_halflife_s: float = 10.0
    # with nothing discovered, the pause between tries of the shared key
    idle_poll_s: float = 0.25


@dataclass
class FailoverStats:
    """Counts over the client's life (what the fault tests and `dimsam bench cluster` read)."""

    calls: int = 0
    attempts: int = 0
    retries: int = 0
    vanished: int = 0  # attempts cancelled by their replica's liveliness deletion
    zero_replies: int = 0
    hung: int = 0  # attempts that timed out without a reply
    backoffs: int = 0  # overloaded / not_ready / timeout replies

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class _Attempt:
    """One query in flight to one replica; the liveliness callback cancels it."""

    __slots__ = ("outcome", "token", "vanished")

    def __init__(self) -> None:
        self.token = zenoh.CancellationToken()
        self.vanished = False
        # why it ended without an answer: "silent" (no reply in time) or "zero" (no route)
        self.outcome: str | None = None


@dataclass
class _Replica:
    rid: str
    outstanding: int = 0
    latency: dict[str, tuple[float, float]] = field(default_factory=dict)  # op -> (ewma, at)
    unhealthy_until: float = 0.0
    backoff_until: float = 0.0
    gone_until: float = 0.0
    attempts: set[_Attempt] = field(default_factory=set)

    def expected_s(self, op: str, now: float, halflife: float) -> float:
        ewma, at = self.latency.get(op, (0.0, now))
        return ewma * 0.5 ** ((now - at) / halflife)


class ZenohSamplerClient(SamplerClientBase):
    """``ZenohSamplerClient("tcp/127.0.0.1:7447", token=...)``; raises ``SamplerError``.

    ``timeout`` is each call's deadline, retries included; ``balance=False`` sends every call
    to the shared key (no discovery)."""

    def __init__(
        self,
        endpoint: str | list[str] = "tcp/127.0.0.1:7447",
        token: str | None = None,
        timeout: float = 60.0,
        object_type: str = "microwave",
        mode: str = "client",
        balance: bool = True,
        session: zenoh.Session | None = None,
        policy: FailoverPolicy | None = None,
        seed: int | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.token = token
        self.timeout = timeout
        self.object_type = object_type
        self.balance = balance
        self.policy = policy or FailoverPolicy()
        self.stats = FailoverStats()
        # ties between equally good replicas, and the seeds of unseeded requests
        self._rng = random.Random(seed)
        self._own_session = session is None
        if session is None:
            try:
                session = zenoh.open(client_config(endpoint, mode))
            except zenoh.ZError as exc:  # client mode fails fast when nothing listens
                raise SamplerError(ErrorCode.NOT_READY, f"cannot reach {endpoint}: {exc}") from exc
        self.session = session
        self._cond = threading.Condition()
        self._reps: dict[str, _Replica] = {}
        self._live: set[str] = set()
        self._live_events = 0
        self._last_event: dict[str, tuple[int, bool]] = {}  # rid -> (event number, put?)
        self._op_latency: dict[str, float] = {}
        self._discover_lock = threading.Lock()
        self._subs: list[Any] = []
        self._live_sub: Any = None
        if balance:
            self._live_sub = self.session.liveliness().declare_subscriber(
                keys.REPLICA_WILDCARD, self._on_liveliness, history=True
            )
        # attachment of the last successful reply: model_ms, queue_ms, batch_requests,
        # batch_rows, and the replica that answered ("replica", None for the shared key)
        self.last_reply_meta: dict[str, Any] = {}

    def close(self) -> None:
        for s in [*self._subs, self._live_sub]:
            if s is not None:
                s.undeclare()
        self._subs.clear()
        self._live_sub = None
        if self._own_session:
            self.session.close()

    def __enter__(self) -> ZenohSamplerClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- discovery --------------------------------------------------------------------------

    def _replica(self, rid: str) -> _Replica:
        rep = self._reps.get(rid)
        if rep is None:
            rep = self._reps[rid] = _Replica(rid)
        return rep

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        try:
            rid = keys.replica_id_from_key(str(sample.key_expr))
        except ValueError:
            return
        doomed: list[_Attempt] = []
        with self._cond:
            self._live_events += 1
            self._last_event[rid] = (self._live_events, sample.kind == zenoh.SampleKind.PUT)
            rep = self._replica(rid)
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add(rid)
                # a token declared again is a replica back (restarted, or its link restored)
                rep.gone_until = rep.unhealthy_until = 0.0
            else:
                self._live.discard(rid)
                doomed = list(rep.attempts)
                for a in doomed:
                    a.vanished = True
            self._cond.notify_all()
        for a in doomed:
            a.token.cancel()

    def replicas(self, refresh: bool = False, timeout: float = 1.0) -> list[str]:
        """Ready replicas (their liveliness tokens); ``refresh`` asks the network again."""
        if refresh or not self.balance:
            with self._discover_lock:
                with self._cond:
                    since = self._live_events
                found = keys.live_replica_ids(self.session, timeout)
                with self._cond:
                    # a token put or deleted during the get is newer than the get's answer
                    for rid, (seq, alive) in self._last_event.items():
                        if seq > since:
                            (found.add if alive else found.discard)(rid)
                    for rid in found:
                        self._replica(rid)
                    self._live = found
                    self._cond.notify_all()
        with self._cond:
            return sorted(self._live)

    def unhealthy(self) -> list[str]:
        """Replicas skipped now because an attempt on them timed out without a reply."""
        now = time.monotonic()
        with self._cond:
            return sorted(r.rid for r in self._reps.values() if r.unhealthy_until > now)

    def outstanding(self) -> dict[str, int]:
        """Requests this client has in flight, per replica."""
        with self._cond:
            return {r.rid: r.outstanding for r in self._reps.values() if r.outstanding}

    def _pick(self, op: str, tried: set[str], deadline: float) -> _Replica | None:
        """The replica for the next attempt (its outstanding count taken), or None for the
        shared key; waits while every live replica asked us to back off."""
        with self._cond:
            while True:
                now = time.monotonic()
                usable = [self._reps[r] for r in self._live if self._reps[r].gone_until <= now]
                healthy = [r for r in usable if r.unhealthy_until <= now]
                ready = [r for r in healthy if r.backoff_until <= now]
                pool = [r for r in ready if r.rid not in tried] or ready
                if not pool and not healthy and usable:
                    # every one of them hung lately: the least recently marked is the best bet
                    pool = [min(usable, key=lambda r: r.unhealthy_until)]
                if pool:
                    weights = [1.0 / self._expected_wait(r, op, now) for r in pool]
                    (best,) = self._rng.choices(pool, weights)
                    best.outstanding += 1
                    return best
                if not healthy:
                    return None
                # every healthy replica is backing off: wait for the first to be free again
                wake = min(r.backoff_until for r in healthy)
                if wake >= deadline:  # no time to wait it out: one last try on the soonest
                    last = min(healthy, key=lambda r: r.backoff_until)
                    last.outstanding += 1
                    return last
                self._cond.wait(wake - now)

    def _expected_wait(self, rep: _Replica, op: str, now: float) -> float:
        """(its outstanding calls + this one) x its recent latency; an unknown latency counts
        as 1 ms, so an unmeasured replica is likely to be probed."""
        expected = rep.expected_s(op, now, self.policy.latency_halflife_s) + 1e-3
        return (rep.outstanding + 1) * expected

    def _has_alternative(self, rep: _Replica) -> bool:
        now = time.monotonic()
        with self._cond:
            return any(
                r is not rep and r.gone_until <= now and r.unhealthy_until <= now
                for r in (self._reps[x] for x in self._live)
            )

    # --- calls ------------------------------------------------------------------------------

    def _attachment(self, timeout_s: float) -> bytes:
        # the replica drops work still queued when this attempt gives up on it
        att: dict[str, Any] = {"timeout_ms": max(1, int(timeout_s * 1000))}
        if self.token:
            att["token"] = self.token
        return json.dumps(att).encode()

    def query(
        self,
        key: str,
        payload: bytes | None,
        timeout: float | None = None,
        cancel: _Attempt | None = None,
    ) -> tuple[bytes, dict[str, Any]]:
        """One query, no retry: the first reply's payload and attachment, or SamplerError
        (TIMEOUT when nothing answered in time, NOT_READY on zero replies)."""
        timeout = self.timeout if timeout is None else timeout
        t0 = time.monotonic()
        timed_out = False
        replies = self.session.get(
            key,
            payload=payload,
            attachment=self._attachment(timeout),
            timeout=timeout,
            cancellation_token=cancel.token if cancel is not None else None,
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
                body = err.payload.to_bytes()
                if body.decode("utf-8", "replace").strip() == _ZENOH_TIMEOUT:
                    timed_out = True
                    break
                hint = keys.retry_after_from_encoding(str(err.encoding))
                raise SamplerError.from_envelope(body, retry_after_s=hint)
        if cancel is not None and cancel.vanished:
            raise SamplerError(ErrorCode.NOT_READY, f"the replica behind {key} vanished")
        if timed_out or time.monotonic() - t0 >= timeout * 0.99:
            if cancel is not None:
                cancel.outcome = "silent"
            raise SamplerError(ErrorCode.TIMEOUT, f"no reply on {key} within {timeout:.3g}s")
        if cancel is not None:
            cancel.outcome = "zero"
        raise SamplerError(
            ErrorCode.NOT_READY, f"no sampler replica answered on {key} (zero replies)"
        )

    def call(self, op: Operation, request: BaseModel | None, response: type[M]) -> M:
        if request is not None:
            with self._cond:  # random.Random is not thread-safe
                request = seeded(request, self._rng)
        payload = to_wire(request) if request is not None else None
        body = self._deliver(op.value, payload)
        try:
            return from_wire(response, body)
        except (ContractError, ValidationError) as exc:
            raise SamplerError(ErrorCode.MALFORMED_PAYLOAD, f"bad reply: {exc}") from exc

    def _deliver(self, op: str, payload: bytes | None) -> bytes:
        """The first good reply from any replica within the deadline (see the module doc)."""
        p = self.policy
        deadline = time.monotonic() + self.timeout
        tried: set[str] = set()
        last: SamplerError | None = None
        with self._cond:
            self.stats.calls += 1
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise last or SamplerError(ErrorCode.TIMEOUT, f"{op}: no reply in {self.timeout}s")
            rep = self._pick(op, tried, deadline) if self.balance else None
            if rep is None:
                key = keys.sampler_key(op)
                attempt_s = remaining
            else:
                key = keys.replica_sampler_key(rep.rid, op)
                attempt_s = remaining
                if self._has_alternative(rep):
                    typical = p.slow_factor * self._op_latency.get(op, 0.0)
                    attempt_s = min(remaining, max(p.attempt_timeout_s, typical))
                tried.add(rep.rid)
            attempt = _Attempt()
            t0 = time.monotonic()
            with self._cond:
                self.stats.attempts += 1
                if last is not None:
                    self.stats.retries += 1
                if rep is not None:
                    if rep.rid not in self._live:  # deleted between the pick and now
                        attempt.vanished = True
                        attempt.token.cancel()
                    rep.attempts.add(attempt)
            try:
                body, meta = self.query(key, payload, attempt_s, attempt)
                self._record(op, rep, time.monotonic() - t0)
                meta["replica"] = rep.rid if rep is not None else None
                self.last_reply_meta = meta
                return body
            except SamplerError as exc:
                if not exc.retryable:
                    raise
                last = exc
                self._after_failure(rep, exc, attempt)
            finally:
                if rep is not None:
                    with self._cond:
                        rep.outstanding -= 1
                        rep.attempts.discard(attempt)
                        self._cond.notify_all()

    def _record(self, op: str, rep: _Replica | None, elapsed: float) -> None:
        with self._cond:
            old = self._op_latency.get(op)
            self._op_latency[op] = elapsed if old is None else 0.8 * old + 0.2 * elapsed
            if rep is not None:
                now = time.monotonic()
                prev = rep.latency.get(op)
                est = (
                    elapsed if prev is None else 0.7 * rep.expected_s(op, now, 1e9) + 0.3 * elapsed
                )
                rep.latency[op] = (est, now)

    def _after_failure(self, rep: _Replica | None, exc: SamplerError, attempt: _Attempt) -> None:
        p = self.policy
        now = time.monotonic()
        rediscover = False
        with self._cond:
            if attempt.vanished:
                self.stats.vanished += 1
            elif attempt.outcome == "zero":
                self.stats.zero_replies += 1
                rediscover = True
                if rep is not None:
                    rep.gone_until = now + p.vanished_s
            elif attempt.outcome == "silent":
                self.stats.hung += 1
                if rep is not None:
                    rep.unhealthy_until = now + p.unhealthy_s
            else:  # overloaded / not_ready / the replica's own timeout: back off from it
                self.stats.backoffs += 1
                wait = (
                    exc.retry_after_s if exc.retry_after_s is not None else p.default_retry_after_s
                )
                if rep is not None:
                    rep.backoff_until = now + min(p.max_retry_after_s, wait)
        if rediscover and self.balance:
            self.replicas(refresh=True, timeout=0.5)
        if rep is None:
            # the shared key reached nobody (or a busy replica): pause before asking again
            with self._cond:
                pause = exc.retry_after_s if exc.retry_after_s is not None else p.idle_poll_s
                self._cond.wait(min(p.max_retry_after_s, pause))

    def wait_ready(self, timeout: float = 120.0, interval: float = 0.2) -> list[str]:
        """Block until at least one ready replica is discovered; returns their ids."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            reps = self.replicas(refresh=True, timeout=min(1.0, max(0.05, interval)))
            if reps:
                return reps
            with self._cond:
                self._cond.wait(interval)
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
