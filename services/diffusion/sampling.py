"""The reverse-diffusion loop, once for every scheduler (services/diffusion/schedulers.py).

Each step: the model's eps at x_t, classifier guidance on it, the scheduler's update to
x_{t_prev}, and inpainting of the given entries. Noise comes from one generator per row, so a
row's sample does not depend on what else is in the batch.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from services.diffusion.guidance import GuidanceFn, guided_eps
from services.diffusion.inpainting import Inpainting, apply
from services.diffusion.schedulers import Scheduler, row_noise

# (x_t [B, T, C], t [B] long) -> predicted noise [B, T, C]
EpsFn = Callable[[Tensor, Tensor], Tensor]


@torch.no_grad()
def sample(
    eps_fn: EpsFn,
    shape: tuple[int, int, int],
    scheduler: Scheduler,
    generators: list[torch.Generator],
    steps: int | None = None,
    inpaint: Inpainting | None = None,
    guidance: GuidanceFn | None = None,
    clip: float | None = None,
    device: str | torch.device = "cpu",
    init: Tensor | None = None,
    strength: float = 1.0,
) -> Tensor:
    """Draw x_0 [B, T, C] from pure noise. `steps`: how many of the training steps to visit
    (None or 0: the scheduler's default); `clip`: bound on the predicted |x0|.

    `init` [B, T, C] (SDEdit, diffusers' img2img `strength`): start from `init` noised to
    the step at `strength` of the schedule and visit only the steps from there, so the
    sample stays near `init` (strength 0: `init` itself; 1: about pure noise)."""
    b = shape[0]
    if len(generators) != b:
        raise ValueError(f"need one generator per row: {b} rows, {len(generators)} generators")
    if not 0.0 <= strength <= 1.0:
        raise ValueError(f"strength must be in [0, 1], got {strength}")
    ts = scheduler.timesteps(steps)
    noise = row_noise(shape[1:], generators, device)
    if init is None:
        x = apply(inpaint, noise)
    else:
        if tuple(init.shape) != tuple(shape):
            raise ValueError(f"init must be {list(shape)}, got {list(init.shape)}")
        start = strength * scheduler.schedule.n_steps
        ts = [t for t in ts if t < start]
        if not ts:
            return apply(inpaint, init.to(device))
        tt = torch.full((b,), ts[0], dtype=torch.long)
        # the schedule's tables live on the CPU
        x = scheduler.schedule.q_sample(init.float().cpu(), tt, noise.cpu()).to(device)
        x = apply(inpaint, x)
    for i, t in enumerate(ts):
        t_prev = ts[i + 1] if i + 1 < len(ts) else -1
        tt = torch.full((b,), t, dtype=torch.long, device=device)
        eps = eps_fn(x, tt)
        eps = guided_eps(eps, x, tt, scheduler.abar(t).expand(b), guidance)
        x = apply(inpaint, scheduler.step(x, eps, t, t_prev, generators, clip))
    return x
