"""DiffPush global conditioning (given z_1 / z_T also fed through the time embedding)."""

from __future__ import annotations

import torch

from services.models.diffpush import DiffPush, DiffPushConfig


def _cfg(global_cond: bool) -> DiffPushConfig:
    return DiffPushConfig(
        d_z=8, d_q=3, dim=8, dim_mults=(1, 2), n_steps=20, global_cond=global_cond
    )


def test_global_cond_changes_q_and_keeps_inpainting(tmp_path) -> None:
    torch.manual_seed(0)
    m = DiffPush(_cfg(True)).eval()
    assert m.net.cond_mlp is not None
    z1, zT = torch.randn(2, 8), torch.randn(2, 8)
    g = [torch.Generator().manual_seed(i) for i in range(2)]
    z, q = m.sample("bidirectional", z1, zT, g, steps=5, sampler="ddim")
    assert torch.equal(z[:, 0], z1) and torch.equal(z[:, -1], zT)
    # the conditioning vector reaches the network: same noise, other z_T -> other q
    g = [torch.Generator().manual_seed(i) for i in range(2)]
    _, q2 = m.sample("bidirectional", z1, zT + 1.0, g, steps=5, sampler="ddim")
    assert not torch.allclose(q, q2)
    loss = m.loss(torch.randn(4, 8, 8), torch.randn(4, 8, 3), torch.Generator().manual_seed(0))
    loss.backward()
    assert m.net.cond_mlp[0].weight.grad is not None
    m.save_pretrained(tmp_path / "dp")
    m2 = DiffPush.from_pretrained(tmp_path / "dp")
    assert m2.cfg.global_cond


def test_without_global_cond_has_no_extra_parameters() -> None:
    m = DiffPush(_cfg(False))
    assert m.net.cond_mlp is None
    assert not any("cond_mlp" in k for k in m.state_dict())


def test_pca_latent_space_roundtrip_and_whitening() -> None:
    torch.manual_seed(0)
    cfg = DiffPushConfig(d_z=16, d_q=3, dim=8, dim_mults=(1, 2), n_steps=20, z_pca_dims=4)
    m = DiffPush(cfg)
    assert m.x_dz == 4 and m.net.downs[0][0].b1.block[0].in_channels == 4 + 3 + 1
    # rank-4 latents: the 4 principal axes reconstruct them exactly
    z = torch.randn(200, 8, 4) @ torch.randn(4, 16) + torch.randn(16)
    q = torch.randn(200, 8, 3)
    m.set_normalizer(z, q)
    x = m.normalize(z, q)
    assert x.shape == (200, 8, 7)
    assert torch.allclose(x[..., :4].reshape(-1, 4).std(0), torch.ones(4), atol=1e-3)
    z2, q2 = m.unnormalize(x)
    assert torch.allclose(z2, z, atol=1e-3) and torch.allclose(q2, q, atol=1e-5)
    g = [torch.Generator().manual_seed(i) for i in range(3)]
    zs, qs = m.sample("bidirectional", z[:3, 0], z[:3, -1], g, steps=4, sampler="ddim")
    assert zs.shape == (3, 8, 16) and torch.equal(zs[:, 0], z[:3, 0])


def test_frame_latents_place_the_same_door_frame_samples_in_a_better_frame() -> None:
    """A second view changes only the frame the sampled door-frame q is placed in, not the
    diffusion: q_with = from_door(to_door(q_without, F(z1)), F(z1, z1b))."""
    from services.models.door_frame import from_door, to_door

    torch.manual_seed(0)
    cfg = DiffPushConfig(
        d_z=8, d_q=3, dim=8, dim_mults=(1, 2), n_steps=20, q_frame="door", frame_uncertainty=True
    )
    m = DiffPush(cfg).eval()
    z1, z1b = torch.randn(2, 8), torch.randn(2, 8)

    def gens():
        return [torch.Generator().manual_seed(i) for i in range(2)]

    with torch.no_grad():
        z, q = m.sample("forward", z1, None, gens(), steps=4, sampler="ddim")
        z2, q2 = m.sample("forward", z1, None, gens(), steps=4, sampler="ddim", frame_latents=z1b)
        want = from_door(to_door(q, m.predict_frame(z1, None)), m.predict_frame(z1, None, z1b))
    assert torch.equal(z, z2)
    assert torch.allclose(q2, want, atol=1e-5) and not torch.allclose(q, q2)


def test_several_frame_latents_combine_with_the_conditions() -> None:
    """frame_latents [B, V, d_z]: each of the V observations joins the frame estimate."""
    torch.manual_seed(0)
    cfg = DiffPushConfig(
        d_z=8, d_q=3, dim=8, dim_mults=(1, 2), n_steps=20, q_frame="door", frame_uncertainty=True
    )
    m = DiffPush(cfg).eval()
    z1, zT, a, b = (torch.randn(2, 8) for _ in range(4))
    with torch.no_grad():
        got = m.predict_frame(z1, zT, torch.stack([a, b], 1))
        want = m.frame_head.combine(z1, zT, a, b)
        one = m.predict_frame(z1, zT, a)
    assert all(torch.allclose(g, w) for g, w in zip(got, want, strict=True))
    assert not torch.allclose(got[0], one[0])
