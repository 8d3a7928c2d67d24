"""PushOutcome: shapes, the Gaussian rule probability, bundle calls and their errors."""

from __future__ import annotations

import math

import pytest
import torch

from services.models.bundle import ModelBundle
from services.models.door_frame import to_door
from services.models.outcome import OutcomeConfig, PushOutcome, rule_probability
from shared_schemas import ModelDims


def test_rule_probability_matches_the_normal_cdf() -> None:
    mu, std = torch.tensor([1.0, 1.0]), torch.tensor([0.1, 0.1])
    above = rule_probability(mu, std, ">", 1.1)
    assert torch.allclose(above, torch.full((2,), 1 - 0.5 * (1 + math.erf(1 / math.sqrt(2)))))
    assert torch.allclose(rule_probability(mu, std, "<", 1.1) + above, torch.ones(2))
    with pytest.raises(ValueError, match="comparison"):
        rule_probability(mu, std, "=", 1.0)


def test_forward_shapes_std_floor_and_roundtrip(tmp_path) -> None:
    torch.manual_seed(0)
    m = PushOutcome(OutcomeConfig(d_z=16, hidden=32, frame_hidden=16, min_std=0.02)).eval()
    z, q = torch.randn(5, 16), torch.randn(5, 8, 3)
    mu, std = m(z, q)
    assert mu.shape == (5,) and std.shape == (5,) and (std >= 0.02).all()
    # the retreat waypoint q_T is not executed, so it cannot change the prediction
    q2 = q.clone()
    q2[:, -1] += 1.0
    assert torch.equal(m(z, q2)[0], mu)
    with pytest.raises(ValueError, match="q must be"):
        m(z, torch.randn(5, 6, 3))
    m.save_pretrained(tmp_path / "outcome")
    back = PushOutcome.from_pretrained(tmp_path / "outcome")
    assert torch.equal(back(z, q)[0], mu)


def test_loss_prefers_the_true_outcome() -> None:
    torch.manual_seed(0)
    m = PushOutcome(OutcomeConfig(d_z=8, hidden=16, q_frame="world"))
    z, qf = torch.randn(4, 8), torch.randn(4, 7, 3)
    with torch.no_grad():
        mu, _ = m.forward_frame(z, qf)
        assert m.loss(z, qf, mu) < m.loss(z, qf, mu + 1.0)


def test_bundle_outcome_calls_and_errors() -> None:
    b = ModelBundle.random_init(ModelDims(d_z=16, n_points=64), seed=0)
    z, q = torch.randn(3, 16), torch.randn(3, 8, 3)
    mu, std = b.predict_outcome(z, q)
    assert mu.shape == (3,) and (std > 0).all()
    p = b.outcome_probability(z, q, "fully_open")
    assert ((p >= 0) & (p <= 1)).all()
    with pytest.raises(KeyError):
        b.outcome_probability(z, q, "ajar")
    with pytest.raises(ValueError, match="q must be"):
        b.predict_outcome(z, q[:2])
    with pytest.raises(ValueError, match="z1 must be"):
        b.predict_outcome(torch.randn(3, 15), q)
    del b.models["outcome"]
    with pytest.raises(ValueError, match="no push-outcome model"):
        b.predict_outcome(z, q)


def test_bundle_outcome_reads_q_in_the_frame_of_both_states() -> None:
    """With zT, q is read in DiffPush's door frame from (z1, zT), not the outcome model's
    own frame from z1 alone."""
    b = ModelBundle.random_init(ModelDims(d_z=16, n_points=64), seed=0)
    g = torch.Generator().manual_seed(1)
    z, zT, q = (
        torch.randn(3, 16, generator=g),
        torch.randn(3, 16, generator=g),
        torch.randn(3, 8, 3),
    )
    with torch.no_grad():
        frame = b.diffpush.predict_frame(z, zT)
        want = b.outcome.forward_frame(z, to_door(q[:, :7], frame))
        mu, std = b.predict_outcome(z, q, zT)
        own = b.predict_outcome(z, q)
    assert torch.allclose(mu, want[0]) and torch.allclose(std, want[1])
    assert not torch.allclose(mu, own[0])
    with pytest.raises(ValueError, match="frame_latents must be"):
        b.predict_outcome(z, q, torch.randn(3, 15))
    with pytest.raises(ValueError, match="frame_latents has 2 rows"):
        b.predict_outcome(z, q, zT[:2])
    # several other observations [B, V, d_z] (second views): all join the frame
    zb = torch.randn(3, 16, generator=g)
    with torch.no_grad():
        frame = b.diffpush.predict_frame(z, None, torch.stack([zT, zb], 1))
        want = b.outcome.forward_frame(z, to_door(q[:, :7], frame))
        mu2, _ = b.predict_outcome(z, q, torch.stack([zT, zb], 1))
    assert torch.allclose(mu2, want[0]) and not torch.allclose(mu2, mu)
    with pytest.raises(ValueError, match="V>0"):
        b.predict_outcome(z, q, torch.randn(3, 0, 16))


