"""Test-time reflection: reflect_x, the estimator's mirrored reading, the bundle's mirrored
encoding, and the training default's plane (the scene generator's, tests/sim)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from services.models.angle_estimator import DoorAngleEstimator
from services.models.bundle import ModelBundle
from services.models.mirror import reflect_x
from services.training.config import TrainConfig
from shared_schemas import ModelDims


def _bundle(plane: float | None) -> ModelBundle:
    b = ModelBundle.random_init(ModelDims(d_z=16, n_points=64), seed=0)
    b.encoder.cfg = dataclasses.replace(b.encoder.cfg, mirror_plane_x=plane)
    return b


def _clouds(n: int = 3) -> torch.Tensor:
    g = torch.Generator().manual_seed(1)
    return torch.randn(n, 64, 3, generator=g) * 0.2 + torch.tensor([0.05, 0.9, 0.6])


def test_reflect_x_is_an_involution_on_tensors_and_arrays() -> None:
    x = _clouds()
    r = reflect_x(x, 0.1)
    assert torch.allclose(r[..., 0], 0.2 - x[..., 0]) and torch.equal(r[..., 1:], x[..., 1:])
    assert torch.allclose(reflect_x(r, 0.1), x)
    a = x.numpy()
    assert np.allclose(reflect_x(a, 0.1), r.numpy()) and a is not reflect_x(a, 0.1)
    assert torch.equal(x, _clouds())  # the input is not modified
    with pytest.raises(ValueError, match="points"):
        reflect_x(torch.zeros(2, 4), 0.0)


def test_the_estimator_averages_the_reading_of_the_reflection() -> None:
    b = _bundle(0.02)
    est = DoorAngleEstimator.from_encoder(b.encoder, test_mirror=True).eval()
    plain = DoorAngleEstimator.from_encoder(b.encoder).eval()
    assert est.cfg.mirror_plane_x == 0.02 and not plain.cfg.test_mirror
    x = _clouds()
    expected = 0.5 * (plain.read(x) + plain.read(reflect_x(x, 0.02)))
    assert torch.allclose(est.read(x), expected, atol=1e-6)
    assert not torch.allclose(est.read(x), plain.read(x))
    # the reading of a cloud and of its reflection are the same reading
    assert torch.allclose(est.read(reflect_x(x, 0.02)), est.read(x), atol=1e-6)
    # training sees each cloud once, as given
    est.train()
    with torch.no_grad():
        assert torch.allclose(est(x), plain.train()(x), atol=1e-6)
    # a plane is needed
    with pytest.raises(ValueError, match="mirror_plane_x"):
        DoorAngleEstimator.from_encoder(_bundle(None).encoder, test_mirror=True)


def test_estimator_round_trip_keeps_the_mirror(tmp_path) -> None:
    est = DoorAngleEstimator.from_encoder(_bundle(0.0).encoder, test_mirror=True).eval()
    est.save_pretrained(tmp_path / "angle_estimator")
    loaded = DoorAngleEstimator.from_pretrained(tmp_path / "angle_estimator").eval()
    assert loaded.cfg.test_mirror and loaded.cfg.mirror_plane_x == 0.0
    assert torch.equal(loaded.read(_clouds()), est.read(_clouds()))


def test_bundle_encodes_the_reflection_only_with_a_declared_plane() -> None:
    b = _bundle(0.0)
    x = _clouds()
    assert b.mirror_plane_x == 0.0
    assert torch.allclose(b.encode_mirrored(x), b.encode(reflect_x(x, 0.0)))
    assert not torch.allclose(b.encode_mirrored(x), b.encode(x))
    with pytest.raises(ValueError, match="mirror plane"):
        _bundle(None).encode_mirrored(x)
    with pytest.raises(ValueError, match="points"):
        b.encode_mirrored(torch.zeros(3, 64))


def test_training_records_the_scene_generators_plane() -> None:
    from sim.scene import MICROWAVE_XY

    cfg = TrainConfig()
    assert cfg.mirror_plane_x == MICROWAVE_XY[0] and cfg.angle_test_mirror
