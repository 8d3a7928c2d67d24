from __future__ import annotations

import base64
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from pydantic import BaseModel, ValidationError

import shared_schemas as S
from shared_schemas import ContractError, Limits, ModelDims, envelope_from_validation
from shared_schemas.fields import VALUE_BOUND

DIMS = ModelDims(d_z=16)
finite = st.floats(-VALUE_BOUND, VALUE_BOUND, width=32)


def z(n: int = 16) -> np.ndarray:
    return np.linspace(-1, 1, n, dtype=np.float32)


def field_of(build) -> str | None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValidationError) as info:
        build()
    return envelope_from_validation(info.value).error.field


EXAMPLES: list[BaseModel] = [
    S.EncodeRequest(points=np.ones((2, 5, 3), np.float32)),
    S.DecodeRequest(latents=z(), num_points=64, seed=1),
    S.DiffPushForwardRequest(z1=z(), num_samples=3, seed=7, steps=10, sampler="ddim"),
    S.DiffPushBackwardRequest(zT=z(), object_type="microwave"),
    S.DiffPushBidirectionalRequest(z1=z(), zT=-z(), num_samples=2),
    S.GuidedDiffPushRequest(z1=z(), guidance=[S.GuidanceTerm(classifier="fully_closed", scale=2)]),
    S.ClassifyRequest(latents=np.stack([z(), z()]), classifiers=["fully_open"]),
    S.CollisionRequest(
        latents=z(), obstacle_pose=[0.1, 0, 0.2, 0.3], obstacle_size=[0.1, 0.1, 0.1]
    ),
    S.EncodeResponse(latents=np.zeros((1, 16), np.float32), model_version="1"),
    S.EncodeResponse(
        latents=np.zeros((1, 16), np.float32),
        model_version="1",
        mirrored_latents=np.ones((1, 16), np.float32),
        mirror_plane_x=0.0,
    ),
    S.EncodeResponse(
        latents=np.zeros((2, 16), np.float32),
        model_version="1",
        door_frames=np.arange(24, dtype=np.float32).reshape(2, 4, 3),
    ),
    S.EncodeRequest(points=np.zeros((2, 4, 3), np.float32), mirror=True),
    S.DiffPushBidirectionalRequest(z1=z(), zT=z(), z1_mirrored=z(), zT_mirrored=z()),
    S.TrajectorySamples(
        z=np.zeros((2, 8, 16), np.float32),
        q=np.zeros((2, 8, 3), np.float32),
        model_version="1",
        sampler="ddim",
        steps=50,
        seed=3,
        branches=["observed", "mirrored"],
        mirror_plane_x=0.0,
    ),
    S.TrajectorySamples(
        z=np.zeros((2, 8, 16), np.float32),
        q=np.zeros((2, 8, 3), np.float32),
        model_version="1",
        sampler="ddpm",
        steps=250,
        seed=None,
        final_probabilities={"fully_closed": [0.9, 0.2]},
    ),
    S.ClassifyResponse(probabilities={"a": [0.1]}, labels={"a": [False]}, model_version="x"),
    S.CollisionResponse(probability=[0.5], model_version="x"),
    S.ModelsResponse(
        models=[
            S.ModelInfo(
                name="enc",
                kind="encoder",
                version="1",
                checksum="ab",
                dims=DIMS,
                object_types=["microwave"],
            )
        ],
        dims=DIMS,
        classifiers=list(S.DOOR_CLASSIFIERS),
        samplers=["ddpm", "ddim"],
        default_steps=250,
    ),
    S.HealthResponse(status="ok", ready=True, version="0.1", device="cpu", uptime_s=1.5),
    S.PointCloudObservation(object_id="mw-1", points=np.zeros((4, 3), np.float32)),
    S.LatentMessage(object_id="mw-1", latent=z(), model_version="1"),
    S.ErrorEnvelope(error=S.ErrorDetail(code=S.ErrorCode.NOT_FOUND, message="no", field="x")),
]


def assert_same(a: BaseModel, b: BaseModel) -> None:
    assert type(a) is type(b)
    for name in type(a).model_fields:
        va, vb = getattr(a, name), getattr(b, name)
        if isinstance(va, np.ndarray):
            np.testing.assert_array_equal(va, vb)
        else:
            assert va == vb, name


