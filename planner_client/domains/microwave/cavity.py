"""Placements inside the articulated object's cavity, inferred from points alone.

The planner never sees the object's model: its points are the observed partial cloud and
the complete surface the decoder reconstructs from the initial latent. A box fits in the
cavity at a pose when, over its footprint (grown by a margin),
- points lie below it (the cavity floor: the box rests on the highest of them) and above it
  (the ceiling), so it is inside the body, not beside it on the table;
- the ceiling spans the whole grown footprint, so the box is not at the opening's edge;
- no point lies inside the box grown by `margin`.
The box's yaw is the caller's (a grasp that reaches in from the front fixes it) or random:
the fit test decides, so no estimate of the object's own orientation is needed (the
principal axes of its top face are thrown off by an open door's edge).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

MARGIN = 0.015  # m, clearance kept from every point
COVER_RADIUS = 0.03  # m, a ceiling point this close (in xy) covers a footprint sample
EDGE = 0.03  # m, how far beyond the box the ceiling must reach


def _local(points: np.ndarray, center_xy: np.ndarray, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    d = points[:, :2] - center_xy
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], 1)


def fit_at(
    points: np.ndarray, center_xy: np.ndarray, yaw: float, size: np.ndarray, floor_min: float
) -> float | None:
    """The z of the box's centre when it fits at (center_xy, yaw) resting on the cavity
    floor, or None. `floor_min`: floors below this (the table) do not count."""
    half = np.asarray(size[:2]) / 2
    uv = _local(points, center_xy, yaw)
    over = np.all(np.abs(uv) <= half + MARGIN, axis=1)
    col = points[over, 2]
    below = col[col > floor_min]
    if len(below) == 0:
        return None
    # the floor: the highest point under the box with a gap of the box's height above it
    zs = np.sort(below)
    need = size[2] + 2 * MARGIN
    for i in range(len(zs)):
        above = zs[i + 1] if i + 1 < len(zs) else np.inf
        if above - zs[i] >= need:
            if not np.isfinite(above):
                return None  # nothing overhead: beside the body, not inside it
            floor = zs[i]
            top = floor + size[2] + MARGIN
            if not _ceiling_covers(points, uv, half, top):
                return None
            return float(floor + 1e-3 + size[2] / 2)
    return None


def _ceiling_covers(points: np.ndarray, uv: np.ndarray, half: np.ndarray, top: float) -> bool:
    hi = points[:, 2] > top
    if not np.any(hi):
        return False
    cuv = uv[hi]
    for a in (-1.0, 0.0, 1.0):
        for b in (-1.0, 0.0, 1.0):
            target = np.array([a * (half[0] + EDGE), b * (half[1] + EDGE)])
            if np.min(np.linalg.norm(cuv - target, axis=1)) > COVER_RADIUS:
                return False
    return True


def sample_stow_poses(
    points: np.ndarray,
    size: np.ndarray,
    rng: np.random.Generator,
    floor_min: float,
    yaws: tuple[float, float] = (-np.pi, np.pi),
    tries: int = 400,
    toward: np.ndarray | None = None,
    pool: int = 6,
    accept: Callable[[np.ndarray], bool] | None = None,
    rejects: int | None = None,
) -> Iterator[np.ndarray | None]:
    """Box centre poses (xyz + quat xyzw) inside the cavity, as a stream: each `next` makes
    up to `tries` draws and yields a pose, or None when none fitted. `yaws` (rad, world):
    the range the box's yaw is drawn from. `toward` (unit xy, world): each `next` draws up
    to `pool` fits and yields the one furthest that way (the cavity's front, where the arm
    reaching in keeps its wrist and forearm outside). `accept`: a further test a fit must
    pass to count (the caller's, e.g. that the hand's way in is free); `rejects`: a `next`
    gives up (None) after this many fits in a row failed it (a door shut in front of the
    cavity fails every one, and each test costs milliseconds)."""
    pts = np.asarray(points, dtype=np.float64)
    size = np.asarray(size, dtype=np.float64)
    lo, hi = pts[:, :2].min(0), pts[:, :2].max(0)
    want = 1 if toward is None else pool
    while True:
        fits = []
        refused = 0
        for _ in range(tries):
            xy = rng.uniform(lo, hi)
            yaw = float(rng.uniform(*yaws))
            z = fit_at(pts, xy, yaw, size, floor_min)
            if z is None:
                continue
            pose = np.array([xy[0], xy[1], z, 0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])
            if accept is None or accept(pose):
                fits.append(pose)
                refused = 0
                if len(fits) == want:
                    break
            else:
                refused += 1
                if rejects is not None and refused >= rejects:
                    break
        if not fits:
            yield None
        elif toward is None:
            yield fits[0]
        else:
            yield max(fits, key=lambda f: float(f[:2] @ np.asarray(toward)))
