"""EBM baseline: counter-examples, the Gaussian prior, the split first layer, sampling frames."""

import pytest
import torch

from services.models.baselines.ebm import EBMConfig, EnergyModel

D_Z = 8
# the plain model the tests start from (world-frame q, uniform and local counter-examples, no
# prior); each test turns on what it checks
PLAIN = dict(
    q_frame="world",
    frame_uncertainty=False,
    uniform_negatives=0.5,
    batch_negatives=0.0,
    prior_negatives=0.0,
    local_sigmas=(0.3,),
    prior=False,
    dfo_iters=4,
)


def _model(**kw) -> EnergyModel:
    torch.manual_seed(0)
    return EnergyModel(EBMConfig(d_z=D_Z, hidden=16, n_negatives=16, **{**PLAIN, **kw}))


def test_energy_matches_the_concatenated_first_layer():
    m = _model()
    ctx = m.context(torch.randn(3, D_Z), torch.randn(3, D_Z))
    qn = torch.randn(3, 5, 21)
    c = ctx.unsqueeze(1).expand(-1, 5, -1)
    direct = m.net(torch.cat([c, qn], -1)).squeeze(-1)
    assert torch.allclose(m.energy(ctx, qn), direct, atol=1e-5)


def test_counter_example_shares_and_batch_negatives_come_from_other_rows():
    m = _model(uniform_negatives=0.25, batch_negatives=0.5, prior_negatives=0.0)
    pos = torch.arange(4, dtype=torch.float32)[:, None].expand(4, 21).clone() + 10.0
    neg = m.counter_examples(pos, torch.Generator().manual_seed(0))
    assert neg.shape == (4, 16, 21)
    batch = neg[:, 4:12]  # after 4 uniform ones
    for i in range(4):
        vals = batch[i, :, 0]
        assert set(vals.tolist()) <= {10.0, 11.0, 12.0, 13.0} - {10.0 + i}
    assert neg[:, :4].abs().max() <= m.cfg.bound


def test_shares_over_one_are_refused():
    m = _model(uniform_negatives=0.6, batch_negatives=0.6)
    with pytest.raises(ValueError, match="sum to <= 1"):
        m.counter_examples(torch.zeros(2, 21), None)


def test_prior_fits_the_training_pushes_and_seeds_the_search():
    m = _model(prior=True, prior_negatives=0.25)
    g = torch.Generator().manual_seed(1)
    q = torch.randn(4000, 7, 3, generator=g) * 0.5 + torch.linspace(-1, 1, 21).view(7, 3)
    m.fit_prior(q)
    x = m.prior_sample((4000,), torch.Generator().manual_seed(2))
    assert torch.allclose(x.mean(0), m.flat_norm(q).mean(0), atol=0.05)
    assert torch.allclose(x.std(0), m.flat_norm(q).std(0), atol=0.05)
    z = torch.randn(2, D_Z)
    out = m.sample(z, z, [torch.Generator().manual_seed(i) for i in range(2)], n_candidates=32)
    assert out.shape == (2, 7, 3) and torch.isfinite(out).all()


def test_fit_prior_needs_a_prior():
    with pytest.raises(ValueError, match="no prior"):
        _model().fit_prior(torch.zeros(4, 7, 3))


def test_sampling_is_seeded_and_door_frame_samples_are_world_points():
    m = _model(q_frame="door")
    z = torch.randn(2, D_Z)
    run = lambda: m.sample(z, z, [torch.Generator().manual_seed(i) for i in range(2)], 32, 3)  # noqa: E731
    a, b = run(), run()
    assert torch.equal(a, b)
    o, basis = m.predict_frame(z, z)
    # the search runs in door coordinates: mapping back recovers points within the bound
    local = torch.einsum("bji,btj->bti", basis, a - o[:, None])
    assert ((local - m.q_mean) / m.q_std).abs().max() <= m.cfg.bound + 1e-4
    with pytest.raises(ValueError, match="iters"):
        m.sample(z, z, [torch.Generator() for _ in range(2)], 8, 0)


def test_old_configs_load_without_prior_buffers(tmp_path):
    m = _model()
    m.save_pretrained(tmp_path / "ebm")
    back = EnergyModel.from_pretrained(tmp_path / "ebm")
    assert not back.has_prior and back.frame_head is None
    sa, sb = m.state_dict(), back.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_a_prior_model_round_trips_with_its_config(tmp_path):
    m = _model(prior=True, batch_negatives=0.25, local_sigmas=(0.05, 0.5), q_frame="door")
    m.fit_prior(torch.randn(64, 7, 3))
    m.save_pretrained(tmp_path / "ebm")
    back = EnergyModel.from_pretrained(tmp_path / "ebm")
    assert back.cfg == m.cfg and back.has_prior
    assert torch.equal(back.prior_chol, m.prior_chol)
    z = torch.randn(1, D_Z)
    g = lambda: [torch.Generator().manual_seed(3)]  # noqa: E731
    assert torch.equal(m.sample(z, z, g(), 16, 2), back.sample(z, z, g(), 16, 2))