@pytest.mark.parametrize("msg", EXAMPLES, ids=lambda m: type(m).__name__)
def test_json_and_binary_round_trips(msg: BaseModel) -> None:
    assert_same(msg, type(msg).model_validate_json(msg.model_dump_json()))
    assert_same(msg, S.from_wire(type(msg), S.to_wire(msg)))


def test_every_operation_has_models_paths_and_keys() -> None:
    assert set(S.Operation) == set(S.OPERATIONS)
    paths = {spec.http_path for spec in S.OPERATIONS.values()}
    keys = {spec.zenoh_key for spec in S.OPERATIONS.values()}
    assert len(paths) == len(keys) == len(S.Operation)
    assert (
        S.OPERATIONS[S.Operation.DIFFPUSH_GUIDED].zenoh_key == "dimsam/sampler/v1/diffpush/guided"
    )
    assert all(p.startswith("/v1/") for p in paths)


@settings(max_examples=30, deadline=None)
@given(
    hnp.arrays(
        np.float32, st.tuples(st.integers(1, 3), st.integers(1, 40), st.just(3)), elements=finite
    ),
    st.integers(0, 2**63 - 1),
)
def test_encode_request_round_trip_property(points: np.ndarray, seed: int) -> None:
    req = S.EncodeRequest(points=points)
    back = S.from_wire(S.EncodeRequest, S.to_wire(req))
    np.testing.assert_array_equal(back.points, points)
    via_json = S.EncodeRequest.model_validate_json(req.model_dump_json())
    np.testing.assert_array_equal(via_json.points, points)
    sampled = S.DiffPushForwardRequest(z1=points[0, :, 0], seed=seed)
    assert S.from_wire(S.DiffPushForwardRequest, S.to_wire(sampled)).seed == seed


def test_float32_input_is_not_copied() -> None:
    pts = np.ones((1, 8, 3), np.float32)
    assert S.EncodeRequest(points=pts).points is pts


def test_base64_tensor_form_is_accepted() -> None:
    arr = np.arange(12, dtype="<f4").reshape(4, 3)
    enc = {"dtype": "float32", "shape": [4, 3], "data": base64.b64encode(arr.tobytes()).decode()}
    np.testing.assert_array_equal(S.EncodeRequest(points=enc).points[0], arr)


@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda: S.EncodeRequest(points=[[1.0, 2.0]]), "points"),
        (lambda: S.EncodeRequest(points=np.zeros((0, 3))), "points"),
        (lambda: S.EncodeRequest(points=[[np.nan, 0, 0]]), "points"),
        (lambda: S.EncodeRequest(points=[[1, 2, 3], [1, 2]]), "points"),
        (lambda: S.EncodeRequest(points="abc"), "points"),
        (lambda: S.EncodeRequest(points=np.zeros((2, 2, 2, 3))), "points"),
        (lambda: S.DiffPushForwardRequest(z1=z(), num_samples=0), "num_samples"),
        (lambda: S.DiffPushForwardRequest(z1=z(), steps=0), "steps"),
        (lambda: S.DiffPushForwardRequest(z1=z(), sampler="euler"), "sampler"),
        (lambda: S.DiffPushForwardRequest(z1=z(), seed=-1), "seed"),
        (lambda: S.DiffPushForwardRequest(z1=np.zeros((2, 16))), "z1"),
        (lambda: S.DiffPushForwardRequest(z1=z(), bogus=1), "bogus"),
        (lambda: S.DiffPushBidirectionalRequest(z1=z()), "zT"),
        (lambda: S.GuidedDiffPushRequest(z1=z(), guidance=[]), "guidance"),
        (lambda: S.ClassifyRequest(latents=[[np.inf] * 16]), "latents"),
        (
            lambda: S.CollisionRequest(
                latents=z(), obstacle_pose=[0, 0, 0], obstacle_size=[1, 1, 1]
            ),
            "obstacle_pose",
        ),
        (
            lambda: S.CollisionRequest(
                latents=z(), obstacle_pose=[0, 0, 0, 0], obstacle_size=[1, 0, 1]
            ),
            "obstacle_size",
        ),
        (lambda: S.EncodeRequest(points=np.ones((1, 3)), object_type=""), "object_type"),
    ],
)
def test_bad_input_names_the_field(build, field: str) -> None:  # type: ignore[no-untyped-def]
    assert field_of(build) == field


