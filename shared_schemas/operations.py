"""Every sampler-service operation, with its messages, HTTP path and Zenoh key in one place."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from pydantic import BaseModel

from shared_schemas import keys
from shared_schemas.messages import (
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
    GuidedDiffPushRequest,
    HealthResponse,
    ModelsResponse,
    TrajectorySamples,
)


class Operation(StrEnum):
    ENCODE = "encode"
    DECODE = "decode"
    DIFFPUSH_FORWARD = "diffpush/forward"
    DIFFPUSH_BACKWARD = "diffpush/backward"
    DIFFPUSH_BIDIRECTIONAL = "diffpush/bidirectional"
    DIFFPUSH_GUIDED = "diffpush/guided"
    CLASSIFY = "classify"
    COLLISION = "collision"
    MODELS = "models"
    HEALTH = "health"


@dataclass(frozen=True)
class OperationSpec:
    op: Operation
    request: type[BaseModel] | None
    response: type[BaseModel]
    summary: str

    @property
    def http_path(self) -> str:
        return f"/{keys.API_VERSION}/{self.op.value}"

    @property
    def zenoh_key(self) -> str:
        return keys.sampler_key(self.op.value)


OPERATIONS: dict[Operation, OperationSpec] = {
    spec.op: spec
    for spec in (
        OperationSpec(Operation.ENCODE, EncodeRequest, EncodeResponse, "Point clouds to latents"),
        OperationSpec(Operation.DECODE, DecodeRequest, DecodeResponse, "Latents to point clouds"),
        OperationSpec(
            Operation.DIFFPUSH_FORWARD, DiffPushForwardRequest, TrajectorySamples, "p(.. | z_1)"
        ),
        OperationSpec(
            Operation.DIFFPUSH_BACKWARD, DiffPushBackwardRequest, TrajectorySamples, "p(.. | z_T)"
        ),
        OperationSpec(
            Operation.DIFFPUSH_BIDIRECTIONAL,
            DiffPushBidirectionalRequest,
            TrajectorySamples,
            "p(.. | z_1, z_T)",
        ),
        OperationSpec(
            Operation.DIFFPUSH_GUIDED,
            GuidedDiffPushRequest,
            TrajectorySamples,
            "p(.. | z_1, c(z_T) = True) by classifier guidance",
        ),
        OperationSpec(
            Operation.CLASSIFY, ClassifyRequest, ClassifyResponse, "Door-state predicates"
        ),
        OperationSpec(
            Operation.COLLISION,
            CollisionRequest,
            CollisionResponse,
            "PairwiseCollision probability",
        ),
        OperationSpec(Operation.MODELS, None, ModelsResponse, "Served models and their dimensions"),
        OperationSpec(Operation.HEALTH, None, HealthResponse, "Liveness and readiness"),
    )
}
