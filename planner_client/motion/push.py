"""Turn tool waypoints [K, 3] into a joint path [n, 8] for the Panda on its rail.

The waypoints are targets of the push tool's tip (`push_tool_tip`, sim.robot.panda
TOOL_TIP_LINK: the centre of a sphere as large as the floating tool the samplers' data was
collected with), not of the hand. The push is executed with a fixed tool orientation: every
waypoint is an IK target of the tip, each solved seeded from the previous answer so the arm
does not reconfigure mid-push. The push segment is then interpolated finely in joint space
and its tip deviation from the straight Cartesian segments is measured (segments are
bisected with an extra IK point while it is too large). Finally, unless
`PushMotionConfig(approach=False)`, an approach from the robot's current configuration to
the first waypoint's configuration is planned around the given obstacles. It ends
straight: the tip descends vertically from above the obstacles to `insertion` behind the
first waypoint, then slides along the tool's own axis into it (only the space the shaft
occupies at the first waypoint), and `plan_motion` plans the rest with `approach_clearance`
(an observed cloud misses parts of the object). Where the descent cannot be had the
approach ends with the insertion alone, and where that cannot be had either it is planned
straight to the first waypoint with `approach_margin`. At the first waypoint the arm up to
the wrist must keep `arm_clearance` from the obstacles (other IK answers are tried).

Orientations are named "AXIS/FINGERS": where the tool points (from the hand to the tip) and
where the fingers point (the hand's z), both relative to u, the waypoints' main horizontal
motion:
- AXIS "push": along u (the hand trails the tip: head-on pushing, e.g. closing a door);
  "side+" / "side-": horizontal, left / right of u (reaching along a gap with the hand
  outside it, e.g. opening from inside the gap); "down": pointing down;
- FINGERS, perpendicular to AXIS: "down", "up", "push" (+u), "back" (-u), "left", "right"
  (left = up x u). The wrist sits on the side opposite the fingers.
"auto" tries AUTO_ORDER in order; the first that passes IK, the deviation check and the
approach planning wins.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from planner_client.motion.collision import DOF, CollisionChecker, preserved_configuration
from planner_client.motion.ik import solve_ik
from planner_client.motion.planner import MotionConfig, plan_motion
from sim.push.arm import ArmExecConfig, path_times
from sim.push.execute import ExecConfig
from sim.robot.panda import TOOL_LINKS, TOOL_TIP_LINK, Panda

_UP = np.array([0.0, 0.0, 1.0])
_AXIS_DIRECTION = {"push": "push", "side+": "left", "side-": "right", "down": "down"}
# where the fingers may point for each tool axis: the four directions perpendicular to it
_FINGERS = {
    "push": ("down", "up", "left", "right"),
    "side+": ("down", "up", "push", "back"),
    "side-": ("down", "up", "push", "back"),
    "down": ("push", "back", "left", "right"),
}
TOOL_AXES = tuple(_FINGERS)
ORIENTATIONS = tuple(f"{a}/{f}" for a, fs in _FINGERS.items() for f in fs)
# head-on with the wrist above the hand first, then along a gap (the hand outside it), the
# hand lying flat, the tool pointing down, and the wrist below the hand last
AUTO_ORDER = (
    "push/down",
    "side+/down",
    "side-/down",
    "push/left",
    "push/right",
    "side+/push",
    "side-/push",
    "side+/back",
    "side-/back",
    "down/push",
    "down/back",
    "down/left",
    "down/right",
    "push/up",
    "side+/up",
    "side-/up",
)


@dataclass(frozen=True)
class PushMotionConfig:
    orientation: str = "auto"  # one of ORIENTATIONS or "auto" (`order` in order)
    order: tuple[str, ...] = AUTO_ORDER  # the orientations "auto" tries, first to last
    # False: the push alone, from the first waypoint's configuration (the caller plans how
    # the robot gets there; that configuration still clears the obstacles by approach_margin)
    approach: bool = True
    ik_restarts: int = 20
    pos_tol: float = 0.004  # m, IK position tolerance per waypoint
    orn_tol: float = 0.05  # rad
    push_resolution: float = 0.01  # largest joint step (rad / m) of the push segment
    max_deviation: float = 0.005  # m, allowed tip deviation of the interpolated push
    max_bisections: int = 3  # extra IK points per segment while the deviation is too large
    max_joint_jump: float = 1.0  # rad: consecutive waypoint solutions further apart = flip
    approach_margin: float = 0.003  # m, clearance of the approach (and its goal) to obstacles
    approach_time_s: float = 2.0
    # largest joint step of the approach's collision checks (rad / m): the 1 cm tool swept
    # by 0.05 rad steps (MotionConfig's default) at ~0.8 m tunnels through a thin door
    approach_resolution: float = 0.02
    # The approach ends by sliding the tip `insertion` m along the tool's own axis into the
    # first waypoint: that sweeps the tip only where the shaft lies at the first waypoint,
    # so a tool threaded into a gap gets there without crossing the door. The planned part
    # before it keeps `approach_clearance` from the obstacles: an observed cloud misses
    # parts of the object (its unseen side, sparse points), which 3 mm does not cover.
    # insertion 0: plan straight to the first waypoint. When the insertion or the planned
    # part with that clearance fails, the approach is planned straight to the first waypoint
    # with approach_margin.
    insertion: float = 0.08
    approach_clearance: float = 0.02
    # Before the insertion the tip descends vertically from this far above the obstacles'
    # top (their bounding boxes): the planned part stays above the object, where a camera
    # looking at it has seen what there is, and the descent sweeps only the space above
    # the insertion's start. None: no descent.
    descent_clearance: float | None = 0.05
    # The arm up to the wrist keeps this from the obstacles at the first waypoint (an
    # observed cloud misses parts of the object; the tool and hand must come close), trying
    # up to arm_retries other IK answers. 0: not checked.
    arm_clearance: float = 0.04
    arm_retries: int = 4
    seed: int = 0
    # Push timing, the floating tool's (sim.push.execute.ExecConfig): a stiff arm does not
    # give way like the force-limited tool, so the tip must stop at rest at each waypoint or
    # the door coasts past it
    push_speed: float = ExecConfig().speed  # m/s average between waypoints
    min_segment_s: float = ExecConfig().min_segment_s
    dwell_s: float = ExecConfig().dwell_s
    approach_speeds: ArmExecConfig = field(default_factory=ArmExecConfig)

    def __post_init__(self) -> None:
        if self.orientation not in (*ORIENTATIONS, "auto"):
            raise ValueError(
                f"orientation must be one of {(*ORIENTATIONS, 'auto')}, got {self.orientation!r}"
            )
        bad = [o for o in self.order if o not in ORIENTATIONS]
        if bad or not self.order or len(set(self.order)) != len(self.order):
            raise ValueError(f"order must name distinct orientations of {ORIENTATIONS}, got {bad}")
        for name in (
            "pos_tol",
            "orn_tol",
            "push_resolution",
            "max_deviation",
            "max_joint_jump",
            "approach_resolution",
        ):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        for name in ("insertion", "approach_clearance", "arm_clearance"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.descent_clearance is not None and not (
            np.isfinite(self.descent_clearance) and self.descent_clearance >= 0
        ):
            raise ValueError(
                f"descent_clearance must be >= 0 or None, got {self.descent_clearance!r}"
            )
        if self.arm_retries < 0:
            raise ValueError(f"arm_retries must be >= 0, got {self.arm_retries!r}")
        if self.ik_restarts < 1 or self.max_bisections < 0:
            raise ValueError("ik_restarts must be >= 1 and max_bisections >= 0")


@dataclass
class ArmPushPlan:
    """A joint path [n, 8]: rows [0, push_start] approach, [push_start, n) the push
    (push_start == 0 when planned without the approach)."""

    ok: bool
    path: np.ndarray  # [n, 8]; [0, 8] when not ok
    times: np.ndarray  # [n] s, when each row is reached (for sim.push.arm.execute_arm_path)
    push_start: int  # row of the first waypoint's configuration
    waypoint_rows: list[int]  # row of each waypoint's configuration in `path`
    failure: str | None  # None, "ik", "deviation" or "approach"
    reason: str
    failed_waypoint: int | None  # index into the waypoints for IK failures
    orientation: str  # the one used (or the last tried)
    quaternion: np.ndarray  # xyzw of the tool tip frame (push_tool_tip)
    max_deviation: float  # m, tool tip deviation of the push from the Cartesian segments
    ik_time_s: float
    approach_time_s: float
    total_time_s: float
    tried: dict[str, str] = field(default_factory=dict)  # orientation -> outcome
    # how the approach ended: "descent" (from above the obstacles, then the insertion),
    # "insertion" (along the tool axis), "direct" (planned to the first waypoint), "none"
    # (approach=False, or not planned)
    approach: str = "none"
    straight_start: int = -1  # row where the straight end of the approach begins


def _check_waypoints(waypoints: Any) -> np.ndarray:
    try:
        w = np.asarray(waypoints, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"waypoints must be a [K, 3] array of numbers: {e}") from None
    if w.ndim != 2 or w.shape[1] != 3 or len(w) < 2:
        raise ValueError(f"waypoints must have shape [K, 3] with K >= 2, got shape {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("waypoints contain NaN or inf")
    return w


def _matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrix -> quaternion xyzw (Shepperd's method, numerically safe)."""
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0, 0.0, 0.0, (r[k, j] - r[j, k]) / s]
        q[i] = s / 4
        q[j] = (r[j, i] + r[i, j]) / s
        q[k] = (r[k, i] + r[i, k]) / s
    out: np.ndarray = np.asarray(q) / np.linalg.norm(q)
    return out


