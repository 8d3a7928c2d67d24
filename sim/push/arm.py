"""Execute a joint-space path with the Panda on its rail, pushing an articulated object.

The arm is the embodied counterpart of `sim.push.execute` (the floating tool): a path
[n, 8] = [rail, panda_joint1..7] is tracked by PyBullet position motors limited to the
Panda's rated efforts (87 / 12 Nm, rail 500 N), with the fingers held closed, and physics is
stepped so the push tool on the hand (sim.robot.panda: `push_tool`, tip `push_tool_tip`)
pushes the passive door through contact.

One Panda is loaded per `World` (lazily, on first use) and parked far away whenever it is
not executing or being planned for, so floating-tool pushes in the same client give the same
numbers as without it (tested bit for bit). A parked Panda is still simulated at every step:
a 2 s floating-tool push took ~58 ms with it against ~16 ms without (measured), so a
process done with the arm calls `unload_arm`.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from sim.robot.panda import (
    ARM_JOINTS,
    FINGER_JOINTS,
    HOME,
    RAIL_JOINT,
    TOOL_LINKS,
    TOOL_TIP_LINK,
    Panda,
)
from sim.world import PARK_OFFSET, TIME_STEP, LoadedAsset, World

__all__ = [
    "ARM_BASE_Y",
    "ArmExecConfig",
    "ArmExecutionResult",
    "EXPECTED_CONTACT_LINKS",
    "execute_arm_path",
    "check_times",
    "get_arm",
    "park_arm",
    "path_times",
    "place_arm",
    "unload_arm",
]

ARM_BASE_Y = 0.0  # sim.scene: the rail runs along X at y = 0, the microwave at y ~ 0.9
ARM_PARK = (-PARK_OFFSET, -PARK_OFFSET, 0.0)  # opposite corner from the parked assets
FINGER_CLOSED = 0.0
# links meant to touch the object: the push tool, and the hand and fingers it is mounted on
EXPECTED_CONTACT_LINKS = frozenset(
    {"panda_leftfinger", "panda_rightfinger", "panda_hand", *TOOL_LINKS}
)
CONFIG_JOINTS = (RAIL_JOINT, *ARM_JOINTS)

_ARMS: weakref.WeakKeyDictionary[World, Panda] = weakref.WeakKeyDictionary()


@dataclass(frozen=True)
class ArmExecConfig:
    joint_speed: float = 0.6  # rad/s, cap on every arm joint while following the path
    rail_speed: float = 0.25  # m/s
    settle_s: float = 0.3  # hold the last configuration, let the door come to rest
    position_gain: float = 0.3
    velocity_gain: float = 1.0
    force_scale: float = 1.0  # multiplies the URDF efforts (1 = the real Panda's limits)
    finger_force: float = 20.0  # N per finger, the Panda hand's continuous force
    park_after: bool = True

    def __post_init__(self) -> None:
        for name in ("joint_speed", "rail_speed", "force_scale", "position_gain"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not (np.isfinite(self.settle_s) and self.settle_s >= 0):
            raise ValueError(f"settle_s must be >= 0, got {self.settle_s!r}")


@dataclass
class ArmExecutionResult:
    """Outcome of tracking a joint path [n, 8] against a loaded asset."""

    initial_angle: float
    final_angle: float
    contact: bool  # any robot link touched the object
    touched_links: list[str]  # robot links that touched it, sorted
    unexpected_links: list[str]  # touched links other than the tool, fingers and hand
    first_contact_row: int | None  # path row being tracked at the first contact
    max_tracking_error: float  # max |commanded - actual| over joints and steps (rad or m)
    final_tracking_error: float  # same, at the end of settling
    angle_trace: np.ndarray  # [S] door angle after every physics step
    sim_steps: int
    stable: bool
    ee_trace: np.ndarray | None = field(default=None, repr=False)  # [S, 3] tool tip centre


def get_arm(world: World) -> Panda:
    """The world's Panda, loaded on first use (parked). The finger pair is filtered: closed
    fingers touch each other by construction, which is no self-collision."""
    panda = _ARMS.get(world)
    if panda is None:
        panda = Panda(world.client)
        c = world.client
        c.setCollisionFilterPair(
            panda.body,
            panda.body,
            panda.link["panda_leftfinger"],
            panda.link["panda_rightfinger"],
            0,
        )
        _ARMS[world] = panda
        park_arm(world)
    return panda


def _efforts(panda: Panda) -> list[float]:
    """Rated efforts of [rail, arm] from the URDF (87 / 12 Nm, rail 500 N)."""
    c = panda.client
    return [float(c.getJointInfo(panda.body, panda.joint[n])[10]) for n in CONFIG_JOINTS]


def _hold(
    panda: Panda,
    q: np.ndarray,
    cfg: ArmExecConfig,
    vel: np.ndarray | None = None,
    efforts: list[float] | None = None,
) -> None:
    """Position motors on [rail, arm] towards `q` (feed-forward `vel`), fingers closed."""
    c = panda.client
    joints = [panda.joint[n] for n in CONFIG_JOINTS]
    forces = [cfg.force_scale * f for f in (efforts or _efforts(panda))]
    c.setJointMotorControlArray(
        panda.body,
        joints,
        p.POSITION_CONTROL,
        targetPositions=[float(v) for v in q],
        targetVelocities=[0.0] * len(joints) if vel is None else [float(v) for v in vel],
        forces=forces,
        positionGains=[cfg.position_gain] * len(joints),
        velocityGains=[cfg.velocity_gain] * len(joints),
    )
    fingers = [panda.joint[n] for n in FINGER_JOINTS]
    c.setJointMotorControlArray(
        panda.body,
        fingers,
        p.POSITION_CONTROL,
        targetPositions=[FINGER_CLOSED] * 2,
        forces=[cfg.finger_force] * 2,
    )


def _reset(panda: Panda, q: np.ndarray) -> None:
    c = panda.client
    for name, v in zip(CONFIG_JOINTS, q, strict=True):
        c.resetJointState(panda.body, panda.joint[name], float(v), 0.0)
    for name in FINGER_JOINTS:
        c.resetJointState(panda.body, panda.joint[name], FINGER_CLOSED, 0.0)


def place_arm(world: World, base_y: float = ARM_BASE_Y) -> Panda:
    """Move the world's Panda (loaded if needed) to its rail at y = `base_y`."""
    if not np.isfinite(base_y):
        raise ValueError(f"base_y must be finite, got {base_y!r}")
    panda = get_arm(world)
    world.client.resetBasePositionAndOrientation(
        panda.body, [0.0, float(base_y), 0.0], [0, 0, 0, 1]
    )
    return panda


