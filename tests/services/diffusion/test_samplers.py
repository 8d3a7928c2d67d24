"""The sampling loop and its schedulers against an analytic model: 1-D Gaussian data has a
closed-form optimal epsilon."""

from __future__ import annotations

import pytest
import torch

from services.diffusion import (
    SCHEDULERS,
    DDIMScheduler,
    DDPMScheduler,
    Inpainting,
    make_schedule,
    make_scheduler,
    sample,
)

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
    steps = 100 if sampler == "ddpm" else 20
    x = sample(gaussian_eps(s), (400, 2, 1), make_scheduler(sampler, s), gens(400), steps=steps)
    assert abs(float(x.mean()) - MU) < 0.1
    assert abs(float(x.std()) - SIG) < 0.1


def test_inpainting_exact_and_per_row_generators() -> None:
    s = make_schedule("cosine", 50)
    mask = torch.zeros(3, 4, 2, dtype=torch.bool)
    mask[:, 0] = True
    vals = torch.randn(3, 4, 2)
    inp = Inpainting(mask, vals)
    a = sample(gaussian_eps(s), (3, 4, 2), DDPMScheduler(s), gens(3), inpaint=inp)
    assert torch.equal(a[:, 0], vals[:, 0])
    b = sample(
        gaussian_eps(s),
        (1, 4, 2),
        DDPMScheduler(s),
        gens(1, base=2),
        inpaint=Inpainting(mask[2:], vals[2:]),
    )
    torch.testing.assert_close(a[2], b[0])


def test_guidance_shifts_samples() -> None:
    s = make_schedule("cosine", 100)

    def guide(x, t, eps):  # log p(y|x) = 4 * x  -> pushes samples up
        return torch.full_like(x, 4.0)

    ddim = DDIMScheduler(s)
    base = sample(gaussian_eps(s), (200, 1, 1), ddim, gens(200), steps=20)
    up = sample(gaussian_eps(s), (200, 1, 1), ddim, gens(200), steps=20, guidance=guide)
    assert float(up.mean()) > float(base.mean()) + 0.3


def test_scheduler_registry_and_default_steps() -> None:
    s = make_schedule("cosine", 100)
    assert set(SCHEDULERS) == {"ddpm", "ddim"}
    assert isinstance(make_scheduler("ddpm", s), DDPMScheduler)
    ddim = make_scheduler("ddim", s, eta=0.5)
    assert isinstance(ddim, DDIMScheduler) and ddim.eta == 0.5
    with pytest.raises(ValueError, match="unknown sampler"):
        make_scheduler("euler", s)
    # None / 0 steps: DDPM visits every training step, DDIM 25
    assert DDPMScheduler(s).timesteps(None) == list(range(99, -1, -1))
    assert len(ddim.timesteps(None)) == len(ddim.timesteps(0)) == 25
    assert DDIMScheduler(s).timesteps(7) == DDPMScheduler(s).timesteps(7)


@pytest.mark.parametrize("sampler", ["ddpm", "ddim"])
def test_clip_bounds_final_sample(sampler: str) -> None:
    """Both rules read the clipped x0: at the last step (t_prev = -1) x_0 is that x0."""
    s = make_schedule("cosine", 50)

    def far_eps(x, t):  # implies x0 far outside the clip range
        return -3.0 * torch.ones_like(x)

    x = sample(far_eps, (4, 3, 2), make_scheduler(sampler, s), gens(4), steps=10, clip=1.0)
    assert float(x.abs().max()) <= 1.0 + 1e-5
    free = sample(far_eps, (4, 3, 2), make_scheduler(sampler, s), gens(4), steps=10)
    assert float(free.abs().max()) > 1.5


def test_step_clip_keeps_eps_consistent() -> None:
    """With a clip, DDIM's deterministic step from (x_t, eps) equals the step from the eps that
    the clipped x0 implies: the rule only ever sees a consistent (x0, eps) pair."""
    s = make_schedule("cosine", 50)
    ddim = DDIMScheduler(s)
    x = torch.randn(2, 3, 2, generator=torch.Generator().manual_seed(0))
    eps = 4.0 * torch.randn(2, 3, 2, generator=torch.Generator().manual_seed(1))
    t, t_prev = 30, 20
    a = float(ddim.abar(t))
    x0 = ((x - (1 - a) ** 0.5 * eps) / a**0.5).clamp(-1.0, 1.0)
    eps_c = (x - a**0.5 * x0) / (1 - a) ** 0.5
    got = ddim.step(x, eps, t, t_prev, gens(2), clip=1.0)
    torch.testing.assert_close(got, ddim.step(x, eps_c, t, t_prev, gens(2)))


def test_eta_one_ddim_matches_ddpm_statistics() -> None:
    """DDIM with eta = 1 has DDPM's posterior variance: same mean and spread on the Gaussian."""
    s = make_schedule("cosine", 100)
    a = sample(gaussian_eps(s), (400, 2, 1), DDPMScheduler(s), gens(400), steps=20)
    b = sample(gaussian_eps(s), (400, 2, 1), DDIMScheduler(s, eta=1.0), gens(400), steps=20)
    assert abs(float(a.mean()) - float(b.mean())) < 0.1
    assert abs(float(a.std()) - float(b.std())) < 0.1


def test_sdedit_init_stays_near_it_by_strength() -> None:
    """`init` noised to `strength` of the schedule: 0 gives init back, small strengths stay
    near it, 1 forgets it (the data's Gaussian again); the draw is seeded per row."""
    s = make_schedule("cosine", 100)
    init = torch.full((400, 2, 1), 4.0)  # far outside the data (mean 1.5, sd 0.5)
    ddim = make_scheduler("ddim", s)

    def run(strength: float) -> torch.Tensor:
        return sample(gaussian_eps(s), (400, 2, 1), ddim, gens(400), steps=50, init=init,
                      strength=strength)  # fmt: skip

    assert torch.equal(run(0.0), init)
    means = [float(run(k).mean()) for k in (0.1, 0.4, 0.7)]
    assert 4.0 > means[0] > means[1] > means[2] > MU
    assert means[0] > 3.5
    full = run(1.0)
    assert abs(float(full.mean()) - MU) < 0.1 and abs(float(full.std()) - SIG) < 0.1
    torch.testing.assert_close(run(0.4), run(0.4))
    with pytest.raises(ValueError, match="strength"):
        run(1.5)
    with pytest.raises(ValueError, match="init"):
        sample(gaussian_eps(s), (400, 2, 1), ddim, gens(400), init=init[:3], strength=0.5)
