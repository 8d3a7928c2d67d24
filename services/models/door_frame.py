"""The door frame: where a latent says the hinge is, so waypoints can be learned in door units.

A push is simple in the closed door's own frame (origin on the hinge axis, columns e_r from the
hinge to the free edge, e_v the opening direction, the hinge axis): the scripted pushes are a
radius, a height and a sweep of angles there. In the world frame the same push is rotated by
the object's yaw (+-20 deg) and moved by its pose (+-10 cm), and a network had to learn that
rigid map from 48 training objects; held-out waypoints came out ~14 cm wrong. So the learned
samplers predict the frame from z (a small head, trained on the simulator's hinge labels) and
diffuse / regress q in it; the world q is the frame applied to the door-frame q.

A frame is (origin [B, 3], basis [B, 3, 3] with columns e_r, e_v, up); heads output 9
numbers (origin, raw e_r, raw e_v) that Gram-Schmidt turns into an orthonormal basis. The third
column is the hinge axis turned to point up, so the frame is mirrored (det -1) for doors that
open the other way and the third door coordinate is always the height above the hinge origin:
left- and right-hinged pushes then look alike instead of upside down.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

Frame = tuple[Tensor, Tensor]

# origin is regressed in units of ORIGIN_UNIT m around the training mean (the pose jitter is
# +-10 cm), so origin and direction errors have similar weight in the loss
ORIGIN_UNIT = 0.05


def orthonormal_frame(feat: Tensor) -> Frame:
    """9 features [..., 9] = (origin, raw e_r, raw e_v) -> (origin, orthonormal basis)."""
    o, u, v = feat[..., :3], feat[..., 3:6], feat[..., 6:9]
    e_r = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    v = v - (v * e_r).sum(-1, keepdim=True) * e_r
    e_v = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    axis = torch.linalg.cross(e_r, e_v, dim=-1)
    up = torch.where(axis[..., 2:3] < 0, -axis, axis)
    return o, torch.stack([e_r, e_v, up], dim=-1)


def frame_features(origin: Tensor, basis: Tensor) -> Tensor:
    """(origin [..., 3], basis [..., 3, 3]) -> the 9 regression targets."""
    return torch.cat([origin, basis[..., 0], basis[..., 1]], dim=-1)


def to_door(q: Tensor, frame: Frame) -> Tensor:
    """World points q [B, T, 3] -> door-frame coordinates (r, v, h) [B, T, 3]."""
    o, b = frame
    return torch.einsum("bji,btj->bti", b, q - o[:, None])


def from_door(c: Tensor, frame: Frame) -> Tensor:
    """Door-frame coordinates [B, T, 3] -> world points [B, T, 3]."""
    o, b = frame
    return torch.einsum("bij,btj->bti", b, c) + o[:, None]


def _per_feature(g: Tensor) -> Tensor:
    """Per-group values [..., 2] (origin, directions) -> per-feature [..., 9]."""
    return torch.cat([g[..., :1].expand(*g.shape[:-1], 3), g[..., 1:].expand(*g.shape[:-1], 6)], -1)


class DoorFrameHead(nn.Module):
    """z [B, d_z] -> door frame. Inputs are standardised by buffers fitted on training latents.

    With ``uncertainty`` the head also predicts a log-variance for the origin and for the
    directions (Gaussian NLL), and `combine` weights each latent's estimate by its inverse
    variance. A closed door hides which side the hinge is on: in Table I the frame read from
    z_T (often a closed target) was 4.9 cm / 12 deg off against 1.9 cm / 4 deg from z_1, and
    a plain average let it spoil the good estimate.
    """

    def __init__(self, d_z: int, hidden: int = 256, uncertainty: bool = False) -> None:
        super().__init__()
        self.uncertainty = uncertainty
        self.register_buffer("z_mean", torch.zeros(d_z))
        self.register_buffer("z_std", torch.ones(d_z))
        self.register_buffer("origin_mean", torch.zeros(3))
        self.net = nn.Sequential(
            nn.Linear(d_z, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, 11 if uncertainty else 9),
        )

    def set_normalizer(self, z: Tensor, origin: Tensor, min_std: float = 1e-3) -> None:
        z = z.reshape(-1, z.shape[-1]).float()
        self.z_mean.copy_(z.mean(0))
        self.z_std.copy_(z.std(0).clamp_min(min_std))
        self.origin_mean.copy_(origin.reshape(-1, 3).float().mean(0))

    def _out(self, z: Tensor) -> Tensor:
        return self.net((z - self.z_mean) / self.z_std)

    def raw(self, z: Tensor) -> Tensor:
        """Network output in loss units: (origin offset / ORIGIN_UNIT, raw e_r, raw e_v)."""
        return self._out(z)[..., :9]

    def log_var(self, z: Tensor) -> Tensor:
        """[B, 2] log-variances (origin, directions) in loss units; zeros without uncertainty."""
        if not self.uncertainty:
            return torch.zeros(*z.shape[:-1], 2, device=z.device, dtype=z.dtype)
        return self._out(z)[..., 9:11].clamp(-12.0, 8.0)

    def features(self, z: Tensor) -> Tensor:
        r = self.raw(z)
        return torch.cat([r[..., :3] * ORIGIN_UNIT + self.origin_mean, r[..., 3:]], dim=-1)

    def forward(self, z: Tensor) -> Frame:
        return orthonormal_frame(self.features(z))

    def combine(self, *zs: Tensor) -> Frame:
        """One frame from several latents of the same object (e.g. z_1 and z_T).

        Averages the raw outputs before Gram-Schmidt: trained with MSE, the raw e_r shrinks
        towards zero when the hinge side is ambiguous (a closed door), so the more certain
        view dominates. Averaging the normalised frames instead let a view that guessed the
        wrong side spoil the other (held-out: e_r error 7.5 vs 4.5 deg, 3 vs 1 side flips).
        """
        f = torch.stack([self.features(z) for z in zs])  # [k, B, 9]
        if not self.uncertainty:
            return orthonormal_frame(f.mean(0))
        w = torch.softmax(-torch.stack([self.log_var(z) for z in zs]), dim=0)  # [k, B, 2]
        return orthonormal_frame((_per_feature(w) * f).sum(0))

    def loss(self, z: Tensor, origin: Tensor, basis: Tensor) -> Tensor:
        target = torch.cat(
            [(origin - self.origin_mean) / ORIGIN_UNIT, basis[..., 0], basis[..., 1]], dim=-1
        )
        err = (self.raw(z) - target) ** 2
        if not self.uncertainty:
            return err.mean()
        s = self.log_var(z)
        s9 = _per_feature(s)
        return (0.5 * torch.exp(-s9) * err + 0.5 * s9).mean()


def frame_head_for(
    frame: str, field: str, d_z: int, hidden: int, uncertainty: bool
) -> DoorFrameHead | None:
    """The head a model with config option `field` = `frame` needs ("world": none)."""
    if frame not in ("world", "door"):
        raise ValueError(f"unknown {field} {frame!r} (world, door)")
    return DoorFrameHead(d_z, hidden, uncertainty) if frame == "door" else None


@torch.no_grad()
def frame_errors(pred: Frame, origin: Tensor, basis: Tensor) -> dict[str, float]:
    """Mean origin error (m) and mean angle (deg) between predicted and true e_r / axis."""
    po, pb = pred
    origin, basis = orthonormal_frame(frame_features(origin, basis))
    cos_r = (pb[..., 0] * basis[..., 0]).sum(-1).clamp(-1, 1)
    cos_a = (pb[..., 2] * basis[..., 2]).sum(-1).clamp(-1, 1)
    return {
        "origin_m": float((po - origin).norm(dim=-1).mean()),
        "e_r_deg": float(torch.rad2deg(torch.acos(cos_r)).mean()),
        "axis_deg": float(torch.rad2deg(torch.acos(cos_a)).mean()),
        "side_flips": float((cos_r < 0).float().mean()),
    }
