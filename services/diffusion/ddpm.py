"""Ancestral (DDPM) sampling, optionally on a respaced sub-sequence of the training steps."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from services.diffusion.guidance import GuidanceFn, guided_eps
from services.diffusion.inpainting import Inpainting, apply
from services.diffusion.schedules import NoiseSchedule

EpsFn = Callable[[Tensor, Tensor], Tensor]


def row_noise(shape: tuple[int, ...], generators: list[torch.Generator], device) -> Tensor:
    """One standard-normal draw per row, each from its own generator (batching-invariant)."""
    return torch.stack([torch.randn(shape, generator=g) for g in generators]).to(device)


def predict_x0(x: Tensor, eps: Tensor, abar_t: Tensor) -> Tensor:
    a = abar_t.to(x.dtype).view(-1, 1, 1)
    return (x - (1 - a).sqrt() * eps) / a.sqrt()


@torch.no_grad()
def ddpm_sample(
    eps_fn: EpsFn,
    shape: tuple[int, int, int],
    schedule: NoiseSchedule,
    generators: list[torch.Generator],
    steps: int | None = None,
    inpaint: Inpainting | None = None,
    guidance: GuidanceFn | None = None,
    clip: float | None = None,
    device: str | torch.device = "cpu",
) -> Tensor:
    b = shape[0]
    if len(generators) != b:
        raise ValueError(f"need one generator per row: {b} rows, {len(generators)} generators")
    ts = schedule.timesteps(steps)
    x = apply(inpaint, row_noise(shape[1:], generators, device))
    for i, t in enumerate(ts):
        t_prev = ts[i + 1] if i + 1 < len(ts) else -1
        tt = torch.full((b,), t, dtype=torch.long, device=device)
        a_t = schedule.abar(torch.tensor([t]))[0]
        a_p = schedule.abar(torch.tensor([t_prev]))[0]
        eps = eps_fn(x, tt)
        eps = guided_eps(eps, x, tt, a_t.expand(b), guidance)
        x0 = predict_x0(x, eps, a_t.expand(b))
        if clip is not None:
            x0 = x0.clamp(-clip, clip)
        beta = 1 - a_t / a_p
        c0 = (a_p.sqrt() * beta / (1 - a_t)).float()
        ct = ((1 - beta).sqrt() * (1 - a_p) / (1 - a_t)).float()
        mean = c0 * x0 + ct * x
        if t_prev >= 0:
            var = (beta * (1 - a_p) / (1 - a_t)).float()
            x = mean + var.sqrt() * row_noise(shape[1:], generators, device)
        else:
            x = mean
        x = apply(inpaint, x)
    return x
