"""The fast backend computes what the reference modules compute (services/models/backend.py):
each component on the committed checkpoint within 1e-4, on untrained networks of other
shapes, seeded requests reproducible to the byte, and the dense maps following the weights."""

from __future__ import annotations

import pytest
import torch
from torch import Tensor

from services.models.backend import BACKENDS, check_backend
from services.models.bundle import MANIFEST, ModelBundle, default_repo_checkpoint
from services.models.temporal_unet import TemporalUnet, fast_mish
from tests.services.models.test_shipped_checkpoint import box_cloud, gens, push

CHECKPOINT = default_repo_checkpoint("microwave")
TOL = dict(atol=1e-4, rtol=0.0)
shipped = pytest.mark.skipif(
    not (CHECKPOINT / MANIFEST).exists(), reason=f"no committed checkpoint at {CHECKPOINT}"
)


@pytest.fixture(scope="module")
def bundle() -> ModelBundle:
    return ModelBundle.from_pretrained(CHECKPOINT)


def both(b: ModelBundle, fn) -> dict[str, list[Tensor]]:
    """fn(b) on each backend, as a list of tensors; the bundle is left on fast."""
    out = {}
    for name in BACKENDS:
        b.set_backend(name)
        r = fn(b)
        out[name] = [r] if isinstance(r, Tensor) else list(r)
    b.set_backend("fast")
    return out


def assert_same(out: dict[str, list[Tensor]]) -> None:
    for r, f in zip(out["reference"], out["fast"], strict=True):
        torch.testing.assert_close(f, r, **TOL)


def denoiser_outputs(b: ModelBundle, rows: int) -> Tensor:
    dp = b.diffpush
    g = torch.Generator().manual_seed(rows)
    x = torch.randn(rows, dp.cfg.horizon, dp.x_dz + dp.cfg.d_q, generator=g)
    t = torch.randint(0, dp.cfg.n_steps, (rows,), generator=g)
    with torch.no_grad():
        return torch.cat([dp.eps(x, t, dp.z_mask(rows, m1, mT, "cpu")) for m1, mT in
                          ((True, True), (True, False), (False, False))])  # fmt: skip


def clouds(n: int) -> Tensor:
    return torch.stack([box_cloud(s) for s in range(n)])


@shipped
@pytest.mark.parametrize("rows", [1, 5, 32])
def test_denoiser_matches_reference(bundle: ModelBundle, rows: int) -> None:
    assert_same(both(bundle, lambda b: denoiser_outputs(b, rows)))


@shipped
@pytest.mark.parametrize("n", [1, 2, 3])
def test_encoder_matches_reference(bundle: ModelBundle, n: int) -> None:
    # 1024 points: the encoder averages its 4 subsets of 512, batched on the fast backend up
    # to SUBSET_BATCH_ROWS rows (1 and 2 clouds), looped beyond
    assert_same(both(bundle, lambda b: b.encode(clouds(n))))


@shipped
def test_outcome_and_collision_match_reference(bundle: ModelBundle) -> None:
    z = bundle.encode(clouds(2))
    q = push(bundle).expand(2, -1, -1)
    pose = torch.tensor([[0.1, 0.3, 0.15, 0.3], [0.6, 0.3, 0.1, 0.0]])
    size = torch.tensor([[0.1, 0.1, 0.2], [0.08, 0.08, 0.15]])
    assert_same(both(bundle, lambda b: b.predict_outcome(z, q)))
    assert_same(both(bundle, lambda b: b.predict_outcome(z, q, initial_views=z[:, None])))
    assert_same(both(bundle, lambda b: b.collision(z, pose, size)))


@shipped
@pytest.mark.parametrize(
    "mode,kw",
    [
        ("bidirectional", {}),
        ("forward", {}),
        ("guided", {"guidance": [("fully_open", 2.0)], "outcome_guidance": [("fully_open", 1.0)]}),
    ],
)
def test_requests_match_reference(bundle: ModelBundle, mode: str, kw: dict) -> None:
    z1, zT = bundle.encode(clouds(4)).chunk(2)

    def request(b: ModelBundle) -> tuple[Tensor, Tensor]:
        return b.sample_trajectories(mode, z1, zT, gens(2), steps=10, sampler="ddim", **kw)  # type: ignore[arg-type]

    assert_same(both(bundle, request))