def push_direction(waypoints: np.ndarray) -> np.ndarray:
    """Unit horizontal direction of the main motion: the contact waypoints (without the
    pre-contact first and the retreat last) when there are enough, else first to last."""
    w = np.asarray(waypoints, dtype=np.float64)
    for a, b in ((1, len(w) - 2), (0, len(w) - 1), (0, 1)):
        if 0 <= a < b < len(w):
            d = w[b] - w[a]
            d[2] = 0.0
            if np.linalg.norm(d) > 1e-3:
                unit: np.ndarray = d / np.linalg.norm(d)
                return unit
    return np.array([0.0, 1.0, 0.0])


def _directions(u: np.ndarray) -> dict[str, np.ndarray]:
    left = np.cross(_UP, u)
    return {"push": u, "back": -u, "left": left, "right": -left, "up": _UP, "down": -_UP}


def tool_quaternion(name: str, direction: np.ndarray) -> np.ndarray:
    """Quaternion xyzw of the tool tip frame (`push_tool_tip`: z along the tool, x where the
    fingers point) for orientation `name` ("AXIS/FINGERS") and horizontal motion
    `direction` (unit)."""
    if name not in ORIENTATIONS:
        raise ValueError(f"orientation must be one of {ORIENTATIONS}, got {name!r}")
    axis, fingers = name.split("/")
    d = _directions(np.asarray(direction, dtype=np.float64))
    z, x = d[_AXIS_DIRECTION[axis]], d[fingers]
    return _matrix_to_quat(np.stack([x, np.cross(z, x), z], axis=1))


