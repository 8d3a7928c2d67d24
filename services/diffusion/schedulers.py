"""Update rules of the reverse process (like diffusers' schedulers): DDPM and DDIM.

A scheduler picks the timesteps a sample visits and maps (x_t, eps) to x_{t_prev}; the loop
around it (inpainting, guidance, one noise stream per row) is services/diffusion/sampling.py,
shared by both. Both rules first form x0 from (x_t, eps) and clip it in one place
(`Scheduler.step`), so they see the same consistent (x0, eps) pair and only the update differs.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch import Tensor

from services.diffusion.schedules import NoiseSchedule


def row_noise(
    shape: tuple[int, ...], generators: list[torch.Generator], device: str | torch.device
) -> Tensor:
    """One standard-normal draw per row, each from its own generator (batching-invariant)."""
    return torch.stack([torch.randn(shape, generator=g) for g in generators]).to(device)


def predict_x0(x: Tensor, eps: Tensor, abar_t: Tensor) -> Tensor:
    """Clean sample implied by x_t and eps; abar_t [B]."""
    a = abar_t.to(x.dtype).view(-1, 1, 1)
    return (x - (1 - a).sqrt() * eps) / a.sqrt()


class Scheduler(ABC):
    """Timesteps and the update x_t -> x_{t_prev} on a training noise schedule."""

    name: str
    # steps a sample takes when the caller gives none (None: every training step)
    default_steps: int | None = None

    def __init__(self, schedule: NoiseSchedule) -> None:
        self.schedule = schedule

    def timesteps(self, steps: int | None = None) -> list[int]:
        """Descending training steps to visit (`steps` None or 0: default_steps)."""
        return self.schedule.timesteps(steps or self.default_steps)

    def abar(self, t: int) -> Tensor:
        """alpha-bar at one step (float64 scalar; t = -1: clean, 1)."""
        return self.schedule.abar(torch.tensor([t]))[0]

    def step(
        self,
        x: Tensor,
        eps: Tensor,
        t: int,
        t_prev: int,
        generators: list[torch.Generator],
        clip: float | None = None,
    ) -> Tensor:
        """x_{t_prev} from x_t [B, T, C] and the (guided) noise prediction eps at step t;
        t_prev = -1 is the clean sample. `clip`: bound on |x0| (normalised units)."""
        b = x.shape[0]
        a_t, a_p = self.abar(t), self.abar(t_prev)
        x0 = predict_x0(x, eps, a_t.expand(b))
        if clip is not None:
            x0 = x0.clamp(-clip, clip)
            # keep eps consistent with the clipped x0
            eps = (x - a_t.sqrt().float() * x0) / (1 - a_t).sqrt().float()
        return self.update(x, x0, eps, a_t, a_p, t_prev, generators)

    @abstractmethod
    def update(
        self,
        x: Tensor,
        x0: Tensor,
        eps: Tensor,
        a_t: Tensor,
        a_p: Tensor,
        t_prev: int,
        generators: list[torch.Generator],
    ) -> Tensor:
        """The rule proper, from the consistent pair (x0, eps) and alpha-bar at t / t_prev."""


class DDPMScheduler(Scheduler):
    """Ancestral sampling (Ho et al.) on the training steps or a respaced sub-sequence: a draw
    from the posterior q(x_{t_prev} | x_t, x0)."""

    name = "ddpm"
    default_steps = None

    def update(
        self,
        x: Tensor,
        x0: Tensor,
        eps: Tensor,
        a_t: Tensor,
        a_p: Tensor,
        t_prev: int,
        generators: list[torch.Generator],
    ) -> Tensor:
        beta = 1 - a_t / a_p
        c0 = (a_p.sqrt() * beta / (1 - a_t)).float()
        ct = ((1 - beta).sqrt() * (1 - a_p) / (1 - a_t)).float()
        mean = c0 * x0 + ct * x
        if t_prev < 0:
            return mean
        var = (beta * (1 - a_p) / (1 - a_t)).float()
        return mean + var.sqrt() * row_noise(x.shape[1:], generators, x.device)


class DDIMScheduler(Scheduler):
    """DDIM (Song et al.) on a sub-sequence of the training steps: the fast sampler; eta = 0
    is deterministic given the initial noise, eta = 1 matches DDPM's variance."""

    name = "ddim"
    default_steps = 25

    def __init__(self, schedule: NoiseSchedule, eta: float = 0.0) -> None:
        super().__init__(schedule)
        self.eta = eta

    def update(
        self,
        x: Tensor,
        x0: Tensor,
        eps: Tensor,
        a_t: Tensor,
        a_p: Tensor,
        t_prev: int,
        generators: list[torch.Generator],
    ) -> Tensor:
        sigma = self.eta * ((1 - a_p) / (1 - a_t) * (1 - a_t / a_p)).sqrt().float()
        dir_coef = ((1 - a_p).float() - sigma**2).clamp_min(0).sqrt()
        x = a_p.sqrt().float() * x0 + dir_coef * eps
        if self.eta > 0 and t_prev >= 0:
            x = x + sigma * row_noise(x.shape[1:], generators, x.device)
        return x


SCHEDULERS: dict[str, type[Scheduler]] = {"ddpm": DDPMScheduler, "ddim": DDIMScheduler}


def make_scheduler(name: str, schedule: NoiseSchedule, **kw: float) -> Scheduler:
    """The scheduler registered as `name` ("ddpm", "ddim") on `schedule`; `kw`: its options
    (DDIM's eta)."""
    cls = SCHEDULERS.get(name)
    if cls is None:
        raise ValueError(f"unknown sampler {name!r} ({', '.join(SCHEDULERS)})")
    return cls(schedule, **kw)  # type: ignore[arg-type]
