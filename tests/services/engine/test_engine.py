"""The engine on a random-init bundle: every operation, seeds, batching equivalence, loading."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from services.config import ServiceSettings
from services.engine.engine import SamplerEngine
from services.engine.loading import CheckpointNotFound, find_bundle_dirs, load_bundles
from services.models.bundle import ModelBundle
from shared_schemas import (
    ClassifyRequest,
    CollisionRequest,
    ContractError,
    DecodeRequest,
    DiffPushBackwardRequest,
    DiffPushBidirectionalRequest,
    DiffPushForwardRequest,
    EncodeRequest,
    ErrorCode,
    GuidedDiffPushRequest,
    ModelDims,
    Operation,
)

DIMS = ModelDims(d_z=32, n_points=128)
# Batched vs alone is NOT bitwise on CPU: one U-Net pass differs by <= ~1.2e-6 between batch
# sizes (oneDNN/BLAS kernels), and the untrained net amplifies that through a few large
# denoising steps to ~1e-3 (measured: 5 steps 1.2e-3..2.6e-3, 20 steps 8e-5..1.6e-4).
ATOL = 5e-3


@pytest.fixture(scope="module")
def engine() -> SamplerEngine:
    return SamplerEngine({"microwave": ModelBundle.random_init(DIMS, 0)})


@pytest.fixture(scope="module")
def z() -> np.ndarray:
    return np.random.default_rng(0).normal(size=DIMS.d_z).astype(np.float32)


def test_every_operation_shapes(engine: SamplerEngine, z: np.ndarray) -> None:
    d = DIMS
    enc = engine.run(
        Operation.ENCODE, EncodeRequest(points=np.random.default_rng(0).random((3, 64, 3)))
    )
    assert enc.latents.shape == (3, d.d_z)
    dec = engine.run(Operation.DECODE, DecodeRequest(latents=z, num_points=20, seed=1))
    assert dec.points.shape == (1, 20, 3)
    for op, req in [
        (Operation.DIFFPUSH_FORWARD, DiffPushForwardRequest(z1=z, num_samples=3, steps=3)),
        (Operation.DIFFPUSH_BACKWARD, DiffPushBackwardRequest(zT=z, num_samples=3, steps=3)),
        (
            Operation.DIFFPUSH_BIDIRECTIONAL,
            DiffPushBidirectionalRequest(z1=z, zT=z, num_samples=3, steps=3, sampler="ddim"),
        ),
    ]:
        out = engine.run(op, req)
        assert out.z.shape == (3, d.horizon, d.d_z) and out.q.shape == (3, d.horizon, d.d_q)
        assert out.steps == 3 and out.seed is not None  # unseeded: the drawn seed is reported
        if op == Operation.DIFFPUSH_BIDIRECTIONAL:
            # both states are known: the outcome is predicted in their joint door frame
            zs, qs = torch.from_numpy(out.z), torch.from_numpy(out.q)
            with torch.no_grad():
                want = engine.bundles["microwave"].predict_outcome(zs[:, 0], qs, zs[:, -1])[0]
            assert np.allclose(out.predicted_final_angle, want.numpy(), atol=1e-5)
    guided = engine.run(
        Operation.DIFFPUSH_GUIDED,
        GuidedDiffPushRequest.model_validate(
            {
                "z1": z,
                "guidance": [{"classifier": "fully_open", "scale": 2.0}],
                "steps": 3,
                "num_samples": 2,
                "seed": 4,
            }
        ),
    )
    assert guided.final_probabilities is not None
    assert len(guided.final_probabilities["fully_open"]) == 2
    # the bundle has a push-outcome model: every sample carries its predicted outcome, and
    # guided ones the goal's probability under it
    assert guided.predicted_final_angle is not None and len(guided.predicted_final_angle) == 2
    assert all(s > 0 for s in guided.predicted_final_std or [])
    p_open = (guided.outcome_probabilities or {})["fully_open"]
    assert len(p_open) == 2 and all(0 <= p <= 1 for p in p_open)
    # ... and its log, computed in the log domain (what to rank by: no rounding to 1.0)
    logp = (guided.outcome_log_probabilities or {})["fully_open"]
    assert np.allclose(np.exp(logp), p_open, atol=1e-6) and all(x <= 0 for x in logp)
    cls = engine.run(Operation.CLASSIFY, ClassifyRequest(latents=np.stack([z, z])))
    assert set(cls.probabilities) == {"fully_closed", "fully_open", "half_closed", "half_open"}
    assert all(len(v) == 2 for v in cls.labels.values())
    col = engine.run(
        Operation.COLLISION,
        CollisionRequest(latents=z, obstacle_pose=[0.5, 0, 0.3, 0], obstacle_size=[0.1, 0.1, 0.1]),
    )
    assert len(col.probability) == 1 and 0 <= col.probability[0] <= 1
    models = engine.models()
    assert models.dims == DIMS and models.default_steps == 250
    assert {m.name for m in models.models} >= {"encoder", "diffpush", "door_classifiers"}


def test_inpainted_conditions_are_exact(engine: SamplerEngine, z: np.ndarray) -> None:
    zt = -z
    out = engine.run(
        Operation.DIFFPUSH_BIDIRECTIONAL,
        DiffPushBidirectionalRequest(z1=z, zT=zt, num_samples=2, steps=3, seed=0),
    )
    np.testing.assert_array_equal(out.z[:, 0], np.broadcast_to(z, (2, DIMS.d_z)))
    np.testing.assert_array_equal(out.z[:, -1], np.broadcast_to(zt, (2, DIMS.d_z)))


def test_same_seed_same_samples_alone_or_batched(engine: SamplerEngine, z: np.ndarray) -> None:
    op = Operation.DIFFPUSH_BIDIRECTIONAL
    a = DiffPushBidirectionalRequest(z1=z, zT=z, num_samples=3, steps=6, seed=11)
    b = DiffPushBidirectionalRequest(z1=0.5 * z, zT=z, num_samples=5, steps=6, seed=99)
    alone_a, alone_b = engine.run(op, a), engine.run(op, b)
    again = engine.run(op, a)
    np.testing.assert_array_equal(alone_a.z, again.z)  # same batch: bitwise
    merged_b, merged_a = engine.execute(op, [b, a])
    np.testing.assert_allclose(merged_a.z, alone_a.z, atol=ATOL, rtol=1e-4)
    np.testing.assert_allclose(merged_a.q, alone_a.q, atol=ATOL, rtol=1e-4)
    np.testing.assert_allclose(merged_b.z, alone_b.z, atol=ATOL, rtol=1e-4)
    other = engine.run(
        op, DiffPushBidirectionalRequest(z1=z, zT=z, num_samples=3, steps=6, seed=12)
    )
    assert np.abs(other.z - alone_a.z).max() > 1e-3  # the seed matters


def test_decode_is_seeded_per_row(engine: SamplerEngine, z: np.ndarray) -> None:
    one = engine.run(
        Operation.DECODE, DecodeRequest(latents=np.stack([z, -z]), num_points=16, seed=3)
    )
    two = engine.run(
        Operation.DECODE, DecodeRequest(latents=np.stack([z, -z]), num_points=16, seed=3)
    )
    np.testing.assert_array_equal(one.points, two.points)


@pytest.mark.parametrize(
    ("op", "req", "field", "code"),
    [
        (
            Operation.CLASSIFY,
            ClassifyRequest(latents=np.zeros(5)),
            "latents",
            ErrorCode.INVALID_ARGUMENT,
        ),
        (
            Operation.CLASSIFY,
            ClassifyRequest(latents=np.zeros(32), classifiers=["fully_open", "ajar"]),
            "classifiers.1",
            ErrorCode.INVALID_ARGUMENT,
        ),
        (
            Operation.DIFFPUSH_FORWARD,
            DiffPushForwardRequest(z1=np.zeros(32), object_type="fridge"),
            "object_type",
            ErrorCode.NOT_FOUND,
        ),
        (
            Operation.DIFFPUSH_FORWARD,
            DiffPushForwardRequest(z1=np.zeros(32), num_samples=10_000),
            "num_samples",
            ErrorCode.INVALID_ARGUMENT,
        ),
        (
            Operation.DIFFPUSH_GUIDED,
            GuidedDiffPushRequest.model_validate(
                {"z1": np.zeros(32), "guidance": [{"classifier": "nope"}]}
            ),
            "guidance.0.classifier",
            ErrorCode.INVALID_ARGUMENT,
        ),
        (
            Operation.ENCODE,
            EncodeRequest(points=np.zeros((1, 20_000, 3))),
            "points",
            ErrorCode.INVALID_ARGUMENT,
        ),
    ],
)
def test_validation_names_the_field(
    engine: SamplerEngine, op: Operation, req: object, field: str, code: ErrorCode
) -> None:
    with pytest.raises(ContractError) as info:
        engine.validate(op, req)  # type: ignore[arg-type]
    assert info.value.field == field and info.value.code == code


def test_batch_keys_separate_incompatible_requests(engine: SamplerEngine, z: np.ndarray) -> None:
    op = Operation.DIFFPUSH_FORWARD
    k = engine.batch_key
    base = DiffPushForwardRequest(z1=z, steps=5)
    assert k(op, base) == k(op, DiffPushForwardRequest(z1=-z, steps=5, num_samples=4, seed=1))
    assert k(op, base) != k(op, DiffPushForwardRequest(z1=z, steps=6))
    assert k(op, base) != k(op, DiffPushForwardRequest(z1=z, steps=5, sampler="ddim"))
    assert engine.rows(op, DiffPushForwardRequest(z1=z, num_samples=7)) == 7


def test_warmup_runs(engine: SamplerEngine) -> None:
    engine.warmup(steps=1)


def test_missing_checkpoint_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(CheckpointNotFound, match="--random-init"):
        find_bundle_dirs(tmp_path / "nothing")
    with pytest.raises(CheckpointNotFound):
        load_bundles(ServiceSettings(checkpoints=tmp_path, device="cpu"))


def test_loads_saved_checkpoints_and_rejects_tampering(tmp_path: Path) -> None:
    src = ModelBundle.random_init(DIMS, 3)
    src.save_pretrained(tmp_path / "microwave")
    bundles, device = load_bundles(ServiceSettings(checkpoints=tmp_path, device="cpu"))
    assert list(bundles) == ["microwave"] and device.type == "cpu"
    assert bundles["microwave"].version == src.version
    # a single bundle directory works too
    bundles, _ = load_bundles(ServiceSettings(checkpoints=tmp_path / "microwave", device="cpu"))
    weights = tmp_path / "microwave" / "collision" / "model.safetensors"
    raw = bytearray(weights.read_bytes())
    raw[-1] ^= 0xFF
    weights.write_bytes(bytes(raw))
    with pytest.raises(Exception, match="sha256"):
        load_bundles(ServiceSettings(checkpoints=tmp_path, device="cpu"))
    manifest = json.loads((tmp_path / "microwave" / "manifest.json").read_text())
    assert manifest["object_type"] == "microwave"


def test_settings_from_env() -> None:
    s = ServiceSettings.from_env(
        {
            "DIMSAM_HTTP_PORT": "9000",
            "DIMSAM_API_TOKEN": "s3cret",
            "DIMSAM_MAX_BATCH": "8",
            "DIMSAM_MAX_DELAY_MS": "2.5",
            "DIMSAM_ZENOH_LISTEN": "tcp/127.0.0.1:1,tcp/127.0.0.1:2",
            "DIMSAM_BATCHING": "false",
            "DIMSAM_RANDOM_DIMS": '{"d_z": 16}',
        },
        max_batch=4,
    )
    assert s.http_port == 9000 and s.token == "s3cret" and s.max_batch == 4
    assert s.max_delay_ms == 2.5 and s.zenoh_listen == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    assert s.batching is False and s.random_dims.d_z == 16 and s.host == "127.0.0.1"
    assert "s3cret" not in repr(s)


def test_incomplete_checkpoint_is_refused(tmp_path: Path) -> None:
    ModelBundle.random_init(DIMS, 3).save_pretrained(tmp_path / "microwave")
    manifest_path = tmp_path / "microwave" / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["complete"] = False
    manifest_path.write_text(json.dumps(manifest))
    with pytest.raises(CheckpointNotFound, match="incomplete"):
        load_bundles(ServiceSettings(checkpoints=tmp_path, device="cpu"))


def test_outcome_guidance_over_the_contract(engine: SamplerEngine, z: np.ndarray) -> None:
    op = Operation.DIFFPUSH_GUIDED

    def req(scale: float) -> GuidedDiffPushRequest:
        return GuidedDiffPushRequest.model_validate(
            {"z1": z, "guidance": [{"classifier": "fully_open", "scale": 1.0}],
             "outcome_scale": scale, "steps": 3, "num_samples": 4, "seed": 5}
        )  # fmt: skip

    plain, guided = engine.run(op, req(0.0)), engine.run(op, req(300.0))
    assert not np.allclose(plain.q, guided.q)  # the waypoints moved
    p0 = np.mean((plain.outcome_probabilities or {})["fully_open"])
    p1 = np.mean((guided.outcome_probabilities or {})["fully_open"])
    assert p1 > p0
    # different outcome scales never share a forward pass
    assert engine.batch_key(op, req(0.0)) != engine.batch_key(op, req(1.0))
    bare = ModelBundle.random_init(DIMS, 0)
    del bare.models["outcome"]
    with pytest.raises(ContractError) as info:
        SamplerEngine({"microwave": bare}).validate(op, req(1.0))
    assert info.value.field == "outcome_scale"


def test_encode_returns_door_angles_per_request() -> None:
    """Encode answers the door angle of each cloud (read_angle: the estimator when present),
    split per request when requests share a forward pass."""
    import torch

    from services.models.angle_estimator import DoorAngleEstimator

    b = ModelBundle.random_init(DIMS, 0)
    eng = SamplerEngine({"microwave": b})
    rng = np.random.default_rng(3)
    reqs = [EncodeRequest(points=rng.random((n, 64, 3))) for n in (2, 1)]
    outs = eng.execute(Operation.ENCODE, reqs)
    for r, o in zip(reqs, outs, strict=True):
        want = b.read_angle(torch.from_numpy(r.points.astype(np.float32)))
        assert o.door_angles is not None and len(o.door_angles) == len(r.points)
        np.testing.assert_allclose(o.door_angles, want.numpy(), rtol=1e-5, atol=1e-6)
    est = DoorAngleEstimator.from_encoder(b.encoder)
    with torch.no_grad():
        for p in est.angle_head.parameters():  # type: ignore[union-attr]
            p.add_(0.1)
    b.models["angle_estimator"] = est.eval()
    o = eng.run(Operation.ENCODE, reqs[1])
    want = est.read(torch.from_numpy(reqs[1].points.astype(np.float32)))
    np.testing.assert_allclose(o.door_angles, want.numpy(), rtol=1e-5, atol=1e-6)
    b.encoder.angle_head = None
    del b.models["angle_estimator"]
    assert eng.run(Operation.ENCODE, reqs[1]).door_angles is None


def _mirror_engine(plane: float = 0.03) -> SamplerEngine:
    import dataclasses

    b = ModelBundle.random_init(DIMS, 0)
    b.encoder.cfg = dataclasses.replace(b.encoder.cfg, mirror_plane_x=plane)
    return SamplerEngine({"microwave": b})


def test_mirrored_readings_draw_half_the_samples_and_pool_outcomes() -> None:
    from services.models.mirror import reflect_x

    eng = _mirror_engine()
    b = eng.bundles["microwave"]
    assert eng.models().mirror_plane_x == 0.03
    pts = np.random.default_rng(4).random((2, 64, 3)).astype(np.float32)
    enc = eng.run(Operation.ENCODE, EncodeRequest(points=pts, mirror=True))
    assert enc.mirror_plane_x == 0.03 and enc.mirrored_latents is not None
    with torch.no_grad():
        want = b.encode(reflect_x(torch.from_numpy(pts), 0.03))
    np.testing.assert_allclose(enc.mirrored_latents, want.numpy(), atol=1e-5)
    assert eng.run(Operation.ENCODE, EncodeRequest(points=pts)).mirrored_latents is None
    z1, z1m = enc.latents[0], enc.mirrored_latents[0]

    def req(**kw: object) -> GuidedDiffPushRequest:
        return GuidedDiffPushRequest.model_validate(
            {
                "z1": z1,
                "guidance": [{"classifier": "fully_open", "scale": 2.0}],
                "steps": 3,
                "num_samples": 5,
                "seed": 7,
                "sampler": "ddim",
                **kw,
            }
        )

    plain = eng.run(Operation.DIFFPUSH_GUIDED, req())
    mir = eng.run(Operation.DIFFPUSH_GUIDED, req(z1_mirrored=z1m))
    assert plain.branches is None and plain.mirror_plane_x is None
    assert mir.branches == ["observed"] * 3 + ["mirrored"] * 2 and mir.mirror_plane_x == 0.03
    # observed rows: the plain request's (the same generators seed + i)
    np.testing.assert_allclose(mir.q[:3], plain.q[:3], atol=ATOL)
    # mirrored rows: drawn from z1_mirrored with generators seed + 3, seed + 4, q reflected back
    zs, qs = b.sample_trajectories(
        "guided",
        torch.from_numpy(np.stack([z1m, z1m])),
        None,
        [torch.Generator().manual_seed(7 + i) for i in (3, 4)],
        steps=3,
        sampler="ddim",
        guidance=[("fully_open", 2.0)],
    )
    assert np.array_equal(mir.z[3:, 0], np.stack([z1m, z1m]))  # inpainted exactly
    np.testing.assert_allclose(mir.z[3:], zs.detach().numpy(), atol=ATOL)
    np.testing.assert_allclose(mir.q[3:], reflect_x(qs.detach(), 0.03).numpy(), atol=ATOL)
    assert not np.allclose(mir.q[3:], plain.q[3:], atol=1e-3)
    # every sample's outcome: the mixture of both readings' predictions
    q_world = torch.from_numpy(mir.q)
    own = torch.from_numpy(np.stack([z1] * 3 + [z1m] * 2))
    alt = torch.from_numpy(np.stack([z1m] * 3 + [z1] * 2))
    q_own = torch.cat([q_world[:3], reflect_x(q_world[3:], 0.03)])
    with torch.no_grad():
        m1, s1 = b.predict_outcome(own, q_own)
        m2, s2 = b.predict_outcome(alt, reflect_x(q_own, 0.03))
        mu, _ = b.outcome.mixture(torch.stack([m1, m2]), torch.stack([s1, s2]))
    np.testing.assert_allclose(mir.predicted_final_angle, mu.numpy(), atol=1e-4)
    assert mir.outcome_probabilities is not None
    # one sample: drawn from the observed reading, its outcome still read twice
    one = eng.run(Operation.DIFFPUSH_GUIDED, req(z1_mirrored=z1m, num_samples=1))
    assert one.branches == ["observed"]
    np.testing.assert_allclose(one.q, plain.q[:1], atol=ATOL)
    assert not np.allclose(one.predicted_final_angle, plain.predicted_final_angle[:1])


def test_mirrored_bidirectional_and_backward() -> None:
    eng = _mirror_engine()
    rng = np.random.default_rng(5)
    z1, zT, z1m, zTm = (rng.normal(size=DIMS.d_z).astype(np.float32) for _ in range(4))
    out = eng.run(
        Operation.DIFFPUSH_BIDIRECTIONAL,
        DiffPushBidirectionalRequest(
            z1=z1, zT=zT, z1_mirrored=z1m, zT_mirrored=zTm, num_samples=4, steps=3, seed=1
        ),
    )
    assert out.branches == ["observed"] * 2 + ["mirrored"] * 2
    assert np.array_equal(out.z[:2, 0], np.stack([z1, z1]))
    assert np.array_equal(out.z[2:, -1], np.stack([zTm, zTm]))
    back = eng.run(
        Operation.DIFFPUSH_BACKWARD,
        DiffPushBackwardRequest(zT=zT, zT_mirrored=zTm, num_samples=3, steps=3, seed=1),
    )
    assert back.branches == ["observed"] * 2 + ["mirrored"]
    assert np.array_equal(back.z[2:, -1], zTm[None])
    # requests with and without mirrored readings never share a forward pass
    k = eng.batch_key
    op = Operation.DIFFPUSH_BACKWARD
    assert k(op, DiffPushBackwardRequest(zT=zT)) != k(
        op, DiffPushBackwardRequest(zT=zT, zT_mirrored=zTm)
    )


def test_mirrored_inputs_are_validated(engine: SamplerEngine, z: np.ndarray) -> None:
    # half a mirrored pair is refused, naming the missing field
    op = Operation.DIFFPUSH_BIDIRECTIONAL
    for given, missing in (("z1_mirrored", "zT_mirrored"), ("zT_mirrored", "z1_mirrored")):
        with pytest.raises(ContractError) as info:
            _mirror_engine().validate(op, DiffPushBidirectionalRequest(z1=z, zT=z, **{given: z}))
        assert info.value.field == missing
    # a checkpoint without a mirror plane refuses mirrored work, naming the field
    pts = np.random.default_rng(0).random((1, 64, 3))
    for op, req, field in [
        (Operation.ENCODE, EncodeRequest(points=pts, mirror=True), "mirror"),
        (Operation.DIFFPUSH_FORWARD, DiffPushForwardRequest(z1=z, z1_mirrored=z), "z1_mirrored"),
        (Operation.DIFFPUSH_BACKWARD, DiffPushBackwardRequest(zT=z, zT_mirrored=z), "zT_mirrored"),
    ]:
        with pytest.raises(ContractError) as info:
            engine.validate(op, req)
        assert info.value.field == field
    assert engine.models().mirror_plane_x is None
    # a wrong-sized mirrored latent names its field
    with pytest.raises(ContractError) as info:
        _mirror_engine().validate(
            Operation.DIFFPUSH_FORWARD, DiffPushForwardRequest(z1=z, z1_mirrored=z[:5])
        )
    assert info.value.field == "z1_mirrored"


def test_encode_returns_the_hinge_frame_read_from_each_latent(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Encode answers each latent's hinge frame (DiffPush's frame head): origin then the
    frame's orthonormal axes, split per request; none from a DiffPush without the head."""
    import torch

    b = ModelBundle.random_init(DIMS, 0)
    eng = SamplerEngine({"microwave": b})
    rng = np.random.default_rng(4)
    reqs = [EncodeRequest(points=rng.random((n, 64, 3))) for n in (2, 1)]
    outs = eng.execute(Operation.ENCODE, reqs)
    for r, o in zip(reqs, outs, strict=True):
        z = b.encode(torch.from_numpy(r.points.astype(np.float32)))
        with torch.no_grad():
            origin, basis = b.diffpush.predict_frame(z, None)
        assert o.door_frames is not None and o.door_frames.shape == (len(r.points), 4, 3)
        np.testing.assert_allclose(o.door_frames[:, 0], origin.numpy(), rtol=1e-5, atol=1e-6)
        axes = o.door_frames[:, 1:]
        np.testing.assert_allclose(axes, basis.transpose(1, 2).numpy(), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(
            axes @ axes.transpose(0, 2, 1), np.eye(3)[None].repeat(len(z), 0), atol=1e-5
        )
    monkeypatch.setattr(ModelBundle, "reads_frame", property(lambda self: False))
    assert eng.run(Operation.ENCODE, reqs[1]).door_frames is None
