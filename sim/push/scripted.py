"""Scripted push policy with ground-truth door geometry.

Three primitives, all plain tool-tip waypoints:
- closing pushes the door's outer face;
- opening pushes its inner face from inside the gap near the free edge (a thin tool, as in
  the paper's real-robot setup); this needs a gap, so it cannot start from a closed door;
- opening by the handle, on doors that have one: press the handle's free-edge side towards
  the hinge and ride the opening arc. Contact friction and the handle's lever arm carry the
  door along, so this opens a door from fully closed.
The tool tip rides on the door at fixed (r, v, h) door coordinates (r from the hinge, v along
the opening motion, h along the axis).

Waypoint layout (T = 8, see docs/CONVENTIONS.md):
  q_1        pre-contact at the start angle (z_2 == z_1): well off the outer face when closing,
             mid-gap when opening, so a few cm of perception error keep it on the right side,
  q_2..q_7   on the door arc, the commanded angle easing from start to target (by the
             handle: q_2 presses the handle at the start angle, q_3..q_7 ride the arc),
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
    # Handle-less doors ajar by less than open_start_min: plan_push opens them from the
    # narrow_open_floor up, the contact moved out towards the free edge until the gap there
    # clears the tool by narrow_gap_margin. With narrow_open_p > 0 the data also starts that
    # many handle-less openings in the band. Off by default: retrained on such data (p = 0.1)
    # the samplers opened no more of Table II's narrow starts
    # (docs/decisions/0008-narrow-gap-demonstrations.md).
    narrow_open_p: float = 0.0
    narrow_open_min: float = 0.05
    narrow_gap_margin: float = 0.004  # m of free gap beyond the tool's diameter
    p_extreme_target: float = 0.25  # chance the target is fully closed / fully open
    radius_frac_close: tuple[float, float] = (0.35, 0.95)
    radius_frac_open: tuple[float, float] = (0.6, 0.95)
    height_frac: tuple[float, float] = (0.15, 0.85)
    # Approach margins: a perceived door is off by a few cm, and a pre-contact waypoint that
    # lands on the wrong side of the door (or inside it) fails the push. Closing approaches
    # from well outside the outer face; opening enters the middle of the gap.
    standoff_close: tuple[float, float] = (0.03, 0.07)
    standoff_open_gap_frac: tuple[float, float] = (0.3, 0.5)  # of the free gap
    standoff_open_max: float = 0.07
    # opening by the handle (doors with one): always from starts without a gap, else with
    # this chance; a fully closed start (exactly 0) has its own chance on handled doors
    handle_open_p: float = 0.15
    closed_start_p: float = 0.2
    handle_standoff: tuple[float, float] = (0.008, 0.02)  # q_1 beyond the handle's side
    # the press is commanded past the handle's side face: the force-limited tip stops on it and
    # keeps pressing, and a handle perceived up to ~1 cm off is still caught
    handle_press: tuple[float, float] = (0.005, 0.015)
    retreat: tuple[float, float] = (0.03, 0.08)
    contact_margin: float = 0.002
    local_window: float = 0.02  # m, neighbourhood used to find the local door face

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass(frozen=True)
class HandleExtent:
    """A handle as the door surface standing off the outer face, in door coordinates."""

    r_lo: float
    r_hi: float  # free-edge side face
    v_face: float  # the door's outer face
    v_hi: float  # the handle's far face
    h_lo: float
    h_hi: float


def handle_extent(la: LoadedAsset, min_standoff: float = 0.008) -> HandleExtent | None:
    """The door's handle, found as door-surface samples more than `min_standoff` proud of the
    outer face (most samples lie on the door slab); None when the door has none. Works for any
    loaded URDF, not only procedural microwaves."""
    rvh = la.door_rvh
    if len(rvh) == 0:
        return None
    v_face = float(np.quantile(rvh[:, 1], 0.9))
    h = rvh[rvh[:, 1] > v_face + min_standoff]
    if len(h) < 10:
        return None
    r_lo, r_hi = float(h[:, 0].min()), float(h[:, 0].max())
    # the outer face proper: the slab's outermost samples beside the handle (local, as the
    # door frame's e_r may be tilted a little against the slab)
    r = rvh[:, 0]
    beside = ((r > r_lo - 0.03) & (r < r_lo - 0.003)) | ((r > r_hi + 0.003) & (r < r_hi + 0.03))
    slab = rvh[beside & (rvh[:, 2] >= h[:, 2].min()) & (rvh[:, 2] <= h[:, 2].max())]
    if len(slab):
        v_face = float(slab[:, 1].max())
    return HandleExtent(
        r_lo,
        r_hi,
        v_face,
        float(h[:, 1].max()),
        float(h[:, 2].min()),
        float(h[:, 2].max()),
    )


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
    primitive: str = "face"  # "face" (outer face / inside the gap) or "handle"

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["commanded"] = self.commanded.tolist()
        d["waypoints"] = self.waypoints.tolist()
        return d


def door_extent(la: LoadedAsset) -> tuple[float, float, float]:
    """(door length from hinge, h_min, h_max) from the door surface samples."""
    rvh = la.door_rvh
    return float(np.quantile(rvh[:, 0], 0.99)), float(rvh[:, 2].min()), float(rvh[:, 2].max())


def door_faces(la: LoadedAsset) -> tuple[float, float]:
    """(inner v, outer v) of the whole door surface (1 % / 99 % quantiles, so a stray
    sample does not move a face)."""
    v = la.door_rvh[:, 1]
    return float(np.quantile(v, 0.01)), float(np.quantile(v, 0.99))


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


def narrow_open_floor(cfg: PushConfig, door_length: float) -> float:
    """Smallest start angle a handle-less door opens from: the gap at the outermost contact
    radius clears the tool by `narrow_gap_margin`."""
    need = 2 * TIP_RADIUS + cfg.narrow_gap_margin
    reach = cfg.radius_frac_open[1] * door_length
    if need >= reach:
        return float("inf")
    return max(cfg.narrow_open_min, float(np.arcsin(need / reach)))


def sample_angles(
    rng: np.random.Generator,
    cfg: PushConfig,
    theta_max: float,
    has_handle: bool = False,
    door_length: float | None = None,
) -> tuple[int, float, float]:
    """(direction, start, target) covering opening and closing, small and large changes.
    Doors with a handle can also be opened from closed (the handle primitive); handle-less
    doors from a narrow gap when `door_length` is given (see `narrow_open_floor`)."""
    hi = min(cfg.max_angle, theta_max)
    direction = 1 if rng.random() < 0.5 else -1
    if direction < 0:
        start = rng.uniform(max(cfg.close_start_min, cfg.min_delta), hi)
        target = (
            0.0 if rng.random() < cfg.p_extreme_target else rng.uniform(0.0, start - cfg.min_delta)
        )
    else:
        if has_handle:
            closed = rng.random() < cfg.closed_start_p
            start = 0.0 if closed else rng.uniform(0.0, hi - cfg.min_delta)
        else:
            floor = narrow_open_floor(cfg, door_length) if door_length else float("inf")
            # p = 0 draws nothing, so the default data are those of earlier versions
            narrow = cfg.narrow_open_p > 0 and floor < cfg.open_start_min
            if narrow and rng.random() < cfg.narrow_open_p:
                start = rng.uniform(floor, cfg.open_start_min)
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
    if direction > 0:
        handle = handle_extent(la)
        if handle is not None and (start < cfg.open_start_min or rng.random() < cfg.handle_open_p):
            return plan_handle_push(world, la, handle, start, target, rng, cfg, height_frac)
    length, h_lo, h_hi = door_extent(la)
    rng_r = cfg.radius_frac_open if direction > 0 else cfg.radius_frac_close
    if direction > 0 and start < cfg.open_start_min:
        # a narrow gap: only contacts far enough out clear the tool
        floor = narrow_open_floor(cfg, length)
        if start < floor:
            raise ValueError(
                f"cannot open from {start:.3f} rad: the gap is narrower than the tool and "
                f"the door has no handle (it opens from {min(floor, cfg.open_start_min):.3f} rad)"
            )
        r_fit = (2 * TIP_RADIUS + cfg.narrow_gap_margin) / np.sin(start) / length
        rng_r = (max(rng_r[0], float(r_fit)), rng_r[1])
        if radius_frac is not None and radius_frac < rng_r[0]:
            raise ValueError(
                f"radius_frac {radius_frac:.2f} leaves no gap for the tool at {start:.3f} rad "
                f"(needs >= {rng_r[0]:.2f})"
            )
    rf = float(rng.uniform(*rng_r)) if radius_frac is None else radius_frac
    hf = float(rng.uniform(*cfg.height_frac)) if height_frac is None else height_frac
    r = rf * length
    h = h_lo + hf * (h_hi - h_lo)
    v_in, v_out = local_faces(la, r, h, cfg.local_window)
    rho = TIP_RADIUS + cfg.contact_margin
    v_c = v_out + rho if direction < 0 else v_in - rho
    retreat = float(rng.uniform(*cfg.retreat))
    if direction < 0:
        standoff = float(rng.uniform(*cfg.standoff_close))
    else:
        # Inside the gap the tool can only back off as far as the gap allows.
        gap = max(r * np.sin(start) - 2 * TIP_RADIUS, 0.0)
        standoff = min(float(rng.uniform(*cfg.standoff_open_gap_frac)) * gap, cfg.standoff_open_max)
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


def plan_handle_push(
    world: World,
    la: LoadedAsset,
    handle: HandleExtent,
    start: float,
    target: float,
    rng: np.random.Generator,
    cfg: PushConfig | None = None,
    height_frac: float | None = None,
) -> PushPlan:
    """Open the door by pressing the free-edge side of its handle towards the hinge."""
    cfg = cfg or PushConfig()
    if target <= start:
        raise ValueError("the handle primitive only opens doors")
    rho = TIP_RADIUS + cfg.contact_margin
    hf = float(rng.uniform(0.25, 0.75)) if height_frac is None else height_frac
    h = handle.h_lo + hf * (handle.h_hi - handle.h_lo)
    # tool centre clear of the door face, with its contact on the handle's side face
    v_lo = handle.v_face + rho
    v_c = float(rng.uniform(v_lo, max(v_lo, handle.v_hi - 0.004)))
    r_free = handle.r_hi + rho
    r_q1 = r_free + float(rng.uniform(*cfg.handle_standoff))
    r_press = handle.r_hi + TIP_RADIUS - float(rng.uniform(*cfg.handle_press))
    retreat = float(rng.uniform(*cfg.retreat))
    n_ride = cfg.horizon - 3  # q_3 .. q_{T-1}
    steps = rng.uniform(0.5, 1.5, size=n_ride)
    frac = np.cumsum(steps) / steps.sum()
    commanded = np.concatenate([[start, start], start + (target - start) * frac, [target]])
    wps = [
        door_point_world(world, la, start, [r_q1, v_c, h]),
        door_point_world(world, la, start, [r_press, v_c, h]),
    ]
    for phi in commanded[2:-1]:
        wps.append(door_point_world(world, la, float(phi), [r_press, v_c, h]))
    # off the handle towards the free edge and away from the door
    wps.append(door_point_world(world, la, target, [r_free + retreat, v_c + retreat, h]))
    world.set_angle(la, start)
    return PushPlan(
        direction=1,
        start_angle=float(start),
        target_angle=float(target),
        radius=float(r_press),
        height=float(h),
        v_contact=float(v_c),
        commanded=commanded.astype(np.float64),
        waypoints=np.asarray(wps, dtype=np.float64),
        primitive="handle",
    )
