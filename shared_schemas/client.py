"""The client side of the contract: one exception, and the request building every sampler
client shares (HTTP, Zenoh and in-process: the same methods on each).

It lives beside the messages so that the planner's clients (planner_client.clients) and the
service's in-process client (services.inprocess) implement one interface without importing
each other."""

from __future__ import annotations

import json
import random
from abc import ABC, abstractmethod
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

import numpy.typing as npt
from pydantic import BaseModel, ValidationError

from shared_schemas.errors import ErrorCode, ErrorEnvelope, envelope_from_validation
from shared_schemas.messages import (
    ClassifyResponse,
    CollisionResponse,
    DecodeResponse,
    EncodeResponse,
    GuidanceTerm,
    HealthResponse,
    ModelsResponse,
    TrajectorySamples,
)
from shared_schemas.operations import OPERATIONS, Operation


class SamplerError(RuntimeError):
    """A failed sampler call: ``code`` (shared_schemas.ErrorCode), ``message``, ``field``."""

    def __init__(
        self,
        code: ErrorCode | str,
        message: str,
        field: str | None = None,
        status: int | None = None,
        retry_after_s: float | None = None,
    ) -> None:
        try:
            self.code: ErrorCode | str = ErrorCode(code)
        except ValueError:
            self.code = str(code)
        self.message = message
        self.field = field
        self.status = status
        # the service's hint (HTTP Retry-After, Zenoh error encoding) for retryable codes
        self.retry_after_s = retry_after_s
        where = f" [{field}]" if field else ""
        super().__init__(f"{self.code}: {message}{where}")

    @property
    def retryable(self) -> bool:
        return self.code in (ErrorCode.OVERLOADED, ErrorCode.NOT_READY, ErrorCode.TIMEOUT)

    @classmethod
    def from_envelope(
        cls,
        payload: bytes | str | dict[str, Any],
        status: int | None = None,
        retry_after_s: float | None = None,
    ) -> SamplerError:
        """Parse an envelope; anything else becomes an INTERNAL error quoting the payload."""
        try:
            data = json.loads(payload) if isinstance(payload, bytes | str) else payload
            env = ErrorEnvelope.model_validate(data)
        except (ValueError, ValidationError, TypeError):
            text = payload if isinstance(payload, str) else repr(payload)[:300]
            code = (
                ErrorCode.TIMEOUT if text.strip().strip("b'\"") == "Timeout" else ErrorCode.INTERNAL
            )
            return cls(code, f"unexpected error reply: {text}", None, status, retry_after_s)
        return cls(env.error.code, env.error.message, env.error.field, status, retry_after_s)

    @classmethod
    def from_validation(cls, exc: ValidationError) -> SamplerError:
        env = envelope_from_validation(exc)
        return cls(env.error.code, env.error.message, env.error.field)


M = TypeVar("M", bound=BaseModel)
R = TypeVar("R", bound=BaseModel)


def seeded(request: R, rng: random.Random | None = None) -> R:
    """``request`` with a seed drawn now if it has a seed field left empty (None).

    A client that may send one request twice (a retry on another replica) seeds it first, so
    every replica draws the same samples: a retry can never change the answer."""
    if "seed" not in type(request).model_fields or getattr(request, "seed", None) is not None:
        return request
    seed = (rng or _SEEDS).randrange(2**63)
    return request.model_copy(update={"seed": seed})


_SEEDS = random.SystemRandom()
ArrayLike = npt.ArrayLike
GuidanceLike = GuidanceTerm | tuple[str, float] | dict[str, Any] | str


def _build(cls: type[M], **fields: Any) -> M:
    try:
        return cls.model_validate({k: v for k, v in fields.items() if v is not None})
    except ValidationError as exc:
        raise SamplerError.from_validation(exc) from exc


