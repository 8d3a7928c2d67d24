"""Diffusion schedules, samplers (DDPM / DDIM), inpainting and classifier guidance.

Kept separate from the networks (like diffusers): samplers take an ``eps_fn(x, t)``.
"""

from services.diffusion.ddim import ddim_sample
from services.diffusion.ddpm import ddpm_sample
from services.diffusion.guidance import GuidanceFn
from services.diffusion.inpainting import Inpainting
from services.diffusion.schedules import NoiseSchedule, make_schedule

__all__ = [
    "GuidanceFn",
    "Inpainting",
    "NoiseSchedule",
    "ddim_sample",
    "ddpm_sample",
    "make_schedule",
]