@shipped
@pytest.mark.parametrize("backend", BACKENDS)
def test_seeded_request_is_bit_reproducible(bundle: ModelBundle, backend: str) -> None:
    bundle.set_backend(backend)
    try:
        z = bundle.encode(clouds(2))
        runs = [
            bundle.sample_trajectories("bidirectional", z, z, gens(2), steps=5, sampler="ddim")
            for _ in range(2)
        ]
        again = bundle.encode(clouds(2))
    finally:
        bundle.set_backend("fast")
    for a, b in zip(*runs, strict=True):
        assert a.numpy().tobytes() == b.numpy().tobytes()
    assert z.numpy().tobytes() == again.numpy().tobytes()


@pytest.mark.parametrize("horizon,mults,cond", [(8, (1, 2, 4), 6), (16, (1, 2), 0), (4, (1,), 0)])
def test_untrained_unet_of_other_shapes_matches(horizon: int, mults: tuple, cond: int) -> None:
    torch.manual_seed(0)
    net = TemporalUnet(7, 5, dim=16, dim_mults=mults, cond_dim=cond, n_object_types=2).eval()
    b = 3
    x = torch.randn(b, horizon, 7)
    t, obj = torch.tensor([0, 10, 99]), torch.tensor([0, 1, 1])
    c = torch.randn(b, cond) if cond else None
    with torch.no_grad():
        net.backend = "reference"
        ref = net(x, t, obj, c)
        net.backend = "fast"
        torch.testing.assert_close(net(x, t, obj, c), ref, **TOL)


def test_dense_maps_follow_the_weights() -> None:
    torch.manual_seed(0)
    net = TemporalUnet(4, 4, dim=8, dim_mults=(1, 2)).eval()
    x, t, obj = torch.randn(2, 8, 4), torch.tensor([1, 2]), torch.zeros(2, dtype=torch.long)
    with torch.no_grad():
        net(x, t, obj)  # builds the fast form
        for p in net.parameters():
            p.mul_(1.5)  # in place, as an optimizer step
        fast = net(x, t, obj)
        net.backend = "reference"
        torch.testing.assert_close(fast, net(x, t, obj), **TOL)


def test_training_takes_the_modules() -> None:
    """Under autograd the fast backend runs the modules, so gradients reach every weight."""
    torch.manual_seed(0)
    net = TemporalUnet(4, 4, dim=8, dim_mults=(1, 2))
    assert net.backend == "fast"
    out = net(torch.randn(2, 8, 4), torch.tensor([1, 2]), torch.zeros(2, dtype=torch.long))
    out.square().sum().backward()
    assert all(p.grad is not None for p in net.parameters() if p.requires_grad)


def test_fast_mish_matches_mish() -> None:
    x = torch.cat([torch.linspace(-60.0, 60.0, 20001), torch.tensor([0.0, -0.0, 1e-8, -1e-8])])
    torch.testing.assert_close(fast_mish(x), torch.nn.functional.mish(x), atol=1e-5, rtol=1e-5)


def test_unknown_backend_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown backend"):
        check_backend("onnx")
    with pytest.raises(ValueError, match="unknown backend"):
        ModelBundle.random_init().set_backend("compiled")


def test_random_bundle_components_match() -> None:
    b = ModelBundle.random_init(size="small")
    pts = torch.randn(2, 600, 3) * 0.2  # more than n_points: the resampled path
    assert_same(both(b, lambda m: m.encode(pts)))
    z = torch.randn(2, b.dims.d_z)
    assert_same(both(b, lambda m: m.sample_trajectories("bidirectional", z, z, gens(2), 4, "ddim")))
    q = torch.randn(2, b.dims.horizon - 1, 3)
    assert_same(both(b, lambda m: m.predict_outcome(z, q)))
