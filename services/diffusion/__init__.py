"""Diffusion schedules, schedulers (DDPM / DDIM), the sampling loop, inpainting and guidance.

Kept separate from the networks (like diffusers): the loop takes an ``eps_fn(x, t)`` and a
scheduler, which holds the only thing DDPM and DDIM do differently, the update rule.
"""

from services.diffusion.guidance import GuidanceFn
from services.diffusion.inpainting import Inpainting
from services.diffusion.sampling import EpsFn, sample
from services.diffusion.schedulers import (
    SCHEDULERS,
    DDIMScheduler,
    DDPMScheduler,
    Scheduler,
    make_scheduler,
)
from services.diffusion.schedules import NoiseSchedule, make_schedule

__all__ = [
    "SCHEDULERS",
    "DDIMScheduler",
    "DDPMScheduler",
    "EpsFn",
    "GuidanceFn",
    "Inpainting",
    "NoiseSchedule",
    "Scheduler",
    "make_schedule",
    "make_scheduler",
    "sample",
]
