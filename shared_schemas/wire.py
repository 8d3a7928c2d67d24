"""Pydantic models <-> binary messages (tensor fields travel as raw buffers, the rest as JSON)."""

from __future__ import annotations

from typing import Any, TypeVar

import numpy as np
from pydantic import BaseModel, ValidationError

from shared_schemas.errors import ContractError, ErrorCode, envelope_from_validation
from shared_schemas.tensor import pack_message, unpack_message

M = TypeVar("M", bound=BaseModel)

BINARY_CONTENT_TYPE = "application/x-dimsam-message"


def to_wire(model: BaseModel) -> bytes:
    """Pack a message: ndarray fields as tensors, everything else as JSON metadata."""
    tensors: dict[str, np.ndarray[Any, Any]] = {}
    meta: dict[str, Any] = {}
    for name in type(model).model_fields:
        value = getattr(model, name)
        if isinstance(value, np.ndarray):
            tensors[name] = value
    meta = model.model_dump(mode="json", exclude=set(tensors))
    return pack_message(meta, tensors)


def from_wire(cls: type[M], payload: bytes | bytearray | memoryview) -> M:
    """Unpack and validate; raises ContractError naming the field on any problem."""
    meta, tensors = unpack_message(payload)
    overlap = set(meta) & set(tensors)
    if overlap:
        raise ContractError(
            "field sent both as JSON and as tensor", sorted(overlap)[0], ErrorCode.MALFORMED_PAYLOAD
        )
    try:
        return cls.model_validate({**meta, **tensors})
    except ValidationError as exc:
        env = envelope_from_validation(exc)
        raise ContractError(env.error.message, env.error.field) from exc
