"""The served JSON Schemas say exactly what the request models (and their checks) accept."""

from __future__ import annotations

from typing import Any

import pytest
from pydantic import BaseModel, ValidationError

import shared_schemas as S
from shared_schemas import ContractError, Limits, ModelDims
from shared_schemas.contract import (
    MAX_TIMEOUT_MS,
    MIN_TIMEOUT_MS,
    TIMEOUT_HEADER_SCHEMA,
    ServedContract,
    parse_timeout_ms,
    request_schemas,
    timeout_header_ms,
)
from shared_schemas.fields import MIN_POSITIVE, VALUE_BOUND, TensorSpec

DIMS = ModelDims(d_z=4)
LIMITS = Limits(max_samples=4, max_steps=10, max_points=50, max_latents=3, max_decode_points=100)
REQUESTS = [s.request for s in S.OPERATIONS.values() if s.request is not None]


def contract(**kw: Any) -> ServedContract:
    base: dict[str, Any] = dict(
        dims=DIMS,
        limits=LIMITS,
        object_types=("microwave",),
        classifiers=S.DOOR_CLASSIFIERS,
        mirror=False,
        outcome=True,
    )
    return ServedContract(**{**base, **kw})


def schemas(**kw: Any) -> dict[str, Any]:
    return request_schemas(REQUESTS, contract(**kw), "#/$defs/{model}")


def test_tensor_spec_schema_resolves_named_sizes() -> None:
    spec = TensorSpec((("d_z",), ("rows", "d_z")))
    rank1, rank2 = spec.json_schema({"d_z": (4, 4), "rows": (1, 7)})["anyOf"]
    assert (rank1["minItems"], rank1["maxItems"]) == (4, 4)
    assert (rank2["minItems"], rank2["maxItems"]) == (1, 7)
    assert rank2["items"]["items"] == {"type": "number", "maximum": VALUE_BOUND, "minimum": -1e4}
    positive = TensorSpec(((3,),), positive=True).json_schema({})
    assert positive["items"]["minimum"] == MIN_POSITIVE and positive["maxItems"] == 3


def test_schemas_follow_the_served_model_and_limits() -> None:
    defs = schemas()
    fwd = defs["DiffPushForwardRequest"]["properties"]
    assert [b.get("maxItems") for b in fwd["z1"]["anyOf"]] == [DIMS.d_z, 1]
    assert fwd["num_samples"]["maximum"] == LIMITS.max_samples
    assert fwd["object_type"]["enum"] == ["microwave"]
    assert "z1_mirrored" not in fwd  # no mirror plane
    assert defs["EncodeRequest"]["properties"]["mirror"]["enum"] == [False]
    # num_points' default (2048) is past max_decode_points: refused when left out, so required
    assert "num_points" in defs["DecodeRequest"]["required"]
    roomy = request_schemas(REQUESTS, contract(limits=Limits()), "#/$defs/{model}")
    assert "num_points" not in roomy["DecodeRequest"].get("required", [])
    assert defs["GuidanceTerm"]["properties"]["classifier"]["enum"] == list(S.DOOR_CLASSIFIERS)
    bidi = defs["DiffPushBidirectionalRequest"]
    assert bidi["then"]["required"] == ["outcome_target"]
    no_outcome = schemas(outcome=False)["DiffPushBidirectionalRequest"]
    assert no_outcome["properties"]["outcome_scale"]["maximum"] == 0.0 and "if" not in no_outcome


jsonschema_rs = pytest.importorskip("jsonschema_rs")  # comes with schemathesis (dev extra)

Z = [0.5] * DIMS.d_z
CASES: list[tuple[type[BaseModel], dict[str, Any]]] = [
    (S.CollisionRequest, {"latents": Z, "obstacle_pose": [0] * 4, "obstacle_size": [1e-6] * 3}),
    (S.CollisionRequest, {"latents": Z, "obstacle_pose": [0] * 4, "obstacle_size": [5e-324] * 3}),
    (
        S.CollisionRequest,
        {"latents": [Z] * 3, "obstacle_pose": [[1e4] * 4], "obstacle_size": [1] * 3},
    ),
    (S.CollisionRequest, {"latents": [Z] * 4, "obstacle_pose": [0] * 4, "obstacle_size": [1] * 3}),
    (S.CollisionRequest, {"latents": [], "obstacle_pose": [0] * 4, "obstacle_size": [1] * 3}),
    (
        S.CollisionRequest,
        {"latents": Z, "obstacle_pose": [True, 0, 0, 0], "obstacle_size": [1] * 3},
    ),
    (S.ClassifyRequest, {"latents": [Z, [1e4 + 1] * 4]}),
    # past the bound by less than float32 resolves: still past it
    (S.ClassifyRequest, {"latents": [-10000.000000000002] * 4}),
    (S.ClassifyRequest, {"latents": [-10000.0] * 4}),
    (
        S.CollisionRequest,
        {"latents": Z, "obstacle_pose": [0] * 4, "obstacle_size": [9.99999e-7] * 3},
    ),
    (S.ClassifyRequest, {"latents": [Z, Z[:3]]}),
    (S.ClassifyRequest, {"latents": Z, "classifiers": None}),
    (S.ClassifyRequest, {"latents": Z, "classifiers": []}),
    (S.EncodeRequest, {"points": [[0.1, 0.2, 0.3]] * 50}),
    (S.EncodeRequest, {"points": [[0.1, 0.2, 0.3]] * 51}),
    (S.EncodeRequest, {"points": [[0.1, 0.2]]}),
    (S.DecodeRequest, {"latents": Z, "num_points": 100.0}),
    (S.DecodeRequest, {"latents": Z, "num_points": 101}),
    (S.DecodeRequest, {"latents": Z}),
    (S.DiffPushForwardRequest, {"z1": Z, "num_samples": 4, "steps": 10, "seed": 2**63 - 1}),
    (S.DiffPushForwardRequest, {"z1": Z, "seed": 2**63}),
    (S.DiffPushForwardRequest, {"z1": Z, "seed": True}),
    (S.DiffPushForwardRequest, {"z1": Z, "steps": "3"}),
    (S.DiffPushForwardRequest, {"z1": [Z, Z]}),
    (S.DiffPushForwardRequest, {"z1": [Z], "frame_latents": [Z]}),
    (S.DiffPushBidirectionalRequest, {"z1": Z, "zT": Z, "frame_latents": [Z] * 8}),
    (S.DiffPushBidirectionalRequest, {"z1": Z, "zT": Z, "frame_latents": [Z] * 9}),
    (S.DiffPushBidirectionalRequest, {"z1": Z, "zT": Z, "outcome_scale": 5e-324}),
    (S.DiffPushBidirectionalRequest, {"z1": Z, "zT": Z, "outcome_scale": 1, "outcome_target": 0}),
    (S.GuidedDiffPushRequest, {"z1": Z, "guidance": [{"classifier": "fully_open"}]}),
    (S.GuidedDiffPushRequest, {"z1": Z, "guidance": []}),
]