grasp_quaternion = tool_quaternion  # the name from before the tool (then: the grasp frame's)


def _ee(panda: Panda, checker: CollisionChecker, q: np.ndarray) -> np.ndarray:
    checker.set(q)
    st = panda.client.getLinkState(
        panda.body, panda.link[TOOL_TIP_LINK], computeForwardKinematics=True
    )
    return np.asarray(st[4])


def _seg_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = float(np.clip((p - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def _inverse_smoothstep(s: np.ndarray) -> np.ndarray:
    """tau with 3 tau^2 - 2 tau^3 = s on [0, 1]."""
    tau: np.ndarray = 0.5 - np.sin(np.arcsin(1.0 - 2.0 * np.clip(s, 0.0, 1.0)) / 3.0)
    return tau


def _time_push(
    push: np.ndarray, wp_rows: list[int], wps: np.ndarray, cfg: PushMotionConfig
) -> tuple[np.ndarray, list[int], np.ndarray]:
    """Push rows with a dwell row after each waypoint, their waypoint rows and times [n]:
    each segment between waypoints eases in and out (smoothstep in time) over
    max(min_segment_s, 1.5 * length / push_speed), like the floating tool."""
    rows, times, out_rows = [push[0]], [0.0], [0]
    t = 0.0
    for i in range(1, len(wp_rows)):
        seg = push[wp_rows[i - 1] : wp_rows[i] + 1]
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(seg, axis=0), axis=1))])
        frac = arc[1:] / arc[-1] if arc[-1] > 0 else np.linspace(0, 1, len(seg))[1:]
        dist = float(np.linalg.norm(wps[i] - wps[i - 1]))
        dur = max(cfg.min_segment_s, 1.5 * dist / cfg.push_speed)
        # strictly increasing times even for rows that barely move
        tau = np.maximum.accumulate(_inverse_smoothstep(frac))
        tau = tau + 1e-6 * np.arange(1, len(tau) + 1) / len(tau)
        rows.extend(seg[1:])
        times.extend(t + dur * tau)
        t = times[-1]
        out_rows.append(len(rows) - 1)
        rows.append(seg[-1])  # dwell: hold the waypoint so the arm and door settle
        t += cfg.dwell_s
        times.append(t)
    return np.asarray(rows), out_rows, np.asarray(times)


