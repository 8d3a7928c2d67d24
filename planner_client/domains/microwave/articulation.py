"""The object's points at a predicted door angle, from the observation: the body stays where it
was observed and the door turns about its hinge.

A predicted state is a DiffPush sample z_t, and the surface decoded from it is a poor picture
of the object: at Stow-Close-B seed 0's four preferred opening pushes it lay a median 3-9 cm
from the true object at the predicted angle (p90 11-28 cm), and a stow planned around it put
the arm into the true object in 44 of 96 motions. The object is articulated, though, and the
observation shows it: the planner reads the hinge frame from the observed latent (DiffPush's
frame head, served with the encoding), finds the door's points in the observed points, and
turns them, with a panel filling the door's extent, to the angle the push-outcome model
predicts. At that seed's first push the points lie a median 1.0 cm from the true object
(true surface to points: 2.1 cm, as for the observation itself).

Door coordinates (`services/models/door_frame.py`): origin on the hinge axis, e_r from the
hinge to the closed door's free edge, e_v the opening direction, up the hinge axis; a door at
angle a has its points at (s cos a, s sin a, h) for s along it and h the height.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# rad: the widest door in the samplers' training data (its doors stop at 1.57-1.65 rad); the
# push-outcome model's predictions past it (2.1-2.2 rad at Stow-Close-B seed 1) extrapolate,
# and the door stops there
WIDEST = 1.65
SLAB = 0.02  # m: points this close to the door's plane (on its side of the hinge) are the door
FRONT = 0.02  # m in front of the closed door's plane: the door's side of the hinge frame
PANEL_STEP = 0.01  # m between the panel's points
MIN_DOOR_POINTS = 30  # fewer door points than this: no door found, no articulation


@dataclass(frozen=True)
class Articulation:
    """The observed points split into the body and the door, and the door's frame and extent.
    `angle`: the door's angle in the observation (the one read from the cloud);
    `width`, `heights`: the door's extent along e_r and up."""

    origin: np.ndarray  # [3]
    basis: np.ndarray  # [3, 3], columns e_r, e_v, up
    angle: float
    body: np.ndarray  # [N, 3] world points that are not the door
    door: np.ndarray  # [M, 3] the door's points in door coordinates at `angle`
    width: float
    heights: tuple[float, float]

    def at(self, angle: float) -> np.ndarray:
        """World points of the object with the door at `angle` (clipped to [0, WIDEST])."""
        a = float(np.clip(angle, 0.0, WIDEST))
        d = a - self.angle  # a turn about the hinge axis (door coordinates' third axis)
        turn = np.array([[np.cos(d), -np.sin(d), 0.0], [np.sin(d), np.cos(d), 0.0], [0, 0, 1]])
        door = self.door @ turn.T @ self.basis.T + self.origin
        return np.concatenate([self.body, self.panel(a), door], 0)

    def panel(self, angle: float) -> np.ndarray:
        """World points PANEL_STEP apart over the door's extent at `angle` (clipped)."""
        a = float(np.clip(angle, 0.0, WIDEST))
        s, h = np.meshgrid(
            np.arange(0.0, self.width + 1e-9, PANEL_STEP),
            np.arange(self.heights[0], self.heights[1] + 1e-9, PANEL_STEP),
        )
        s, h = s.ravel(), h.ravel()
        return np.stack([s * np.cos(a), s * np.sin(a), h], 1) @ self.basis.T + self.origin


def _polar(points: np.ndarray, origin: np.ndarray, basis: np.ndarray) -> tuple[np.ndarray, ...]:
    c = (np.asarray(points, dtype=np.float64) - origin) @ basis
    return c, np.hypot(c[:, 0], c[:, 1]), np.arctan2(c[:, 1], c[:, 0])


def articulate(points: np.ndarray, frame: np.ndarray, angle: float) -> Articulation | None:
    """Split the observed points [N, 3] (the cloud and the surface decoded from its latent) by
    the hinge frame [4, 3] (origin, e_r, e_v, up) and the door angle read from the cloud;
    None when no door is found along the frame. (Fitting the angle to the points instead
    moved it 0.1-0.17 rad off readings within 0.01 of the truth: the door's face stands a
    thickness off the hinge's plane.)"""
    frame = np.asarray(frame, dtype=np.float64)
    if frame.shape != (4, 3) or not np.all(np.isfinite(frame)):
        raise ValueError(f"frame must be [4, 3] finite (origin, e_r, e_v, up), got {frame.shape}")
    origin, basis = frame[0], frame[1:].T
    pts = np.asarray(points, dtype=np.float64)
    angle = float(np.clip(angle, 0.0, WIDEST))
    c, rho, phi = _polar(pts, origin, basis)
    s = rho * np.cos(phi - angle)
    slab = (np.abs(rho * np.sin(phi - angle)) < SLAB) & (s > -SLAB)
    if slab.sum() < MIN_DOOR_POINTS:
        return None
    width = float(np.quantile(s[slab], 0.98))
    lo, hi = (float(v) for v in np.quantile(c[slab, 2], [0.02, 0.98]))
    # the camera often misses the free end: the door reaches as far across the front and as
    # high as the body's points behind it do (98 %), when they reach farther than its own. On
    # six tasks that put the free end 0.9-2.4 cm short of the truth (once 1.1 cm beyond),
    # against 0.0-8.2 cm short by the door's own points
    behind = ~slab & (c[:, 1] < FRONT) & (c[:, 0] > 0) & (c[:, 2] > lo - SLAB)
    if behind.sum() >= MIN_DOOR_POINTS:
        width = max(width, float(np.quantile(c[behind, 0], 0.98)))
        hi = max(hi, float(np.quantile(c[behind, 2], 0.98)))
    within = (rho < width + SLAB) & (c[:, 2] > lo - SLAB) & (c[:, 2] < hi + SLAB)
    door = within & slab & (s < width + SLAB)
    # the body stands behind the closed door's plane, so a point in front of it within the
    # door's reach is the door's too, however far off its plane: the decoded door's points
    # (1-7 cm off) left 360-570 points standing where the door was at Stow-Close-B seeds 0-2.
    # They are dropped, not turned (the panel stands for the door): turned, they thickened
    # the opened door and cost Stow-Close-B seed 1 most of its opening pushes
    stray = within & ~door & (c[:, 1] > FRONT)
    if door.sum() < MIN_DOOR_POINTS or width <= 0 or hi <= lo:
        return None
    return Articulation(origin, basis, angle, pts[~door & ~stray], c[door], width, (lo, hi))


__all__ = ["WIDEST", "Articulation", "articulate"]
