"""Samplers against an analytic model: 1-D Gaussian data has a closed-form optimal epsilon."""

from __future__ import annotations

import pytest
import torch

from services.diffusion import Inpainting, ddim_sample, ddpm_sample, make_schedule

MU, SIG = 1.5, 0.5


def gaussian_eps(schedule):
    def eps_fn(x, t):
        a = schedule.abar(t).float().view(-1, 1, 1)
        # x_t ~ N(sqrt(a) mu, a s^2 + 1 - a); eps* = sqrt(1-a) (x_t - sqrt(a) mu) / var
        var = a * SIG**2 + 1 - a
        return (1 - a).sqrt() * (x - a.sqrt() * MU) / var

    return eps_fn


def gens(n, base=0):
    return [torch.Generator().manual_seed(base + i) for i in range(n)]


@pytest.mark.parametrize("name", ["cosine", "linear"])
def test_schedule_monotone(name: str) -> None:
    s = make_schedule(name, 250)
    ac = s.alphas_cumprod
    assert s.n_steps == 250 and (ac[1:] < ac[:-1]).all() and ac[-1] < 0.01 and ac[0] > 0.99
    assert s.timesteps(None)[0] == 249 and s.timesteps(None)[-1] == 0
    ts = s.timesteps(10)
    assert len(ts) == 10 and ts[0] == 249 and ts[-1] == 0


@pytest.mark.parametrize("sampler", ["ddpm", "ddim"])
def test_recovers_gaussian(sampler: str) -> None:
    s = make_schedule("cosine", 100)
    fn = ddpm_sample if sampler == "ddpm" else ddim_sample
    x = fn(gaussian_eps(s), (400, 2, 1), s, gens(400), steps=100 if sampler == "ddpm" else 20)
    assert abs(float(x.mean()) - MU) < 0.1
    assert abs(float(x.std()) - SIG) < 0.1


def test_inpainting_exact_and_per_row_generators() -> None:
    s = make_schedule("cosine", 50)
    mask = torch.zeros(3, 4, 2, dtype=torch.bool)
    mask[:, 0] = True
    vals = torch.randn(3, 4, 2)
    inp = Inpainting(mask, vals)
    a = ddpm_sample(gaussian_eps(s), (3, 4, 2), s, gens(3), inpaint=inp)
    assert torch.equal(a[:, 0], vals[:, 0])
    b = ddpm_sample(
        gaussian_eps(s), (1, 4, 2), s, gens(1, base=2), inpaint=Inpainting(mask[2:], vals[2:])
    )
    torch.testing.assert_close(a[2], b[0])


def test_guidance_shifts_samples() -> None:
    s = make_schedule("cosine", 100)

    def guide(x, t, eps):  # log p(y|x) = 4 * x  -> pushes samples up
        return torch.full_like(x, 4.0)

    base = ddim_sample(gaussian_eps(s), (200, 1, 1), s, gens(200), steps=20)
    up = ddim_sample(gaussian_eps(s), (200, 1, 1), s, gens(200), steps=20, guidance=guide)
    assert float(up.mean()) > float(base.mean()) + 0.3