class _Fail(Exception):
    def __init__(self, kind: str, reason: str, index: int | None = None) -> None:
        super().__init__(reason)
        self.kind, self.reason, self.index = kind, reason, index


_ARM_SIDE_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger", *TOOL_LINKS)


def _arm_clear(
    panda: Panda,
    checker: CollisionChecker,
    q: np.ndarray,
    obstacles: tuple[int, ...],
    clearance: float,
) -> bool:
    """Whether every link up to the wrist (all but the hand, fingers and tool) keeps
    `clearance` from `obstacles` at `q`."""
    checker.set(q)
    near = {panda.link[n] for n in _ARM_SIDE_LINKS}
    c = panda.client
    for o in obstacles:
        for pt in c.getClosestPoints(panda.body, o, clearance):
            if pt[3] not in near and pt[8] < clearance:
                return False
    return True


def _push_chain(
    panda: Panda,
    checker: CollisionChecker,
    wps: np.ndarray,
    quat: np.ndarray,
    start: np.ndarray,
    cfg: PushMotionConfig,
    rng: np.random.Generator,
    first_obstacles: tuple[int, ...],
) -> tuple[np.ndarray, list[int], float]:
    """Dense push path, the row of each waypoint in it, and the max deviation."""

    def ik(pos: np.ndarray, seed_q: np.ndarray, obstacles: tuple[int, ...], margin: float):  # type: ignore[no-untyped-def]
        checker.set(seed_q)  # solve_ik's first attempt starts from the current configuration
        return solve_ik(
            panda,
            pos,
            quat,
            rng=rng,
            restarts=cfg.ik_restarts,
            pos_tol=cfg.pos_tol,
            orn_tol=cfg.orn_tol,
            obstacles=obstacles,
            margin=margin,
            link=TOOL_TIP_LINK,
        )

    qs = []
    prev = start
    for i, wp in enumerate(wps):
        # the first waypoint is where the approach ends: it must clear the obstacles; the
        # push waypoints are in contact by design, so only self-collision is checked there
        obs, margin = (first_obstacles, cfg.approach_margin) if i == 0 else ((), 0.0)
        q = ik(wp, prev, obs, margin)
        if q is None:
            raise _Fail("ik", f"IK failed at waypoint {i} ({np.round(wp, 3).tolist()})", i)
        if i == 0 and cfg.arm_clearance > 0:
            # the arm behind the hand keeps off what the obstacles may hide; other arm
            # configurations reaching the same pose are tried from random seeds
            for _ in range(cfg.arm_retries):
                if _arm_clear(panda, checker, q, first_obstacles, cfg.arm_clearance):
                    break
                q = ik(wp, rng.uniform(checker.lower, checker.upper), obs, margin)
                if q is None:
                    break
            if q is None or not _arm_clear(panda, checker, q, first_obstacles, cfg.arm_clearance):
                raise _Fail(
                    "ik",
                    f"no IK answer at waypoint 0 keeps the arm {cfg.arm_clearance * 100:.0f} cm "
                    "from the obstacles",
                    0,
                )
        jump = float(np.max(np.abs(q[1:] - prev[1:])))  # arm joints; the rail may slide
        if i > 0 and jump > cfg.max_joint_jump:
            raise _Fail(
                "ik",
                f"IK at waypoint {i} jumps {jump:.2f} rad from "
                f"waypoint {i - 1} (arm reconfiguration)",
                i,
            )
        qs.append(q)
        prev = q

    rows: list[np.ndarray] = [qs[0]]
    wp_rows = [0]
    max_dev = 0.0

    def segment(qa: np.ndarray, qb: np.ndarray, pa: np.ndarray, pb: np.ndarray, depth: int) -> None:
        nonlocal max_dev
        n = max(1, int(np.ceil(float(np.max(np.abs(qb - qa))) / cfg.push_resolution)))
        dense = [qa + (qb - qa) * (k / n) for k in range(1, n + 1)]
        dev = max(_seg_distance(_ee(panda, checker, q), pa, pb) for q in dense)
        if dev > cfg.max_deviation and depth < cfg.max_bisections:
            mid = 0.5 * (pa + pb)
            qm = ik(mid, qa, (), 0.0)
            if qm is not None and float(np.max(np.abs(qm[1:] - qa[1:]))) <= cfg.max_joint_jump:
                segment(qa, qm, pa, mid, depth + 1)
                segment(qm, qb, mid, pb, depth + 1)
                return
        max_dev = max(max_dev, dev)
        rows.extend(dense)

    for i in range(1, len(qs)):
        segment(qs[i - 1], qs[i], wps[i - 1], wps[i], 0)
        wp_rows.append(len(rows) - 1)
    path = np.asarray(rows)
    for k, q in enumerate(path):
        why = checker.collision(q)
        if why is not None:
            wi = int(np.searchsorted(wp_rows, k))
            raise _Fail("ik", f"push row {k} (towards waypoint {wi}) is invalid: {why}", wi)
    if max_dev > cfg.max_deviation:
        raise _Fail("deviation", f"push deviates {max_dev * 1000:.1f} mm from the waypoints")
    return path, wp_rows, max_dev