def test_initial_views_pool_their_predictions() -> None:
    b = ModelBundle.random_init(ModelDims(d_z=16, n_points=64), seed=0)
    g = torch.Generator().manual_seed(2)
    z, zb, zT = (torch.randn(3, 16, generator=g) for _ in range(3))
    q = torch.randn(3, 8, 3, generator=g)
    with torch.no_grad():
        mu, std = b.predict_outcome(z, q, zT)
        # the same latent again: the same mixture, duplicated
        same = b.predict_outcome(z, q, zT, z[:, None])
        pooled = b.predict_outcome(z, q, zT, zb[:, None])
        qf = to_door(q[:, :7], b.diffpush.predict_frame(z, None, zT))
        m1, s1 = b.outcome.member_outputs(z, qf)
        m2, s2 = b.outcome.member_outputs(zb, qf)
        want = b.outcome.mixture(torch.cat([m1, m2]), torch.cat([s1, s2]))
    assert torch.allclose(same[0], mu, atol=1e-6) and torch.allclose(same[1], std, atol=1e-6)
    assert torch.allclose(pooled[0], want[0]) and torch.allclose(pooled[1], want[1])
    assert not torch.allclose(pooled[0], mu)
    with pytest.raises(ValueError, match="initial_views must be"):
        b.predict_outcome(z, q, zT, zb)
    with pytest.raises(ValueError, match="initial_views has 2 rows"):
        b.predict_outcome(z, q, zT, zb[:2, None])


def _sample(b, **kw):
    z = torch.randn(16, b.dims.d_z, generator=torch.Generator().manual_seed(3))
    g = [torch.Generator().manual_seed(i) for i in range(16)]
    zz, q = b.sample_trajectories("guided" if "zT" not in kw else "bidirectional", z,
                                  kw.pop("zT", None), g, steps=8, sampler="ddim", **kw)  # fmt: skip
    return z, q


def test_outcome_guidance_raises_the_predicted_goal_probability() -> None:
    torch.manual_seed(0)
    b = ModelBundle.random_init(ModelDims(d_z=16, n_points=64), seed=0)
    z, q0 = _sample(b, guidance=[("fully_open", 1.0)])
    _, q1 = _sample(b, guidance=[("fully_open", 1.0)], outcome_guidance=[("fully_open", 300.0)])
    p0 = b.outcome_probability(z, q0, "fully_open").mean()
    p1 = b.outcome_probability(z, q1, "fully_open").mean()
    assert p1 > 1.5 * p0  # an untrained model: small probabilities, but guidance doubles them
    # outcome guidance alone is a valid guided request
    _sample(b, outcome_guidance=[("fully_open", 1.0)])


def test_outcome_target_guidance_moves_predictions_towards_the_target() -> None:
    b = ModelBundle.random_init(ModelDims(d_z=16, n_points=64), seed=0)
    zT = torch.randn(16, 16, generator=torch.Generator().manual_seed(4))
    target = torch.full((16,), 1.2)
    z, q0 = _sample(b, zT=zT)
    _, q1 = _sample(b, zT=zT, outcome_target=(target, 30.0))
    e0 = (b.predict_outcome(z, q0)[0] - target).abs().mean()
    e1 = (b.predict_outcome(z, q1)[0] - target).abs().mean()
    assert e1 < e0
    with pytest.raises(ValueError, match="one angle per row"):
        _sample(b, zT=zT, outcome_target=(target[:3], 1.0))
    del b.models["outcome"]
    with pytest.raises(ValueError, match="push-outcome model"):
        _sample(b, guidance=[("fully_open", 1.0)], outcome_guidance=[("fully_open", 1.0)])


def test_outcome_guidance_reads_q_in_the_frame_the_mode_samples_in() -> None:
    """Guided sampling ignores a zT it is given (its q is in z_1's door frame), so outcome
    guidance must too: the gradient is the same with or without that zT, and differs in
    bidirectional mode, whose frame also uses zT."""
    b = ModelBundle.random_init(ModelDims(d_z=16, n_points=64), seed=0)
    assert b.diffpush.door_frame
    g = torch.Generator().manual_seed(5)
    z1, zT = torch.randn(4, 16, generator=g), torch.randn(4, 16, generator=g)
    x = torch.randn(4, 8, b.diffpush.x_dz + 3, generator=g)
    t, eps = torch.full((4,), 10), torch.randn(x.shape, generator=g)
    goals = [("fully_open", 1.0)]

    def grad(mode: str, zt: torch.Tensor | None) -> torch.Tensor:
        return b.outcome_guidance_fn(mode, z1, zt, goals)(x, t, eps)

    assert torch.equal(grad("guided", zT), grad("guided", None))
    assert not torch.allclose(grad("bidirectional", zT), grad("guided", None))
    assert b.diffpush.conditioning("guided", z1, zT) == (z1, None)
    with pytest.raises(ValueError, match="needs zT"):
        b.diffpush.conditioning("bidirectional", z1, None)