def _guidance(terms: Iterable[GuidanceLike]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for t in terms:
        if isinstance(t, GuidanceTerm):
            out.append(t.model_dump())
        elif isinstance(t, str):
            out.append({"classifier": t, "scale": 1.0})
        elif isinstance(t, tuple):
            out.append({"classifier": t[0], "scale": float(t[1])})
        else:
            out.append(dict(t))
    return out


class SamplerClientBase(ABC):
    """Subclasses implement ``call(op, request, response_cls)`` for their transport."""

    object_type: str = "microwave"
    # requests call_many keeps outstanding at once (network clients)
    max_in_flight: int = 8

    @abstractmethod
    def call(self, op: Operation, request: BaseModel | None, response: type[M]) -> M:
        """Send ``request`` for ``op`` and parse the reply as ``response``."""

    def encode(
        self, points: ArrayLike, object_type: str | None = None, mirror: bool = False
    ) -> EncodeResponse:
        """Latents of the cloud(s); `mirror` also returns the reflected clouds' latents
        (mirrored_latents), which the DiffPush calls take as z1_mirrored / zT_mirrored."""
        return self._send(
            Operation.ENCODE, EncodeResponse, points=points, object_type=object_type,
            mirror=mirror or None,
        )  # fmt: skip

    def decode(
        self,
        latents: ArrayLike,
        num_points: int = 2048,
        seed: int | None = None,
        object_type: str | None = None,
    ) -> DecodeResponse:
        return self._send(
            Operation.DECODE, DecodeResponse, latents=latents, num_points=num_points, seed=seed,
            object_type=object_type,
        )  # fmt: skip

    def call_many(self, op: Operation, requests: Sequence[BaseModel], response: type[M]) -> list[M]:
        """Send several requests of one operation and return their replies in order.

        Network clients keep up to ``max_in_flight`` of them outstanding, so the service's
        batcher can merge them into shared forward passes; the in-process client merges them
        itself. Seeded requests give the same replies whichever way they travel."""
        if len(requests) <= 1:
            return [self.call(op, r, response) for r in requests]
        workers = min(len(requests), max(1, self.max_in_flight))
        with ThreadPoolExecutor(workers, thread_name_prefix="dimsam-call") as pool:
            return list(pool.map(lambda r: self.call(op, r, response), requests))

    def sample_many(
        self, op: Operation, fields: Sequence[dict[str, Any]]
    ) -> list[TrajectorySamples]:
        """DiffPush requests of one operation, each given by its fields (the keyword arguments
        of forward / backward / bidirectional / guided), sent with ``call_many``."""
        if OPERATIONS[op].response is not TrajectorySamples:
            raise ValueError(f"{op.value} is not a DiffPush operation")
        return self.call_many(op, [self._request(op, f) for f in fields], TrajectorySamples)

    def _request(self, op: Operation, fields: dict[str, Any]) -> BaseModel:
        """The validated request of `op` (its class from shared_schemas.OPERATIONS) from
        keyword fields; None fields are left out, object_type defaults to the client's."""
        out = dict(fields)
        out["object_type"] = out.get("object_type") or self.object_type
        if "guidance" in out:
            out["guidance"] = _guidance(out["guidance"])
        cls = OPERATIONS[op].request
        assert cls is not None, f"{op.value} takes no request"
        return _build(cls, **out)

    def _send(self, op: Operation, response: type[M], **fields: Any) -> M:
        return self.call(op, self._request(op, fields), response)

    def forward(
        self,
        z1: ArrayLike,
        num_samples: int = 1,
        seed: int | None = None,
        steps: int | None = None,
        sampler: str = "ddpm",
        object_type: str | None = None,
        z1_mirrored: ArrayLike | None = None,
    ) -> TrajectorySamples:
        """p(q_1, z_2, ..., q_T | o, z_1); with `z1_mirrored` half the samples come from the
        mirrored reading (see GuidedDiffPushRequest.z1_mirrored)."""
        return self._send(
            Operation.DIFFPUSH_FORWARD,
            TrajectorySamples,
            z1=z1,
            z1_mirrored=z1_mirrored,
            num_samples=num_samples,
            seed=seed,
            steps=steps,
            sampler=sampler,
            object_type=object_type,
        )

    def backward(
        self,
        zT: ArrayLike,
        num_samples: int = 1,
        seed: int | None = None,
        steps: int | None = None,
        sampler: str = "ddpm",
        object_type: str | None = None,
        zT_mirrored: ArrayLike | None = None,
    ) -> TrajectorySamples:
        """p(z_1, q_1, ..., q_T | o, z_T)."""
        return self._send(
            Operation.DIFFPUSH_BACKWARD,
            TrajectorySamples,
            zT=zT,
            zT_mirrored=zT_mirrored,
            num_samples=num_samples,
            seed=seed,
            steps=steps,
            sampler=sampler,
            object_type=object_type,
        )

    def bidirectional(
        self,
        z1: ArrayLike,
        zT: ArrayLike,
        num_samples: int = 1,
        seed: int | None = None,
        steps: int | None = None,
        sampler: str = "ddpm",
        object_type: str | None = None,
        z1_mirrored: ArrayLike | None = None,
        zT_mirrored: ArrayLike | None = None,
        outcome_target: float | None = None,
        outcome_scale: float = 0.0,
        **views: ArrayLike | None,
    ) -> TrajectorySamples:
        """p(q_1, z_2, ..., q_{T-1} | o, z_1, z_T); the mirrored readings go together.
        ``outcome_target`` (rad) with ``outcome_scale`` > 0 guides the waypoints towards pushes
        the outcome model expects to end there; ``views``: frame_latents, initial_views and
        their *_mirrored readings (other observations, see the request's fields)."""
        return self._send(
            Operation.DIFFPUSH_BIDIRECTIONAL,
            TrajectorySamples,
            z1=z1,
            zT=zT,
            z1_mirrored=z1_mirrored,
            zT_mirrored=zT_mirrored,
            outcome_target=outcome_target,
            outcome_scale=outcome_scale or None,
            **views,
            num_samples=num_samples,
            seed=seed,
            steps=steps,
            sampler=sampler,
            object_type=object_type,
        )

    def guided(
        self,
        z1: ArrayLike,
        guidance: Sequence[GuidanceLike],
        num_samples: int = 1,
        seed: int | None = None,
        steps: int | None = None,
        sampler: str = "ddpm",
        object_type: str | None = None,
        outcome_scale: float = 0.0,
        z1_mirrored: ArrayLike | None = None,
        **views: ArrayLike | None,
    ) -> TrajectorySamples:
        """p(... | o, z_1, c(z_T) = True) for each (classifier, scale) in ``guidance``;
        ``outcome_scale`` > 0 also guides the waypoints by the service's push-outcome model;
        ``z1_mirrored`` (encode(..., mirror=True)) draws half the samples from the mirrored
        reading and predicts every sample's outcome from both; ``views``: frame_latents,
        initial_views and their *_mirrored readings (see the request's fields)."""
        return self._send(
            Operation.DIFFPUSH_GUIDED,
            TrajectorySamples,
            z1=z1,
            z1_mirrored=z1_mirrored,
            guidance=guidance,
            num_samples=num_samples,
            seed=seed,
            steps=steps,
            sampler=sampler,
            object_type=object_type,
            outcome_scale=outcome_scale,
            **views,
        )

    def classify(
        self,
        latents: ArrayLike,
        classifiers: Sequence[str] | None = None,
        object_type: str | None = None,
    ) -> ClassifyResponse:
        names = list(classifiers) if classifiers is not None else None
        return self._send(
            Operation.CLASSIFY, ClassifyResponse, latents=latents, classifiers=names,
            object_type=object_type,
        )  # fmt: skip

    def collision(
        self,
        latents: ArrayLike,
        obstacle_pose: ArrayLike,
        obstacle_size: ArrayLike,
        object_type: str | None = None,
        frame_latents: ArrayLike | None = None,
    ) -> CollisionResponse:
        """`frame_latents`: the observation each latent's door frame is read from (a
        predicted state's observed state); None: each latent's own."""
        return self._send(
            Operation.COLLISION, CollisionResponse, latents=latents, obstacle_pose=obstacle_pose,
            obstacle_size=obstacle_size, object_type=object_type, frame_latents=frame_latents,
        )  # fmt: skip

    def models(self) -> ModelsResponse:
        return self.call(Operation.MODELS, None, ModelsResponse)

    def health(self) -> HealthResponse:
        return self.call(Operation.HEALTH, None, HealthResponse)
