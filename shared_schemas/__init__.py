"""The wire contract shared by the sampler service and the planner client.

Only the standard library, numpy and pydantic are imported here (a test enforces it).
"""

from shared_schemas.dims import Limits, ModelDims
from shared_schemas.errors import (
    HTTP_STATUS,
    ContractError,
    ErrorCode,
    ErrorDetail,
    ErrorEnvelope,
    envelope_from_validation,
)
from shared_schemas.keys import API_VERSION
from shared_schemas.messages import (
    DOOR_CLASSIFIERS,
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
    LatentMessage,
    ModelInfo,
    ModelsResponse,
    PointCloudObservation,
    Request,
    SamplingOptions,
    TrajectorySamples,
)
from shared_schemas.operations import OPERATIONS, Operation, OperationSpec
from shared_schemas.tensor import decode_tensor, encode_tensor, pack_message, unpack_message
from shared_schemas.wire import BINARY_CONTENT_TYPE, from_wire, to_wire

CONTRACT_VERSION = API_VERSION

__all__ = [
    "API_VERSION",
    "BINARY_CONTENT_TYPE",
    "CONTRACT_VERSION",
    "DOOR_CLASSIFIERS",
    "HTTP_STATUS",
    "OPERATIONS",
    "ClassifyRequest",
    "ClassifyResponse",
    "CollisionRequest",
    "CollisionResponse",
    "ContractError",
    "DecodeRequest",
    "DecodeResponse",
    "DiffPushBackwardRequest",
    "DiffPushBidirectionalRequest",
    "DiffPushForwardRequest",
    "EncodeRequest",
    "EncodeResponse",
    "ErrorCode",
    "ErrorDetail",
    "ErrorEnvelope",
    "GuidanceTerm",
    "GuidedDiffPushRequest",
    "HealthResponse",
    "LatentMessage",
    "Limits",
    "ModelDims",
    "ModelInfo",
    "ModelsResponse",
    "Operation",
    "OperationSpec",
    "PointCloudObservation",
    "Request",
    "SamplingOptions",
    "TrajectorySamples",
    "decode_tensor",
    "encode_tensor",
    "envelope_from_validation",
    "from_wire",
    "pack_message",
    "to_wire",
    "unpack_message",
]
