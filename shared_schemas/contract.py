"""The exact JSON Schema of every request, for the models and limits one service serves.

Pydantic's schema of the request models says what any service could accept; a running
service accepts less: latents of its own ``d_z``, its object types and classifier names, at
most its limits, mirrored readings only with a mirror plane, outcome guidance only with an
outcome model. ``request_schemas`` narrows the pydantic schema to exactly that, so a
generated request the schema allows is one the service answers (the OpenAPI served at
``/openapi.json`` uses it; the planner side may too, it needs no torch).
"""

from __future__ import annotations

import copy
from typing import Any

from pydantic import BaseModel, ConfigDict, Field
from pydantic.json_schema import models_json_schema

from shared_schemas.dims import Limits, ModelDims
from shared_schemas.fields import tensor_spec
from shared_schemas.messages import MAX_VIEWS, DiffPushBidirectionalRequest, Request

# Shortest server-side deadline a request may ask for (x-dimsam-timeout-ms). A deadline has to
# cover a batch's wait and a forward pass; below this it is answered with a 504 however idle
# the service is, so it is refused up front instead.
MIN_TIMEOUT_MS = 1000
# Longest one may ask for: a day. The service caps it at its own request_timeout_s, so a client
# need not know that setting; the bound only keeps the header a sane number.
MAX_TIMEOUT_MS = 86_400_000

_MIRRORED = ("z1_mirrored", "zT_mirrored", "frame_latents_mirrored", "initial_views_mirrored")


class ServedContract(BaseModel):
    """What one running service serves: the inputs of ``request_schemas``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    dims: ModelDims
    limits: Limits
    object_types: tuple[str, ...] = Field(min_length=1)
    classifiers: tuple[str, ...]
    mirror: bool = Field(description="a mirror plane is declared: mirrored readings served")
    outcome: bool = Field(description="a push-outcome model is loaded: outcome guidance served")


def size_ranges(dims: ModelDims, limits: Limits) -> dict[str, tuple[int, int]]:
    """(min, max) of each named dimension of the request tensors (see messages.TensorSpec)."""
    return {
        "d_z": (dims.d_z, dims.d_z),
        "points": (1, limits.max_points),
        "clouds": (1, limits.max_clouds),
        "latents": (1, limits.max_latents),
        "views": (1, MAX_VIEWS),
    }


TIMEOUT_HEADER_SCHEMA: dict[str, Any] = {
    "type": "integer",
    "minimum": MIN_TIMEOUT_MS,
    "maximum": MAX_TIMEOUT_MS,
}


def parse_timeout_ms(raw: str) -> int:
    """The x-dimsam-timeout-ms header's value (``TIMEOUT_HEADER_SCHEMA``), else ValueError."""
    text = raw.strip()
    value = int(text) if text.isascii() and text.isdigit() and len(text) <= 12 else None
    if value is None or not MIN_TIMEOUT_MS <= value <= MAX_TIMEOUT_MS:
        raise ValueError(
            f"must be a whole number of milliseconds in [{MIN_TIMEOUT_MS}, {MAX_TIMEOUT_MS}], "
            f"got {raw[:32]!r}"
        )
    return value


def timeout_header_ms(timeout_s: float) -> str:
    """The header a client with a ``timeout_s`` deadline sends: within the schema's bounds."""
    return str(min(MAX_TIMEOUT_MS, max(MIN_TIMEOUT_MS, int(timeout_s * 1000))))