def _service_accepts(model: type[BaseModel], body: dict[str, Any]) -> bool:
    try:  # what SamplerService.parse and SamplingEngine.validate's model check do
        req = model.model_validate(body, strict=True)
        req.check(DIMS, LIMITS)  # type: ignore[attr-defined]
    except (ValidationError, ContractError):
        return False
    return True


@pytest.mark.parametrize(
    ("model", "body"), CASES, ids=[f"{m.__name__}-{i}" for i, (m, _) in enumerate(CASES)]
)
def test_schema_and_models_agree(model: type[BaseModel], body: dict[str, Any]) -> None:
    defs = schemas()
    validator = jsonschema_rs.validator_for({"$ref": f"#/$defs/{model.__name__}", "$defs": defs})
    assert validator.is_valid(body) == _service_accepts(model, body), body


def test_the_cases_cover_both_answers() -> None:
    answers = {_service_accepts(m, b) for m, b in CASES}
    assert answers == {True, False}


@pytest.mark.parametrize(
    ("raw", "ok"),
    [
        (str(MIN_TIMEOUT_MS), True),
        (f" {MAX_TIMEOUT_MS} ", True),
        (str(MIN_TIMEOUT_MS - 1), False),
        (str(MAX_TIMEOUT_MS + 1), False),
        ("5e-324", False),
        ("1500.0", False),
        ("+1500", False),
        ("\u0661\u0665\u0660\u0660", False),  # Arabic-Indic digits: isdigit, but no integer
        ("9" * 5000, False),
    ],
)
def test_timeout_header_bounds_are_the_schema_bounds(raw: str, ok: bool) -> None:
    validator = jsonschema_rs.validator_for(TIMEOUT_HEADER_SCHEMA)
    if ok:
        assert validator.is_valid(parse_timeout_ms(raw))
    else:
        with pytest.raises(ValueError, match="whole number of milliseconds"):
            parse_timeout_ms(raw)


def test_clients_send_a_header_within_the_bounds() -> None:
    assert timeout_header_ms(0.05) == str(MIN_TIMEOUT_MS)
    assert timeout_header_ms(30.0) == "30000"
    assert timeout_header_ms(1e9) == str(MAX_TIMEOUT_MS)


MIRRORED_CASES: list[dict[str, Any]] = [
    {"z1": Z, "zT": Z, "z1_mirrored": Z, "zT_mirrored": Z},
    {"z1": Z, "zT": Z, "z1_mirrored": Z},
    {"z1": Z, "zT": Z, "z1_mirrored": Z, "zT_mirrored": None},
    {"z1": Z, "zT": Z, "z1_mirrored": None, "zT_mirrored": None, "frame_latents": [Z, Z]},
    {"z1": Z, "zT": Z, "z1_mirrored": Z, "zT_mirrored": Z, "frame_latents": [Z, Z]},
    {"z1": Z, "zT": Z, "frame_latents": [Z], "frame_latents_mirrored": [Z]},
]
# accepted, but outside the (narrowed) schema: see contract._mirror_rules
NARROWED = {
    "z1": Z,
    "zT": Z,
    "z1_mirrored": Z,
    "zT_mirrored": Z,
    "initial_views": [Z, Z],
    "initial_views_mirrored": [Z, Z],
}


def test_mirror_plane_brings_the_mirrored_conditions_and_their_rules() -> None:
    bidi = schemas(mirror=True)["DiffPushBidirectionalRequest"]
    assert {"z1_mirrored", "zT_mirrored"} <= set(bidi["properties"])
    assert "frame_latents_mirrored" not in bidi["properties"]
    validator = jsonschema_rs.validator_for(
        {"$ref": "#/$defs/DiffPushBidirectionalRequest", "$defs": schemas(mirror=True)}
    )
    answers = []
    for body in MIRRORED_CASES:
        accepted = _service_accepts(S.DiffPushBidirectionalRequest, body)
        assert validator.is_valid(body) == accepted, body
        answers.append(accepted)
    assert set(answers) == {True, False}
    assert _service_accepts(S.DiffPushBidirectionalRequest, NARROWED)
    assert not validator.is_valid(NARROWED)
