"""Execute gripper waypoints against an articulated object with contact physics.

`execute_waypoints` is the one execution path every evaluation uses: the disembodied tool
tip (sim.robot.gripper) starts at waypoints[0] (reached by a free-space move the planner is
responsible for), then is dragged through the remaining waypoints at a bounded speed by a
force-limited constraint; the passive door responds through contact, its joint friction and
damping. The door angle is read after each waypoint, giving states z_1..z_{K+1}.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.objects.urdf_asset import ArticulatedAsset
from sim.perception.observe import observe, observe_full  # re-exported for callers
from sim.push.reachability import start_enclosed, tool_penetration
from sim.world import TIME_STEP, LoadedAsset, World, get_world

__all__ = [
    "ExecConfig",
    "ExecutionResult",
    "execute_waypoints",
    "execute_loaded",
    "observe",
    "observe_full",
]


@dataclass(frozen=True)
class ExecConfig:
    speed: float = 0.15  # m/s average tool speed between waypoints
    min_segment_s: float = 0.08
    dwell_s: float = 0.05  # pause at each waypoint so the tip catches up
    settle_s: float = 0.3  # after the last waypoint, let the door come to rest
    penetration_tol: float = 0.006  # m; deeper contact counts as penetration
    max_door_speed: float = 15.0  # rad/s; faster means the simulation blew up
    blocked_tol: float = 0.03  # m; tip further than this from its waypoint = blocked


@dataclass
class ExecutionResult:
    """Outcome of executing K waypoints.

    states[0] is the initial angle z_1, states[k] the angle after reaching waypoint k
    (z_{k+1}); angles_per_waypoint == states[1:]; final_angle is after settling.
    """

    initial_angle: float
    final_angle: float
    angles_per_waypoint: np.ndarray  # [K]
    states: np.ndarray  # [K+1]
    reached: np.ndarray  # [K, 3] tool position at the end of each segment
    tracking_error: np.ndarray  # [K] m, |reached - waypoint|
    max_penetration: float  # m (>= 0)
    start_in_collision: bool
    stable: bool
    contact: bool  # the tool touched the object at some point
    sim_steps: int
    blocked: bool = False  # the tip ended a segment further than blocked_tol from its waypoint
    # the start lies behind a door whose gap is narrower than the tool (sim.push.reachability):
    # the teleport put the tool where no free-space move reaches
    start_enclosed: bool = False
    # how deep the teleported tool started inside the object (m), and whether that put its
    # centre inside the geometry (deeper than its radius): no free-space move reaches that
    # either, and the physics then resolves the overlap by shoving the door
    start_penetration: float = 0.0
    start_inside: bool = False
    trace: np.ndarray | None = field(default=None, repr=False)  # [S, 4] angle + tool xyz

    @property
    def start_reachable(self) -> bool:
        """The start is a place a tool can be moved to: not enclosed, centre not inside."""
        return not (self.start_enclosed or self.start_inside)


def _check_waypoints(waypoints: np.ndarray) -> np.ndarray:
    w = np.asarray(waypoints, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != 3 or len(w) < 1:
        raise ValueError(f"waypoints must have shape [K, 3] with K >= 1, got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("waypoints contain NaN or inf")
    return w


def execute_loaded(
    world: World,
    la: LoadedAsset,
    initial_angle: float,
    waypoints: np.ndarray,
    cfg: ExecConfig | None = None,
    start_position: np.ndarray | None = None,
    record_trace: bool = False,
) -> ExecutionResult:
    """Execute on an asset already posed in `world` (see `execute_waypoints`)."""
    cfg = cfg or ExecConfig()
    wps = _check_waypoints(waypoints)
    c = world.client
    world.reset_gripper()
    g = world.gripper
    world.set_angle(la, initial_angle)
    start = wps[0] if start_position is None else np.asarray(start_position, dtype=np.float64)
    g.teleport(start)
    start_pen = tool_penetration(world, la)
    start_in_collision = start_pen > 1e-3
    enclosed = start_enclosed(world, la, initial_angle, start, g.radius)

    max_pen = 0.0
    contact = False
    stable = True
    steps = 0
    trace: list[list[float]] = []
    states = [float(initial_angle)]
    reached = []

    def step() -> None:
        nonlocal max_pen, contact, stable, steps
        c.stepSimulation()
        steps += 1
        pts = c.getContactPoints(g.body, la.body)
        if pts:
            contact = True
            max_pen = max(max_pen, -min(pt[8] for pt in pts))
        if record_trace:
            trace.append([world.get_angle(la), *g.position()])

    prev = start
    for wp in wps:
        dist = float(np.linalg.norm(wp - prev))
        # Smoothstep timing: the tip starts and stops at rest at every waypoint (peak speed
        # 1.5x the average), so a pushed door is not flung past the waypoint.
        n = max(1, int(round(max(cfg.min_segment_s, 1.5 * dist / cfg.speed) / TIME_STEP)))
        for i in range(1, n + 1):
            tau = i / n
            g.set_target(prev + (wp - prev) * (3 * tau**2 - 2 * tau**3))
            step()
        for _ in range(int(round(cfg.dwell_s / TIME_STEP))):
            step()
        vel = world.get_velocity(la)
        ang = world.get_angle(la)
        if not (np.isfinite(ang) and np.isfinite(vel)) or abs(vel) > cfg.max_door_speed:
            stable = False
        states.append(ang)
        reached.append(g.position())
        prev = wp
    for _ in range(int(round(cfg.settle_s / TIME_STEP))):
        step()
    final = world.get_angle(la)
    if not np.isfinite(final) or abs(world.get_velocity(la)) > cfg.max_door_speed:
        stable = False
    reached_a = np.asarray(reached)
    err = np.linalg.norm(reached_a - wps, axis=1)
    g.park()
    return ExecutionResult(
        initial_angle=float(initial_angle),
        final_angle=float(final),
        angles_per_waypoint=np.asarray(states[1:]),
        states=np.asarray(states),
        reached=reached_a,
        tracking_error=err,
        max_penetration=float(max_pen),
        start_in_collision=bool(start_in_collision),
        stable=stable and max_pen < 0.05,
        contact=contact,
        sim_steps=steps,
        blocked=bool(np.any(err > cfg.blocked_tol)),
        start_enclosed=enclosed,
        start_penetration=float(start_pen),
        start_inside=bool(start_pen > g.radius),
        trace=np.asarray(trace) if record_trace else None,
    )


def execute_waypoints(
    asset: ArticulatedAsset,
    object_pose: np.ndarray,
    initial_angle: float,
    waypoints: np.ndarray,
    cfg: ExecConfig | None = None,
    start_position: np.ndarray | None = None,
    record_trace: bool = False,
) -> ExecutionResult:
    """Push `asset` (base link at `object_pose`, door at `initial_angle`) through `waypoints`.

    asset: any `ArticulatedAsset` (procedural or external URDF).
    object_pose: [7] base link pose, xyz + quaternion xyzw, world frame.
    initial_angle: door angle theta (0 closed, positive open), rad.
    waypoints: [K, 3] tool-tip positions in the world frame, e.g. q_1..q_{T-1} or q_1..q_T
        of a sampled trajectory. The tip starts at `start_position` (default waypoints[0]).
    Returns the door angle after every waypoint and after settling, plus contact diagnostics.
    Reuses one DIRECT client per process; ~10-30 ms for a typical push.
    """
    if not np.isfinite(initial_angle):
        raise ValueError(f"initial_angle must be finite, got {initial_angle}")
    world = get_world()
    la = world.activate(asset, object_pose, initial_angle)
    return execute_loaded(world, la, initial_angle, waypoints, cfg, start_position, record_trace)