def _straight_leg(
    panda: Panda,
    start_pt: np.ndarray,
    end_pt: np.ndarray,
    quat: np.ndarray,
    q_end: np.ndarray,
    cfg: PushMotionConfig,
    rng: np.random.Generator,
    checker: CollisionChecker,
) -> np.ndarray | None:
    """Rows [m, 8] moving the tip in a straight line from `start_pt` to `end_pt` at the
    fixed orientation `quat`, ending exactly at `q_end` (whose tip is at `end_pt`): IK every
    2 cm, chained backwards from `q_end`, interpolated at `push_resolution`; every row must
    pass `checker` and stay within `max_deviation` of the line. None when any of it fails."""
    length = float(np.linalg.norm(end_pt - start_pt))
    n = max(1, int(np.ceil(length / 0.02)))
    qs = [q_end]
    for k in range(n - 1, -1, -1):  # backwards from the end, each seeded by the last
        checker.set(qs[-1])
        q = solve_ik(
            panda,
            start_pt + (end_pt - start_pt) * (k / n),
            quat,
            rng=rng,
            restarts=cfg.ik_restarts,
            pos_tol=cfg.pos_tol,
            orn_tol=cfg.orn_tol,
            link=TOOL_TIP_LINK,
        )
        if q is None or float(np.max(np.abs(q[1:] - qs[-1][1:]))) > cfg.max_joint_jump:
            return None
        qs.append(q)
    qs.reverse()
    rows = [qs[0]]
    for qa, qb in zip(qs[:-1], qs[1:], strict=True):
        m = max(1, int(np.ceil(float(np.max(np.abs(qb - qa))) / cfg.push_resolution)))
        rows.extend(qa + (qb - qa) * (k / m) for k in range(1, m))
        rows.append(qb)  # exactly: the leg ends where the next part starts
    for q in rows:
        if _seg_distance(_ee(panda, checker, q), start_pt, end_pt) > cfg.max_deviation:
            return None
        if not checker.is_valid(q):
            return None
    return np.asarray(rows)


