"""DoorAngleEstimator: starts as the encoder's reading, round trips, backs read_angle, and
calibrates its read-out."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from services.models.angle_estimator import DoorAngleEstimator, fit_calibration
from services.models.bundle import ModelBundle
from services.models.encoder import PointNet2Encoder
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


def test_from_encoder_takes_its_own_test_subsets(bundle: ModelBundle) -> None:
    est = DoorAngleEstimator.from_encoder(bundle.encoder, test_subsets=5).eval()
    assert est.cfg.test_subsets == 5 and bundle.encoder.cfg.test_subsets != 5
    big = torch.randn(2, 256, 3, generator=torch.Generator().manual_seed(2)) * 0.2
    # a cloud larger than n_points is read from its latent averaged over 5 fixed subsets
    with torch.no_grad():
        zs = [PointNet2Encoder.forward(est, est.resample(big, s), False) for s in range(5)]
        expected = est.angle_head(torch.stack(zs).mean(0)).squeeze(-1)  # type: ignore[misc]
        assert torch.allclose(est.read(big), expected, atol=1e-5)
    with pytest.raises(ValueError, match="test_subsets"):
        DoorAngleEstimator.from_encoder(bundle.encoder, test_subsets=0)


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


def test_calibration_maps_a_shrunk_read_out_back_and_round_trips(
    bundle: ModelBundle, tmp_path
) -> None:
    est = DoorAngleEstimator.from_encoder(bundle.encoder).eval()
    rng = np.random.default_rng(0)
    true = np.concatenate([np.zeros(200), rng.uniform(0, 1.57, 600), np.full(200, 1.57)])
    raw = 0.05 + 0.9 * true + rng.normal(0, 0.01, true.shape)  # shrunk towards the middle
    cal = est.with_calibration(raw, true, knots=20)
    assert cal.cfg.calibration_knots == 20 and est.cfg.calibration_knots == 0
    got = cal.calibrate(torch.tensor([0.05, 0.05 + 0.9 * 0.8, 0.05 + 0.9 * 1.57]))
    assert np.allclose(got.numpy(), [0.0, 0.8, 1.57], atol=0.03), got
    x = _clouds()
    assert torch.equal(cal.read_raw(x), est.read(x))  # same network
    assert torch.allclose(cal.read(x), cal.calibrate(est.read(x)))
    knots = cal.calib_angle.numpy()
    assert (np.diff(knots) >= 0).all() and (np.diff(cal.calib_raw.numpy()) > 0).all()
    d0 = est.save_pretrained(tmp_path / "raw")
    d1 = cal.save_pretrained(tmp_path / "cal")
    assert d0 != d1  # the map is in the weights file: another checksum, another version
    loaded = DoorAngleEstimator.from_pretrained(tmp_path / "cal")
    assert torch.equal(loaded.read(x), cal.read(x))
    again = loaded.with_calibration(raw, true, knots=8)  # refit from the raw read-out
    assert torch.equal(again.read_raw(x), est.read(x)) and again.cfg.calibration_knots == 8


@pytest.mark.parametrize(
    ("raw", "true", "match"),
    [
        (np.zeros(10), np.zeros(10), "pairs"),
        (np.zeros(100), np.zeros(99), "pairs"),
        (np.r_[np.zeros(99), np.nan], np.zeros(100), "finite"),
    ],
)
def test_fit_calibration_refuses_bad_input(raw, true, match) -> None:
    with pytest.raises(ValueError, match=match):
        fit_calibration(raw, true, knots=20)