def park_arm(world: World) -> None:
    """Send the Panda far away at its home configuration, motors holding it there."""
    panda = _ARMS.get(world)
    if panda is None:
        return
    world.client.resetBasePositionAndOrientation(panda.body, list(ARM_PARK), [0, 0, 0, 1])
    home = np.array([0.0, *HOME])
    _reset(panda, home)
    _hold(panda, home, ArmExecConfig())


def unload_arm(world: World) -> None:
    """Remove the world's Panda from its client (the next `get_arm` loads it again, ~0.1 s)."""
    panda = _ARMS.pop(world, None)
    if panda is not None:
        world.client.removeBody(panda.body)


def check_path(path: np.ndarray) -> np.ndarray:
    """`path` as a float [n, 8] array, or ValueError naming it."""
    try:
        q = np.asarray(path, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"path must be an [n, 8] array of numbers: {e}") from None
    if q.ndim != 2 or q.shape[1] != len(CONFIG_JOINTS) or len(q) < 1:
        raise ValueError(f"path must have shape [n, 8] with n >= 1, got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("path contains NaN or inf")
    return q


def check_times(times: np.ndarray, n: int) -> np.ndarray:
    """`times` as a float [n] array, finite and strictly increasing, or ValueError."""
    t = np.asarray(times, dtype=np.float64)
    if t.shape != (n,):
        raise ValueError(f"times must have shape ({n},), one per path row, got {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("times must be finite and strictly increasing")
    return t


def path_times(path: np.ndarray, cfg: ArmExecConfig | None = None) -> np.ndarray:
    """Times [n] at which rows of `path` [n, 8] are reached when every step between rows
    runs at the joint speed caps (`cfg.rail_speed` for the rail, `cfg.joint_speed` else)."""
    cfg = cfg or ArmExecConfig()
    q = check_path(path)
    speed = np.array([cfg.rail_speed] + [cfg.joint_speed] * len(ARM_JOINTS))
    dt = np.max(np.abs(np.diff(q, axis=0)) / speed, axis=1) if len(q) > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(np.maximum(dt, TIME_STEP))])