def _approach_tail(
    panda: Panda,
    wp: np.ndarray,
    quat: np.ndarray,
    q_first: np.ndarray,
    cfg: PushMotionConfig,
    rng: np.random.Generator,
    obstacles: tuple[int, ...],
    top: float | None,
) -> tuple[np.ndarray, str] | None:
    """The approach's straight end [m, 8] (last row `q_first`): a descent of the tip from
    `top` (when given and above) at the fixed orientation, then the insertion along the tool
    axis into `wp`; its first row `approach_clearance` clear of the obstacles, every row
    `approach_margin` clear, and "descent" or "insertion" (when the descent could not be
    had). None when neither can be had."""
    axis = np.asarray(panda.client.getMatrixFromQuaternion(quat.tolist())).reshape(3, 3)[:, 2]
    pre = wp - axis * cfg.insertion
    near = CollisionChecker(panda, obstacles, cfg.approach_margin)
    far = CollisionChecker(panda, obstacles, cfg.approach_clearance)
    with preserved_configuration(panda):
        tail = _straight_leg(panda, pre, wp, quat, q_first, cfg, rng, near)
        if tail is None:
            return None
        if top is not None and top > pre[2] + 0.02:
            above = np.array([pre[0], pre[1], top])
            down = _straight_leg(panda, above, pre, quat, tail[0], cfg, rng, near)
            if down is not None and far.is_valid(down[0]):
                return np.concatenate([down, tail[1:]]), "descent"
        if not far.is_valid(tail[0]):
            return None
    return tail, "insertion"


def _approach_config(cfg: PushMotionConfig, clear: bool) -> MotionConfig:
    """The approach's planner settings: `approach_clearance` to the start of an insertion,
    `approach_margin` straight to the first waypoint."""
    return MotionConfig(
        time_limit_s=cfg.approach_time_s,
        seed=cfg.seed,
        resolution=cfg.approach_resolution,
        margin=cfg.approach_clearance if clear else cfg.approach_margin,
    )