def request_schemas(
    models: list[type[Request]], contract: ServedContract, ref_template: str
) -> dict[str, Any]:
    """JSON Schemas (``$defs``) of ``models`` and what they reference, narrowed to ``contract``."""
    _, top = models_json_schema([(m, "validation") for m in models], ref_template=ref_template)
    defs: dict[str, Any] = copy.deepcopy(top.get("$defs", {}))
    sizes = size_ranges(contract.dims, contract.limits)
    for model in models:
        schema = defs[model.__name__]
        props: dict[str, Any] = schema["properties"]
        for name, field in model.model_fields.items():
            spec = tensor_spec(field)
            if spec is None:
                continue
            exact = spec.json_schema(sizes)
            if not field.is_required():  # an optional tensor: null (or leaving it out) is None
                exact = {"anyOf": [*exact.get("anyOf", [exact]), {"type": "null"}]}
            if field.description:
                exact["description"] = field.description
            props[name] = exact
        props["object_type"] = {**props["object_type"], "enum": list(contract.object_types)}
        props["object_type"].pop("minLength", None)
        props["object_type"].pop("maxLength", None)
        _narrow_limits(schema, contract.limits)
        if "classifiers" in props:  # ClassifyRequest: names to evaluate
            names = props["classifiers"]["anyOf"][0]
            names["items"] = {"enum": list(contract.classifiers)}
        if "mirror" in props and not contract.mirror:
            props["mirror"] = {**props["mirror"], "enum": [False]}
        if not contract.mirror:
            for name in _MIRRORED:
                props.pop(name, None)
        else:
            _mirror_rules(schema)
        if "outcome_scale" in props:
            if not contract.outcome:
                props["outcome_scale"] = {**props["outcome_scale"], "maximum": 0.0}
            elif model is DiffPushBidirectionalRequest:
                schema["if"] = {
                    "properties": {"outcome_scale": {"exclusiveMinimum": 0}},
                    "required": ["outcome_scale"],
                }
                schema["then"] = {
                    "required": ["outcome_target"],
                    "properties": {"outcome_target": {"type": "number"}},
                }
        schema["required"] = [r for r in schema.get("required", []) if r in props]
    if "GuidanceTerm" in defs:
        term = defs["GuidanceTerm"]["properties"]
        term["classifier"] = {"enum": list(contract.classifiers), "title": "Classifier"}
    return defs


def _narrow_limits(schema: dict[str, Any], limits: Limits) -> None:
    props = schema["properties"]
    for name, most in (
        ("num_samples", limits.max_samples),
        ("num_points", limits.max_decode_points),
    ):
        if name in props:
            props[name] = {**props[name], "maximum": most}
            # a default past the limit is refused when left out: then it must be sent
            if props[name].get("default", 0) > most:
                del props[name]["default"]
                schema.setdefault("required", []).append(name)
    if "steps" in props:  # int | None: the integer branch
        steps = copy.deepcopy(props["steps"])
        for branch in steps.get("anyOf", []):
            if branch.get("type") == "integer":
                branch["maximum"] = limits.max_steps
        props["steps"] = steps


def _given(*names: str) -> dict[str, Any]:
    """Schema of "each of names is there and not null" (null is None: as good as left out)."""
    return {"required": list(names), "properties": {n: {"not": {"type": "null"}} for n in names}}


def _mirror_rules(schema: dict[str, Any]) -> None:
    """With a mirror plane: which mirrored readings go together (``_OtherViews.check``).

    Narrowed: other views with their mirrored readings (``frame_latents_mirrored`` with
    ``frame_latents`` and ``z1_mirrored``) are accepted but left out of the schema, which offers
    mirrored conditions without other views. "As many mirrored views as views" needs one
    branch per count, and schemathesis 4.32 cannot generate from that next to the other rules.
    """
    props = schema["properties"]
    rules: list[dict[str, Any]] = []
    if "zT_mirrored" in props and "z1_mirrored" in props:  # bidirectional: both or neither
        rules.append({"if": _given("z1_mirrored"), "then": _given("zT_mirrored")})
        rules.append({"if": _given("zT_mirrored"), "then": _given("z1_mirrored")})
    for own in ("frame_latents", "initial_views"):
        alt = f"{own}_mirrored"
        if props.pop(alt, None) is not None:
            rules.append({"not": _given(own, "z1_mirrored")})
    if rules:
        schema["allOf"] = rules
