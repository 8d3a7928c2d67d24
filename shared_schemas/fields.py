"""Pydantic field type for float32 arrays.

Accepts a numpy array (kept as is when already float32: no copy), nested JSON lists, or the
JSON form ``{"dtype", "shape", "data"}`` with ``data`` base64 of the little-endian buffer.
Serialises to nested lists in JSON mode; binary transports bypass JSON entirely
(see ``shared_schemas.wire``).
"""

from __future__ import annotations

import base64
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, get_args

import numpy as np
import numpy.typing as npt
from pydantic import BeforeValidator, GetCoreSchemaHandler, PlainSerializer, WithJsonSchema

FloatArray = npt.NDArray[np.float32]


def to_float32_array(value: Any) -> FloatArray:
    """Coerce ``value`` to a float32 ndarray; raises ValueError with a readable message."""
    return _as_float32(_as_array(value))


def _as_array(value: Any) -> npt.NDArray[Any]:
    """``value`` as a numeric array in the precision it came in (JSON lists: float64)."""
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
        # numpy would read true as 1.0 and "0.5" as 0.5; JSON numbers only (bool is an int)
        if not _numbers_only(value):
            raise ValueError("must be a (nested) list of numbers")
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError("must be a (nested) list of numbers with a regular shape") from exc
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"must be numeric, got dtype {arr.dtype}")
    return arr


def _as_float32(arr: npt.NDArray[Any]) -> FloatArray:
    if arr.dtype != np.float32:
        # values beyond float32's range become inf here and are rejected just below
        with np.errstate(over="ignore", invalid="ignore"):
            arr = arr.astype(np.float32)
    if not np.isfinite(arr).all():
        raise ValueError("contains NaN or Inf")
    return arr


def _numbers_only(value: Any) -> bool:
    if isinstance(value, list | tuple):
        if value and not isinstance(value[0], list | tuple):  # a row: one pass over it
            return all(type(x) in _NUMBER_TYPES for x in value)
        return all(_numbers_only(v) for v in value)
    return type(value) in _NUMBER_TYPES or isinstance(value, np.number)


# exact types: bool is a subclass of int, numpy scalars arrive from Python callers
_NUMBER_TYPES = (int, float, np.float32, np.float64, np.int32, np.int64)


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


# Smallest box extent (m) a request may give; exactly representable in float32, so a value the
# schema allows stays above it after the float32 cast (5e-324 would become 0).
MIN_POSITIVE = 1e-6

# Largest magnitude a request tensor may carry. Far beyond any metric coordinate or latent the
# encoder produces, and small enough that no forward pass overflows float32 (at float32's own
# limit, 3.4e38, the first matrix product already gives inf and the reply cannot be built).
VALUE_BOUND = 1e4

# One dimension of an accepted shape: a fixed size, or the name of a size range that the
# served contract resolves (``shared_schemas.contract.size_ranges``: d_z, clouds, ...).
Dim = int | str


@dataclass(frozen=True)
class TensorSpec:
    """The shapes and values one request tensor field accepts.

    Attached to a field as ``Annotated[Tensor, TensorSpec(...)]``: it checks the values
    (before the float32 cast, so that -10000.000000000002, past the bound, is not let in by
    rounding to -10000) and the served OpenAPI turns it into nested arrays with exact
    ``minItems`` / ``maxItems`` (see ``shared_schemas.contract``). Rank and fixed sizes are
    checked by each field's own validator, which also normalises the shape.
    """

    shapes: tuple[tuple[Dim, ...], ...]
    positive: bool = False  # box extents: >= MIN_POSITIVE instead of >= -VALUE_BOUND
    bound: float = VALUE_BOUND

    def __get_pydantic_core_schema__(self, source: Any, handler: GetCoreSchemaHandler) -> Any:
        # outermost: it sees the value as sent, before Tensor's own float32 conversion
        return BeforeValidator(self.convert).__get_pydantic_core_schema__(source, handler)

    def convert(self, value: Any) -> Any:
        """The float32 array of ``value``, after checking its values in their own precision."""
        if value is None:
            return value  # an optional field left empty
        arr = _as_array(value)
        if not np.isfinite(arr).all():
            raise ValueError("contains NaN or Inf")
        self.check_values(arr)
        return _as_float32(arr)

    def check_values(self, arr: npt.NDArray[Any]) -> None:
        """Raise ValueError when a value is outside what the schema declares."""
        if arr.size == 0:
            return  # emptiness is the shape validator's to report, with the shape
        dt = arr.dtype if arr.dtype.kind == "f" else np.dtype(np.float64)
        if self.positive and bool((arr < dt.type(MIN_POSITIVE)).any()):
            raise ValueError(f"values must be at least {MIN_POSITIVE:g}")
        if bool((np.abs(arr) > self.bound).any()):
            raise ValueError(f"values must lie within [-{self.bound:g}, {self.bound:g}]")

    def json_schema(self, sizes: Mapping[str, tuple[int, int]]) -> dict[str, Any]:
        """Nested-array JSON Schema of the accepted shapes, ``sizes`` resolving named dims."""
        number: dict[str, Any] = {"type": "number", "maximum": self.bound}
        if self.positive:
            number["minimum"] = MIN_POSITIVE
        else:
            number["minimum"] = -self.bound
        alternatives = []
        for shape in self.shapes:
            schema = number
            for dim in reversed(shape):
                lo, hi = (dim, dim) if isinstance(dim, int) else sizes[dim]
                schema = {"type": "array", "items": schema, "minItems": lo, "maxItems": hi}
            alternatives.append(schema)
        return alternatives[0] if len(alternatives) == 1 else {"anyOf": alternatives}


def tensor_spec(field: Any) -> TensorSpec | None:
    """The TensorSpec a pydantic ``FieldInfo`` carries, if any (``| None`` fields included)."""
    found = [m for m in field.metadata if isinstance(m, TensorSpec)]
    pending = [field.annotation]
    while pending and not found:  # an optional field keeps it inside its Union
        tp = pending.pop()
        found = [m for m in getattr(tp, "__metadata__", ()) if isinstance(m, TensorSpec)]
        pending.extend(get_args(tp))
    return found[0] if found else None


def _whole_number(value: Any) -> Any:
    # JSON Schema counts 2.0 as an integer; pydantic's strict mode would not
    if type(value) is float and value.is_integer():
        return int(value)
    return value


# On an int field of a request, after its bounds (``Annotated[int, Field(ge=1), WholeNumber]``:
# in that order the bounds stay in the JSON Schema): JSON integers, 2.0 included, but never
# true or "2", since requests are validated strictly (see SamplerService.parse).
WholeNumber = BeforeValidator(_whole_number)
