"""What the robot knows of an object from one observation: its clouds and their latents."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from shared_schemas.client import SamplerClientBase

# clouds one encode request carries (the service's default limit is 256)
ENCODE_CHUNK = 64


@dataclass(frozen=True)
class Reading:
    """One observation of an object, read by the encoder.

    clouds: the views' partial clouds [N, 3] (world frame), the first one conditions the
    sampler; z [V, d_z]: their latents; z_mirrored [V, d_z]: the latents of the same clouds
    reflected through the scene's mirror plane (None without the mirror reading); angle: the
    door angle read from all views together (None when the service reads no angles);
    frame [4, 3]: the hinge frame read from the first view's latent (origin, e_r, e_v, up;
    None when the service reads no frames)."""

    clouds: tuple[np.ndarray, ...]
    z: np.ndarray
    z_mirrored: np.ndarray | None = None
    angle: float | None = None
    frame: np.ndarray | None = None

    @property
    def cloud(self) -> np.ndarray:
        """Every view's points together [sum N, 3]: what the start test keeps q_1 off."""
        return self.clouds[0] if len(self.clouds) == 1 else np.concatenate(self.clouds, 0)

    @property
    def views(self) -> int:
        return len(self.clouds)


def read(
    client: SamplerClientBase, observations: Sequence[Sequence[np.ndarray]], mirror: bool
) -> list[Reading]:
    """Readings of observations, each a sequence of views' clouds [N, 3] (every observation
    the same number of views, every view of a position the same number of points), encoded
    in shared requests. With several views the door angle is read from their union."""
    if not observations:
        return []
    n_views = {len(o) for o in observations}
    if len(n_views) != 1 or 0 in n_views:
        raise ValueError(f"every observation needs the same number (> 0) of views, got {n_views}")
    v = n_views.pop()
    per_view = [_encode([o[i] for o in observations], client, mirror) for i in range(v)]
    frames = per_view[0][3]
    if v == 1:
        angles = per_view[0][2]
    else:  # the estimator reads the views' points together
        union = [np.concatenate([np.asarray(c) for c in o], 0) for o in observations]
        angles = _encode(union, client, False)[2]
    out = []
    for j, o in enumerate(observations):
        z = np.stack([per_view[i][0][j] for i in range(v)])
        zm = None if not mirror else np.stack([per_view[i][1][j] for i in range(v)])  # type: ignore[index]
        clouds = tuple(np.asarray(c, dtype=np.float32) for c in o)
        angle = None if angles is None else float(angles[j])
        out.append(Reading(clouds, z, zm, angle, None if frames is None else frames[j]))
    return out


def _encode(
    clouds: list[np.ndarray], client: SamplerClientBase, mirror: bool
) -> tuple[np.ndarray, np.ndarray | None, list[float] | None, np.ndarray | None]:
    """(latents [n, d_z], mirrored latents or None, door angles or None, hinge frames
    [n, 4, 3] or None) of n clouds."""
    zs, zms, angles, frames = [], [], [], []
    for a in range(0, len(clouds), ENCODE_CHUNK):
        batch = np.stack([np.asarray(c, dtype=np.float32) for c in clouds[a : a + ENCODE_CHUNK]])
        r = client.encode(batch, mirror=mirror)
        zs.append(np.asarray(r.latents))
        if mirror:
            if r.mirrored_latents is None:
                raise ValueError("the service returned no mirrored latents; use mirror=False")
            zms.append(np.asarray(r.mirrored_latents))
        angles.append(r.door_angles)
        frames.append(None if r.door_frames is None else np.asarray(r.door_frames, np.float64))
    z = np.concatenate(zs)
    zm = np.concatenate(zms) if mirror else None
    ang = None if any(x is None for x in angles) else [x for b in angles for x in b]  # type: ignore[union-attr]
    fr = None if any(f is None for f in frames) else np.concatenate(frames)  # type: ignore[arg-type]
    return z, zm, ang, fr
