"""Scripted push policy with ground-truth door geometry.

Closing pushes the door's outer face; opening pushes its inner face from inside the gap near
the free edge (a thin tool, as in the paper's real-robot setup). The tool tip rides on the
door at fixed (r, v, h) door coordinates (r from the hinge, v along the opening motion, h
along the axis), so every push is perpendicular to the door surface.

Waypoint layout (T = 8, see docs/CONVENTIONS.md):
  q_1        pre-contact, `standoff` off the door surface at the start angle (z_2 == z_1),
  q_2..q_7   on the door arc, the commanded angle easing from start to target,
  q_8        retreat away from the door at the target angle.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from sim.robot.gripper import TIP_RADIUS
from sim.world import LoadedAsset, World

HORIZON = 8


@dataclass(frozen=True)
class PushConfig:
    horizon: int = HORIZON
    max_angle: float = 1.57
    min_delta: float = 0.08  # smallest angle change a trajectory asks for
    close_start_min: float = 0.10
    open_start_min: float = 0.12  # the tool needs a gap between door and body
    p_extreme_target: float = 0.25  # chance the target is fully closed / fully open
    radius_frac_close: tuple[float, float] = (0.35, 0.95)
    radius_frac_open: tuple[float, float] = (0.6, 0.95)
    height_frac: tuple[float, float] = (0.15, 0.85)
    standoff: tuple[float, float] = (0.005, 0.03)
    retreat: tuple[float, float] = (0.03, 0.08)
    contact_margin: float = 0.002
    local_window: float = 0.02  # m, neighbourhood used to find the local door face

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass
class PushPlan:
    direction: int  # +1 open, -1 close
    start_angle: float
    target_angle: float
    radius: float  # contact distance from the hinge, m
    height: float  # contact coordinate along the hinge axis, m
    v_contact: float  # tool-centre offset from the door frame along the opening direction
    commanded: np.ndarray  # [T] door angle each waypoint is placed for
    waypoints: np.ndarray  # [T, 3] world frame

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["commanded"] = self.commanded.tolist()
        d["waypoints"] = self.waypoints.tolist()
        return d


def door_extent(la: LoadedAsset) -> tuple[float, float, float]:
    """(door length from hinge, h_min, h_max) from the door surface samples."""
    rvh = la.door_rvh
    return float(np.quantile(rvh[:, 0], 0.99)), float(rvh[:, 2].min()), float(rvh[:, 2].max())


def local_faces(la: LoadedAsset, r: float, h: float, window: float) -> tuple[float, float]:
    """(inner v, outer v) of the door surface near door coordinates (r, h)."""
    rvh = la.door_rvh
    sel = (np.abs(rvh[:, 0] - r) < window) & (np.abs(rvh[:, 2] - h) < window)
    if sel.sum() < 5:
        sel = (np.abs(rvh[:, 0] - r) < 3 * window) & (np.abs(rvh[:, 2] - h) < 3 * window)
    if sel.sum() < 5:
        raise ValueError(f"no door surface near r={r:.3f}, h={h:.3f}")
    v = rvh[sel, 1]
    return float(v.min()), float(v.max())


def door_point_world(world: World, la: LoadedAsset, angle: float, rvh: np.ndarray) -> np.ndarray:
    """World position of door coordinates `rvh` [..., 3] with the door at `angle`."""
    world.set_angle(la, angle)
    origin, basis = world.door_basis(la)
    return origin + np.asarray(rvh) @ basis.T


def sample_angles(
    rng: np.random.Generator, cfg: PushConfig, theta_max: float
) -> tuple[int, float, float]:
    """(direction, start, target) covering opening and closing, small and large changes."""
    hi = min(cfg.max_angle, theta_max)
    direction = 1 if rng.random() < 0.5 else -1
    if direction < 0:
        start = rng.uniform(max(cfg.close_start_min, cfg.min_delta), hi)
        target = (
            0.0 if rng.random() < cfg.p_extreme_target else rng.uniform(0.0, start - cfg.min_delta)
        )
    else:
        start = rng.uniform(cfg.open_start_min, hi - cfg.min_delta)
        target = (
            hi if rng.random() < cfg.p_extreme_target else rng.uniform(start + cfg.min_delta, hi)
        )
    return direction, float(start), float(target)


def plan_push(
    world: World,
    la: LoadedAsset,
    start: float,
    target: float,
    rng: np.random.Generator,
    cfg: PushConfig | None = None,
    radius_frac: float | None = None,
    height_frac: float | None = None,
) -> PushPlan:
    """Waypoints pushing the door of `la` (already posed in `world`) from `start` to `target`."""
    cfg = cfg or PushConfig()
    if cfg.horizon < 4:
        raise ValueError(f"horizon must be >= 4, got {cfg.horizon}")
    direction = 1 if target > start else -1
    length, h_lo, h_hi = door_extent(la)
    rng_r = cfg.radius_frac_open if direction > 0 else cfg.radius_frac_close
    rf = float(rng.uniform(*rng_r)) if radius_frac is None else radius_frac
    hf = float(rng.uniform(*cfg.height_frac)) if height_frac is None else height_frac
    r = rf * length
    h = h_lo + hf * (h_hi - h_lo)
    v_in, v_out = local_faces(la, r, h, cfg.local_window)
    rho = TIP_RADIUS + cfg.contact_margin
    v_c = v_out + rho if direction < 0 else v_in - rho
    standoff = float(rng.uniform(*cfg.standoff))
    retreat = float(rng.uniform(*cfg.retreat))
    if direction > 0:
        # Inside the gap the tool can only back off as far as the gap allows.
        gap = max(r * np.sin(start) - 2 * TIP_RADIUS, 0.0)
        standoff = min(standoff, 0.4 * gap)
        gap_t = max(r * np.sin(target) - 2 * TIP_RADIUS, 0.0)
        retreat = min(retreat, 0.4 * gap_t)
    n_push = cfg.horizon - 2  # q_2 .. q_{T-1}
    steps = rng.uniform(0.5, 1.5, size=n_push)  # random easing, monotone
    frac = np.cumsum(steps) / steps.sum()
    commanded = np.concatenate([[start], start + (target - start) * frac, [target]])
    away = -direction  # v offset sign that moves the tool off the door surface
    wps = [door_point_world(world, la, start, [r, v_c + away * standoff, h])]
    for phi in commanded[1:-1]:
        wps.append(door_point_world(world, la, float(phi), [r, v_c, h]))
    wps.append(door_point_world(world, la, target, [r, v_c + away * retreat, h]))
    world.set_angle(la, start)
    return PushPlan(
        direction=direction,
        start_angle=float(start),
        target_angle=float(target),
        radius=float(r),
        height=float(h),
        v_contact=float(v_c),
        commanded=commanded.astype(np.float64),
        waypoints=np.asarray(wps, dtype=np.float64),
    )
