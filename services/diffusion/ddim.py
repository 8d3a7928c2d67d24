"""DDIM sampling (Song et al.) on a sub-sequence of the training steps: the fast sampler."""

from __future__ import annotations

import torch
from torch import Tensor

from services.diffusion.ddpm import EpsFn, predict_x0, row_noise
from services.diffusion.guidance import GuidanceFn, guided_eps
from services.diffusion.inpainting import Inpainting, apply
from services.diffusion.schedules import NoiseSchedule


@torch.no_grad()
def ddim_sample(
    eps_fn: EpsFn,
    shape: tuple[int, int, int],
    schedule: NoiseSchedule,
    generators: list[torch.Generator],
    steps: int | None = 25,
    inpaint: Inpainting | None = None,
    guidance: GuidanceFn | None = None,
    clip: float | None = None,
    eta: float = 0.0,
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
            # keep eps consistent with the clipped x0
            eps = (x - a_t.sqrt().float() * x0) / (1 - a_t).sqrt().float()
        sigma = eta * ((1 - a_p) / (1 - a_t) * (1 - a_t / a_p)).sqrt().float()
        dir_coef = ((1 - a_p).float() - sigma**2).clamp_min(0).sqrt()
        x = a_p.sqrt().float() * x0 + dir_coef * eps
        if eta > 0 and t_prev >= 0:
            x = x + sigma * row_noise(shape[1:], generators, device)
        x = apply(inpaint, x)
    return x
