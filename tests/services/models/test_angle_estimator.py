"""DoorAngleEstimator: starts as the encoder's reading, round trips, and backs read_angle."""

from __future__ import annotations

import pytest
import torch

from services.models.angle_estimator import DoorAngleEstimator
from services.models.bundle import ModelBundle
from shared_schemas import ModelDims


@pytest.fixture()
def bundle() -> ModelBundle:
    return ModelBundle.random_init(ModelDims(d_z=16, n_points=64), seed=0)


def _clouds(n: int = 3) -> torch.Tensor:
    return torch.randn(n, 64, 3, generator=torch.Generator().manual_seed(1)) * 0.2


def test_from_encoder_reads_what_the_encoder_head_reads(bundle: ModelBundle) -> None:
    x = _clouds()
    head = bundle.read_angle(x)  # no estimator yet: the encoder's head on z
    with torch.no_grad():
        assert torch.allclose(head, bundle.encoder.angle_head(bundle.encode(x)).squeeze(-1))
    est = DoorAngleEstimator.from_encoder(bundle.encoder).eval()
    assert est.frame_head is None and est.read(x).shape == (3,)
    assert torch.allclose(est.read(x), head, atol=1e-6)
    no_head = ModelBundle.random_init(ModelDims(d_z=16, n_points=64), seed=0).encoder
    no_head.angle_head = None
    with pytest.raises(ValueError, match="angle head"):
        DoorAngleEstimator.from_encoder(no_head)


def test_roundtrip_and_bundle_prefers_the_estimator(bundle: ModelBundle, tmp_path) -> None:
    est = DoorAngleEstimator.from_encoder(bundle.encoder)
    with torch.no_grad():
        for p in est.angle_head.parameters():  # type: ignore[union-attr]
            p.add_(0.1)  # now it reads differently from the encoder's head
    est.save_pretrained(tmp_path / "angle_estimator")
    loaded = DoorAngleEstimator.from_pretrained(tmp_path / "angle_estimator")
    x = _clouds()
    assert torch.equal(loaded.read(x), est.eval().read(x))
    before = bundle.read_angle(x)
    bundle.models["angle_estimator"] = loaded
    assert torch.equal(bundle.read_angle(x), loaded.read(x))
    assert not torch.allclose(bundle.read_angle(x), before)


@pytest.mark.parametrize("shape", [(0, 64, 3), (3, 64), (3, 64, 2)])
def test_read_angle_rejects_bad_clouds(bundle: ModelBundle, shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match="points"):
        bundle.read_angle(torch.zeros(shape))


def test_read_angle_reuses_given_latents(bundle: ModelBundle) -> None:
    x = _clouds()
    z = bundle.encode(x)
    assert torch.equal(bundle.read_angle(x, latents=z), bundle.read_angle(x))
    with pytest.raises(ValueError, match="latents"):
        bundle.read_angle(x, latents=z[:2])