def test_model_dependent_checks_name_the_field() -> None:
    limits = Limits(max_points=10, max_samples=4, max_steps=50, max_decode_points=100)
    cases = [
        (S.EncodeRequest(points=np.zeros((1, 11, 3))), "points"),
        (S.DiffPushForwardRequest(z1=np.zeros(15), num_samples=1), "z1"),
        (S.DiffPushBidirectionalRequest(z1=z(), zT=np.zeros(3)), "zT"),
        (S.DiffPushForwardRequest(z1=z(), num_samples=5), "num_samples"),
        (S.DiffPushForwardRequest(z1=z(), steps=51), "steps"),
        (S.DecodeRequest(latents=z(), num_points=101), "num_points"),
        (S.ClassifyRequest(latents=np.zeros((2, 4))), "latents"),
    ]
    for req, field in cases:
        with pytest.raises(ContractError) as info:
            req.check(DIMS, limits)
        assert info.value.field == field, type(req).__name__
        assert info.value.envelope().error.field == field
    S.DiffPushForwardRequest(z1=z(), num_samples=4, steps=50).check(DIMS, limits)


def test_collision_batch_mismatch() -> None:
    with pytest.raises(ValidationError, match="same batch size"):
        S.CollisionRequest(
            latents=np.zeros((2, 16)), obstacle_pose=np.zeros((3, 4)), obstacle_size=np.ones((2, 3))
        )


def test_collision_frame_latents_one_or_one_per_row() -> None:
    """frame_latents: one observation for every latent (repeated) or one per latent; any
    other row count, or another d_z, is refused naming the field."""
    kw = dict(latents=np.zeros((3, 16)), obstacle_pose=np.zeros(4), obstacle_size=np.ones(3))
    one = S.CollisionRequest(**kw, frame_latents=np.ones(16))
    assert one.frame_latents is not None and one.frame_latents.shape == (3, 16)
    assert S.CollisionRequest(**kw).frame_latents is None
    with pytest.raises(ValidationError, match="frame_latents"):
        S.CollisionRequest(**kw, frame_latents=np.zeros((2, 16)))
    with pytest.raises(ValidationError, match="frame_latents"):
        S.CollisionRequest(**kw, frame_latents=np.zeros((3, 8)))
    wide = dict(latents=np.zeros((1, 17)), obstacle_pose=np.zeros(4), obstacle_size=np.ones(3))
    with pytest.raises(ContractError) as info:
        S.CollisionRequest(**wide, frame_latents=np.zeros(17)).check(DIMS, Limits())
    assert info.value.field == "latents"


def test_wire_errors_name_fields() -> None:
    good = S.to_wire(S.DiffPushForwardRequest(z1=z(), num_samples=2))
    with pytest.raises(ContractError) as info:
        S.from_wire(S.DiffPushBidirectionalRequest, good)
    assert info.value.field == "zT"
    bad = S.pack_message({"num_samples": 2}, {"z1": np.array([np.nan] * 16, np.float32)})
    with pytest.raises(ContractError) as info:
        S.from_wire(S.DiffPushForwardRequest, bad)
    assert info.value.field == "z1"


def test_error_envelope_json_shape() -> None:
    env = ContractError("too big", "points").envelope()
    assert json.loads(env.model_dump_json()) == {
        "error": {"code": "invalid_argument", "message": "too big", "field": "points"}
    }


def test_keys() -> None:
    from shared_schemas import keys

    assert keys.obs_key("mw_1") == "dimsam/obs/mw_1/pointcloud"
    assert keys.latent_key("mw_1") == "dimsam/latent/mw_1"
    assert keys.object_id_from_obs_key("dimsam/obs/mw_1/pointcloud") == "mw_1"
    for bad in ["", "a/b", "a*", "x" * 200]:
        with pytest.raises(ValueError):
            keys.obs_key(bad)