def plan_arm_push(
    panda: Panda,
    waypoints: Sequence[Sequence[float]] | np.ndarray,
    obstacles: Iterable[int] = (),
    config: PushMotionConfig | None = None,
    start: Sequence[float] | np.ndarray | None = None,
    *,
    approach: bool | None = None,
    accept: Callable[[np.ndarray], bool] | None = None,
) -> ArmPushPlan:
    """Joint path executing tool `waypoints` [K, 3] (world frame, positions of the push
    tool's tip, `push_tool_tip`) with the Panda, approaching from `start` (default: its
    current configuration) around `obstacles` (PyBullet body ids in the robot's client, e.g.
    the object at its current state). `approach` (default: `config.approach`) False returns
    the push alone: path[0] is the first waypoint's configuration (IK seeded from `start`),
    push_start == 0, and no motion is planned. `accept` (optional) vets an orientation's
    push rows [n, 8] before its approach is planned (False: the next orientation). The
    robot's joints are restored before returning."""
    cfg = config or PushMotionConfig()
    with_approach = cfg.approach if approach is None else bool(approach)
    wps = _check_waypoints(waypoints)
    obs = tuple(obstacles)
    checker = CollisionChecker(panda, (), 0.0)  # self-collision and limits only
    q0 = panda.config() if start is None else np.asarray(start, dtype=np.float64)
    if q0.shape != (DOF,) or not np.all(np.isfinite(q0)):
        raise ValueError(f"start must be {DOF} finite numbers, got {q0!r}")
    names = cfg.order if cfg.orientation == "auto" else (cfg.orientation,)
    u = push_direction(wps)
    top = None
    if cfg.descent_clearance is not None and obs:
        top = max(panda.client.getAABB(o)[1][2] for o in obs) + cfg.descent_clearance
    t_start = time.perf_counter()
    ik_time = approach_time = 0.0
    tried: dict[str, str] = {}
    fails: dict[str, _Fail] = {}
    for name in names:
        quat = tool_quaternion(name, u)
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, ORIENTATIONS.index(name)]))
        t0 = time.perf_counter()
        try:
            with preserved_configuration(panda):
                push, wp_rows, dev = _push_chain(panda, checker, wps, quat, q0, cfg, rng, obs)
        except _Fail as err:
            ik_time += time.perf_counter() - t0
            tried[name] = f"{err.kind}: {err.reason}"
            fails[name] = err
            continue
        ik_time += time.perf_counter() - t0
        with preserved_configuration(panda):
            rejected = accept is not None and not accept(push)
        if rejected:
            fails[name] = _Fail("rejected", "the push's rows were not accepted")
            tried[name] = fails[name].reason
            continue
        path_in, kind, straight = push[:1], "none", 0
        if with_approach:
            t1 = time.perf_counter()
            kind = "direct"
            tail = None
            if cfg.insertion > 0:
                tail = _approach_tail(panda, wps[0], quat, push[0], cfg, rng, obs, top)
            plan = None
            if tail is not None:
                plan = plan_motion(panda, q0, tail[0][0], obs, _approach_config(cfg, True))
                if plan.solved:
                    path_in, kind = np.concatenate([plan.path, tail[0][1:]]), tail[1]
                    straight = len(plan.path) - 1
            if plan is None or not plan.solved:
                plan = plan_motion(panda, q0, push[0], obs, _approach_config(cfg, False))
                path_in, straight = plan.path, len(plan.path) - 1
            approach_time += time.perf_counter() - t1
            if not plan.solved:
                fails[name] = _Fail("approach", f"approach: {plan.reason}")
                tried[name] = fails[name].reason
                continue
        tried[name] = "ok"
        off = len(path_in) - 1
        push, wp_rows, t_push = _time_push(push, wp_rows, wps, cfg)
        t_app = path_times(path_in, cfg.approach_speeds)
        return ArmPushPlan(
            ok=True,
            path=np.concatenate([path_in, push[1:]]),
            times=np.concatenate([t_app, t_app[-1] + t_push[1:]]),
            push_start=off,
            waypoint_rows=[off + r for r in wp_rows],
            failure=None,
            reason="ok",
            failed_waypoint=None,
            orientation=name,
            quaternion=quat,
            max_deviation=dev,
            ik_time_s=ik_time,
            approach_time_s=approach_time,
            total_time_s=time.perf_counter() - t_start,
            tried=tried,
            approach=kind,
            straight_start=straight,
        )
    # report the failure that got furthest: the first approach failure, else the first one
    name = next((n for n, e in fails.items() if e.kind == "approach"), next(iter(fails)))
    f = fails[name]
    return ArmPushPlan(
        ok=False,
        path=np.zeros((0, DOF)),
        times=np.zeros(0),
        push_start=-1,
        waypoint_rows=[],
        failure=f.kind,
        reason=f.reason,
        failed_waypoint=f.index,
        orientation=name,
        quaternion=tool_quaternion(name, u),
        max_deviation=float("nan"),
        ik_time_s=ik_time,
        approach_time_s=approach_time,
        total_time_s=time.perf_counter() - t_start,
        tried=tried,
    )
