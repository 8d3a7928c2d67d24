"""Test-time reflection: a second, free reading of one observation.

The scenes the models are trained on are mirror-symmetric about a vertical plane x = c: the
object's position and yaw jitter, the camera's azimuth about the front normal and the hinge
side (left / right, equally likely) are all symmetric about it (sim.scene, c = 0). So a
cloud reflected through that plane is as likely an observation as the cloud itself: of the
mirror-image object, whose door is at the *same* angle, hinged on the other side.

The networks do not respect that symmetry exactly, and their errors on a cloud and on its
reflection are partly independent (the angle readings' errors correlate at 0.86 on 600
held-out initial clouds). What is invariant under the reflection can be read twice and averaged:
the door angle, and the outcome of a push (reflected with the object). Latents themselves
are not averaged: z also locates the door, and the reflection moves it.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

ArrayT = TypeVar("ArrayT", torch.Tensor, np.ndarray)


def reflect_x(points: ArrayT, plane_x: float) -> ArrayT:
    """Points [..., 3] (clouds, waypoints) reflected through the vertical plane x = plane_x."""
    if points.shape[-1] != 3:
        raise ValueError(f"points must be [..., 3], got {list(points.shape)}")
    out = points.clone() if isinstance(points, torch.Tensor) else np.array(points, copy=True)
    out[..., 0] = 2.0 * plane_x - points[..., 0]
    return out
