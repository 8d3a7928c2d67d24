"""Request building shared by the HTTP and Zenoh sampler clients (same methods on both)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable, Sequence
from typing import Any, TypeVar

import numpy.typing as npt
from pydantic import BaseModel, ValidationError

from planner_client.clients.errors import SamplerError
from shared_schemas import (
    ClassifyRequest,
    ClassifyResponse,
    CollisionRequest,
    CollisionResponse,
    DecodeRequest,
    DecodeResponse,
    DiffPushBackwardRequest,
    DiffPushBidirectionalRequest,
    DiffPushForwardRequest,
    EncodeRequest,
    EncodeResponse,
    GuidanceTerm,
    GuidedDiffPushRequest,
    HealthResponse,
    ModelsResponse,
    Operation,
    TrajectorySamples,
)

M = TypeVar("M", bound=BaseModel)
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

    @abstractmethod
    def call(self, op: Operation, request: BaseModel | None, response: type[M]) -> M:
        """Send ``request`` for ``op`` and parse the reply as ``response``."""

    def encode(
        self, points: ArrayLike, object_type: str | None = None, mirror: bool = False
    ) -> EncodeResponse:
        """Latents of the cloud(s); `mirror` also returns the reflected clouds' latents
        (mirrored_latents), which the DiffPush calls take as z1_mirrored / zT_mirrored."""
        req = _build(
            EncodeRequest,
            points=points,
            object_type=object_type or self.object_type,
            mirror=mirror or None,
        )
        return self.call(Operation.ENCODE, req, EncodeResponse)

    def decode(
        self,
        latents: ArrayLike,
        num_points: int = 2048,
        seed: int | None = None,
        object_type: str | None = None,
    ) -> DecodeResponse:
        req = _build(
            DecodeRequest,
            latents=latents,
            num_points=num_points,
            seed=seed,
            object_type=object_type or self.object_type,
        )
        return self.call(Operation.DECODE, req, DecodeResponse)

    def _sample(
        self, op: Operation, request_cls: type[BaseModel], **fields: Any
    ) -> TrajectorySamples:
        # One builder for the four DiffPush operations: they differ only in conditioning fields.
        fields["object_type"] = fields.get("object_type") or self.object_type
        return self.call(op, _build(request_cls, **fields), TrajectorySamples)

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
        return self._sample(
            Operation.DIFFPUSH_FORWARD,
            DiffPushForwardRequest,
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
        return self._sample(
            Operation.DIFFPUSH_BACKWARD,
            DiffPushBackwardRequest,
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
    ) -> TrajectorySamples:
        """p(q_1, z_2, ..., q_{T-1} | o, z_1, z_T); the mirrored readings go together."""
        return self._sample(
            Operation.DIFFPUSH_BIDIRECTIONAL,
            DiffPushBidirectionalRequest,
            z1=z1,
            zT=zT,
            z1_mirrored=z1_mirrored,
            zT_mirrored=zT_mirrored,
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
    ) -> TrajectorySamples:
        """p(... | o, z_1, c(z_T) = True) for each (classifier, scale) in ``guidance``;
        ``outcome_scale`` > 0 also guides the waypoints by the service's push-outcome model;
        ``z1_mirrored`` (encode(..., mirror=True)) draws half the samples from the mirrored
        reading and predicts every sample's outcome from both."""
        return self._sample(
            Operation.DIFFPUSH_GUIDED,
            GuidedDiffPushRequest,
            z1=z1,
            z1_mirrored=z1_mirrored,
            guidance=_guidance(guidance),
            num_samples=num_samples,
            seed=seed,
            steps=steps,
            sampler=sampler,
            object_type=object_type,
            outcome_scale=outcome_scale,
        )

    def classify(
        self,
        latents: ArrayLike,
        classifiers: Sequence[str] | None = None,
        object_type: str | None = None,
    ) -> ClassifyResponse:
        req = _build(
            ClassifyRequest,
            latents=latents,
            classifiers=list(classifiers) if classifiers is not None else None,
            object_type=object_type or self.object_type,
        )
        return self.call(Operation.CLASSIFY, req, ClassifyResponse)

    def collision(
        self,
        latents: ArrayLike,
        obstacle_pose: ArrayLike,
        obstacle_size: ArrayLike,
        object_type: str | None = None,
    ) -> CollisionResponse:
        req = _build(
            CollisionRequest,
            latents=latents,
            obstacle_pose=obstacle_pose,
            obstacle_size=obstacle_size,
            object_type=object_type or self.object_type,
        )
        return self.call(Operation.COLLISION, req, CollisionResponse)

    def models(self) -> ModelsResponse:
        return self.call(Operation.MODELS, None, ModelsResponse)

    def health(self) -> HealthResponse:
        return self.call(Operation.HEALTH, None, HealthResponse)