def execute_arm_path(
    world: World,
    la: LoadedAsset,
    initial_angle: float,
    path: np.ndarray,
    *,
    base_y: float = ARM_BASE_Y,
    times: np.ndarray | None = None,
    cfg: ArmExecConfig | None = None,
    record_trace: bool = False,
) -> ArmExecutionResult:
    """Track `path` [n, 8] with the Panda against `la` (posed in `world`, door reset to
    `initial_angle`). The robot starts at rest at path[0] (the caller planned how it got
    there); the path is followed linearly in joint space between rows, so the caller
    controls Cartesian accuracy by how finely it samples. `times` [n] (s, strictly
    increasing) says when each row is reached; by default rows follow each other at
    `cfg.joint_speed` / `cfg.rail_speed` (`path_times`)."""
    cfg = cfg or ArmExecConfig()
    q_path = check_path(path)
    t_path = None if times is None else check_times(times, len(q_path))
    if not np.isfinite(initial_angle):
        raise ValueError(f"initial_angle must be finite, got {initial_angle!r}")
    panda = get_arm(world)
    lo = np.array([panda.limits(n)[0] for n in CONFIG_JOINTS])
    hi = np.array([panda.limits(n)[1] for n in CONFIG_JOINTS])
    bad = np.flatnonzero(np.any((q_path < lo - 1e-9) | (q_path > hi + 1e-9), axis=0))
    if len(bad):
        raise ValueError(f"path leaves the joint limits of {[CONFIG_JOINTS[i] for i in bad]}")
    place_arm(world, base_y)
    c = world.client
    efforts = _efforts(panda)
    world.set_angle(la, initial_angle)
    _reset(panda, q_path[0])
    joints = [panda.joint[n] for n in CONFIG_JOINTS]
    names = {v: k for k, v in panda.link.items()}
    ee = panda.link[TOOL_TIP_LINK]

    angles: list[float] = []
    ee_trace: list[np.ndarray] = []
    touched: set[str] = set()
    first_contact: int | None = None
    max_err = 0.0
    steps = 0

    def step(q_cmd: np.ndarray, row: int) -> None:
        nonlocal first_contact, max_err, steps
        c.stepSimulation()
        steps += 1
        pts = c.getContactPoints(panda.body, la.body)
        if pts:
            touched.update(names.get(pt[3], str(pt[3])) for pt in pts)
            if first_contact is None:
                first_contact = row
        q_now = np.array([s[0] for s in c.getJointStates(panda.body, joints)])
        max_err = max(max_err, float(np.max(np.abs(q_now - q_cmd))))
        angles.append(world.get_angle(la))
        if record_trace:
            ee_trace.append(np.asarray(c.getLinkState(panda.body, ee)[4]))

    if t_path is None:
        t_path = path_times(q_path, cfg)
    # commands sampled from the piecewise-linear (in time) path at every physics step
    n_steps = max(1, int(np.ceil((t_path[-1] - t_path[0]) / TIME_STEP)))
    t_cmd = np.minimum(t_path[0] + TIME_STEP * np.arange(1, n_steps + 1), t_path[-1])
    q_cmds = np.stack([np.interp(t_cmd, t_path, q_path[:, j]) for j in range(q_path.shape[1])], 1)
    rows = np.minimum(np.searchsorted(t_path, t_cmd), len(q_path) - 1)
    prev = q_path[0]
    for q_cmd, row in zip(q_cmds, rows, strict=True):
        _hold(panda, q_cmd, cfg, (q_cmd - prev) / TIME_STEP, efforts)
        step(q_cmd, int(row))
        prev = q_cmd
    _hold(panda, q_path[-1], cfg, None, efforts)
    for _ in range(int(round(cfg.settle_s / TIME_STEP))):
        step(q_path[-1], len(q_path) - 1)
    q_end = np.array([s[0] for s in c.getJointStates(panda.body, joints)])
    final = world.get_angle(la)
    stable = bool(np.isfinite(final) and abs(world.get_velocity(la)) < 15.0)
    if cfg.park_after:
        park_arm(world)
    touched_sorted = sorted(touched)
    return ArmExecutionResult(
        initial_angle=float(initial_angle),
        final_angle=float(final),
        contact=bool(touched),
        touched_links=touched_sorted,
        unexpected_links=[n for n in touched_sorted if n not in EXPECTED_CONTACT_LINKS],
        first_contact_row=first_contact,
        max_tracking_error=max_err,
        final_tracking_error=float(np.max(np.abs(q_end - q_path[-1]))),
        angle_trace=np.asarray(angles),
        sim_steps=steps,
        stable=stable,
        ee_trace=np.asarray(ee_trace) if record_trace else None,
    )
