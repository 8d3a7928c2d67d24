"""Pydantic field type for float32 arrays.

Accepts a numpy array (kept as is when already float32: no copy), nested JSON lists, or the
JSON form ``{"dtype", "shape", "data"}`` with ``data`` base64 of the little-endian buffer.
Serialises to nested lists in JSON mode; binary transports bypass JSON entirely
(see ``shared_schemas.wire``).
"""

from __future__ import annotations

import base64
from typing import Annotated, Any

import numpy as np
import numpy.typing as npt
from pydantic import BeforeValidator, PlainSerializer, WithJsonSchema

FloatArray = npt.NDArray[np.float32]


def to_float32_array(value: Any) -> FloatArray:
    """Coerce ``value`` to a float32 ndarray; raises ValueError with a readable message."""
    if isinstance(value, np.ndarray):
        arr = value
    elif isinstance(value, dict):
        try:
            raw = base64.b64decode(value["data"], validate=True)
            arr = np.frombuffer(raw, dtype=np.dtype(str(value["dtype"])).newbyteorder("<"))
            arr = arr.reshape([int(s) for s in value["shape"]])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"bad encoded tensor: {exc}") from exc
    else:
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError("must be a (nested) list of numbers with a regular shape") from exc
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"must be numeric, got dtype {arr.dtype}")
    if arr.dtype != np.float32:
        # values beyond float32's range become inf here and are rejected just below
        with np.errstate(over="ignore", invalid="ignore"):
            arr = arr.astype(np.float32)
    if not np.isfinite(arr).all():
        raise ValueError("contains NaN or Inf")
    return arr


def _serialise(arr: FloatArray) -> Any:
    return np.asarray(arr).tolist()


Tensor = Annotated[
    FloatArray,
    BeforeValidator(to_float32_array),
    PlainSerializer(_serialise, when_used="json"),
    WithJsonSchema(
        {
            "description": "float32 array as nested lists (row-major); binary transports send "
            "the tensor codec instead",
            "type": "array",
            "items": {},
        }
    ),
]
