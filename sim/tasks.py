"""The paper's microwave TAMP tasks (Table III): seeded instances and ground-truth judging.

- **close**: the door open, an obstacle box on the table inside the door's closing sweep.
  Goal: door closed.
- **stow-close**: the door open, a small object on the table where it blocks nothing. Goal:
  the object inside the cavity and the door closed.
- **stow-close-b**: the door ajar, a larger object that only passes a wide-open door, placed
  inside the door's opening sweep. Goal: as stow-close.

Each instance draws a held-out asset (or takes the one given), its pose on the table, the
initial door angle, the viewpoint of the observation and the boxes, all from one seed. The
planner gets the observation's cloud and the boxes' known sizes and poses
(`TaskInstance.known`); the asset and its angle are ground truth, used to execute and to judge.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from sim.dataset.labels import FULLY_CLOSED_MAX, box_intersects
from sim.objects.assets import get_assets
from sim.objects.urdf_asset import ArticulatedAsset
from sim.scene import (
    TABLE_CENTER_XY,
    TABLE_SIZE,
    TABLE_TOP_Z,
    SceneBox,
    SceneSpec,
    build_scene,
    sample_object_pose,
)
from sim.world import World, get_world, quat_to_matrix, yaw_quat

TASKS = ("close", "stow-close", "stow-close-b")
OBSTACLE_COLOR = (0.8, 0.3, 0.2, 1.0)
OBJECT_COLOR = (0.2, 0.4, 0.85, 1.0)
TABLE_MARGIN = 0.04  # boxes keep this far inside the table's edge
INSIDE_MARGIN = 0.005  # m: a stowed box lies this far inside the closed body's bounds


@dataclass(frozen=True)
class TaskRanges:
    """What a task instance draws (angles in rad, sizes in m, full extents)."""

    door: tuple[float, float]
    box_min: tuple[float, float, float]
    box_max: tuple[float, float, float]
    kind: str  # "obstacle" (blocks closing), "object" (to stow, blocks nothing), "blocking"


RANGES: dict[str, TaskRanges] = {
    "close": TaskRanges((1.0, 1.45), (0.05, 0.05, 0.10), (0.065, 0.065, 0.16), "obstacle"),
    # objects to stow stand 7-10 cm tall: the hand reaches into the cavity sideways, and a
    # side grasp of a lower box puts the palm and wrist into the table
    "stow-close": TaskRanges((1.3, 1.5), (0.035, 0.035, 0.07), (0.05, 0.05, 0.10), "object"),
    # long (10-13 cm) across a door ajar at 0.5-0.8 rad: it passes a wide-open door only
    "stow-close-b": TaskRanges((0.5, 0.8), (0.045, 0.10, 0.07), (0.055, 0.13, 0.10), "blocking"),
}


@dataclass
class TaskInstance:
    """One seeded problem: the ground-truth scene, the goal and the observation's viewpoint."""

    task: str
    seed: int
    scene: SceneSpec
    viewpoint_seed: int
    rail_x: float  # the robot starts at HOME with its carriage here
    goal_stowed: list[str] = field(default_factory=list)  # boxes that must end in the cavity
    goal_door: str = "closed"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def boxes(self) -> list[SceneBox]:
        return [*self.scene.obstacles, *self.scene.objects]

    def known(self) -> dict[str, dict[str, Any]]:
        """What the planner is told: each box's size and pose (no microwave ground truth)."""
        return {b.name: {"size": list(b.size), "pose": list(b.pose)} for b in self.boxes}


def check_task(task: str) -> str:
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; expected one of {list(TASKS)}")
    return task


def _door_point(world: World, la: Any, psi: float, r_frac: float) -> np.ndarray:
    """The world point at sweep angle psi, r_frac of the door's length from the hinge."""
    cur = world.get_angle(la)
    world.set_angle(la, 0.0)
    origin, basis = world.door_basis(la)
    world.set_angle(la, cur)
    length = float(np.quantile(la.door_rvh[:, 0], 0.99))
    e_r, e_v = basis[:, 0], basis[:, 1]
    return origin + r_frac * length * (math.cos(psi) * e_r + math.sin(psi) * e_v)


def _on_table(xy: np.ndarray, size: np.ndarray, yaw: float) -> bool:
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    hx = (c * size[0] + s * size[1]) / 2 + TABLE_MARGIN
    hy = (s * size[0] + c * size[1]) / 2 + TABLE_MARGIN
    x0, y0 = TABLE_CENTER_XY[0] - TABLE_SIZE[0] / 2, TABLE_CENTER_XY[1] - TABLE_SIZE[1] / 2
    return bool(
        x0 + hx < xy[0] < x0 + TABLE_SIZE[0] - hx and y0 + hy < xy[1] < y0 + TABLE_SIZE[1] - hy
    )


def _hits(world: World, la: Any, center: np.ndarray, yaw: float, size: np.ndarray, a: float):
    world.set_angle(la, a)
    return box_intersects(world, la, center, yaw, size)


def sample_task(task: str, seed: int, asset: ArticulatedAsset | None = None) -> TaskInstance:
    """The seeded instance of `task` (ValueError naming the task when it is unknown, or when
    no box placement satisfies the task's conditions for this asset)."""
    rng_cfg = RANGES[check_task(task)]
    rng = np.random.default_rng(np.random.SeedSequence([0x7A3B, TASKS.index(task), int(seed)]))
    if asset is None:
        pool = get_assets("heldout")
        asset = pool[int(rng.integers(len(pool)))]
    world = get_world()
    la = world.load(asset)
    for _ in range(50):
        pose = sample_object_pose(la, rng)
        theta = float(rng.uniform(*rng_cfg.door)) if asset.theta_max > 1.0 else asset.theta_max
        theta = min(theta, asset.theta_max)
        world.activate(asset, pose, theta)
        box = _sample_box(world, la, theta, rng_cfg, rng)
        if box is not None:
            break
    else:
        raise ValueError(f"task {task!r}: no box placement found for asset {asset.asset_id!r}")
    name = "obstacle_0" if rng_cfg.kind == "obstacle" else "object_0"
    color = OBSTACLE_COLOR if rng_cfg.kind == "obstacle" else OBJECT_COLOR
    center, yaw, size = box
    sb = SceneBox(
        name,
        tuple(float(s) for s in size),  # type: ignore[arg-type]
        tuple(float(v) for v in center) + tuple(float(v) for v in yaw_quat(yaw)),
        color,
    )
    spec = SceneSpec(
        asset=asset.to_dict(),
        object_pose=tuple(float(v) for v in pose),
        door_angle=theta,
        obstacles=[sb] if rng_cfg.kind == "obstacle" else [],
        objects=[] if rng_cfg.kind == "obstacle" else [sb],
    )
    return TaskInstance(
        task=task,
        seed=int(seed),
        scene=spec,
        viewpoint_seed=int(rng.integers(2**31)),
        rail_x=clear_rail_x(spec),
        goal_stowed=[] if task == "close" else [name],
    )


START_CLEARANCE = 0.08  # m between the robot at its start and the object as it stands


def clear_rail_x(spec: SceneSpec) -> float:
    """The robot's start on its rail: the carriage position nearest the object's x at which
    the Panda at HOME keeps START_CLEARANCE from the object (a door swung open towards the
    robot can stand where the arm would be)."""
    from sim.robot.panda import RAIL_JOINT

    built = build_scene(spec, with_robot=True)
    try:
        c, robot = built.client, built.robot
        x0 = float(spec.object_pose[0])
        for x in sorted(np.arange(-0.6, 0.601, 0.05), key=lambda v: (abs(v - x0), v)):
            robot.set_joint(RAIL_JOINT, float(x))  # type: ignore[attr-defined]
            if not c.getClosestPoints(robot.body, built.microwave, START_CLEARANCE):  # type: ignore[attr-defined]
                return float(round(x, 3))
        raise ValueError("no rail position keeps the robot clear of the object")
    finally:
        built.client.disconnect()


def _sample_box(
    world: World, la: Any, theta: float, cfg: TaskRanges, rng: np.random.Generator
) -> tuple[np.ndarray, float, np.ndarray] | None:
    """A box for the task's condition: inside the closing sweep (obstacle), inside the
    opening sweep (blocking) or clear of every door angle (object); always on the table,
    clear of the object as it stands."""
    for _ in range(400):
        size = rng.uniform(cfg.box_min, cfg.box_max)
        yaw = float(rng.uniform(-math.pi, math.pi))
        if cfg.kind == "obstacle":
            psi = float(rng.uniform(0.2, max(0.25, theta - 0.3)))
            xy = _door_point(world, la, psi, float(rng.uniform(0.55, 0.95)))[:2]
        elif cfg.kind == "blocking":
            psi = float(rng.uniform(theta + 0.25, 1.6))
            xy = _door_point(world, la, psi, float(rng.uniform(0.6, 1.0)))[:2]
        else:
            center, front = world.center_and_front(la)
            side = np.array([-front[1], front[0]])
            # beside the object, towards the robot: within the arm's reach
            xy = center[:2] + rng.uniform(0.3, 0.5) * rng.choice([-1, 1]) * side
            xy = xy + rng.uniform(0.1, 0.3) * front[:2]
        center3 = np.array([xy[0], xy[1], TABLE_TOP_Z + size[2] / 2 + 1e-3])
        if not _on_table(center3, size, yaw) or _hits(world, la, center3, yaw, size, theta):
            continue
        grid = np.linspace(0.0, min(1.57, la.asset.theta_max), 12)
        if cfg.kind == "obstacle":
            ok = any(_hits(world, la, center3, yaw, size, a) for a in grid if a < theta)
        elif cfg.kind == "blocking":
            ok = any(_hits(world, la, center3, yaw, size, a) for a in grid if a > theta)
        else:
            ok = not any(_hits(world, la, center3, yaw, size, a) for a in grid)
        world.set_angle(la, theta)
        if ok:
            return center3, yaw, size
    return None


# --- judging ------------------------------------------------------------------------------


def box_inside(
    object_pose: np.ndarray, closed_bounds: np.ndarray, pose: np.ndarray, size: np.ndarray
) -> bool:
    """Whether a box (centre pose xyz + quat, full extents) lies inside the closed object's
    bounds [2, 3] (object base frame): the body is hollow and its walls solid, so inside its
    outer volume is inside the cavity."""
    rot_o = quat_to_matrix(np.asarray(object_pose[3:]))
    rot_b = quat_to_matrix(np.asarray(pose[3:]))
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    corners = (signs * np.asarray(size) / 2) @ rot_b.T + np.asarray(pose[:3])
    local = (corners - np.asarray(object_pose[:3])) @ rot_o
    lo, hi = closed_bounds[0] + INSIDE_MARGIN, closed_bounds[1] - INSIDE_MARGIN
    return bool(np.all(local >= lo) and np.all(local <= hi))


def closed_bounds(asset: ArticulatedAsset) -> np.ndarray:
    """[2, 3] bounds of the closed object's surface in its base frame."""
    world = get_world()
    la = world.load(asset)
    if not la.pool:
        raise ValueError(f"asset {asset.asset_id!r} has no surface points")
    world.activate(asset, np.array([0, 0, 0, 0, 0, 0, 1.0]), 0.0)
    cloud = world.surface_points(la)
    return np.stack([cloud.min(0), cloud.max(0)])


def _center_on_table(pos: np.ndarray) -> bool:
    x0, y0 = TABLE_CENTER_XY[0] - TABLE_SIZE[0] / 2, TABLE_CENTER_XY[1] - TABLE_SIZE[1] / 2
    return bool(x0 < pos[0] < x0 + TABLE_SIZE[0] and y0 < pos[1] < y0 + TABLE_SIZE[1])


@dataclass
class Judgement:
    door_angle: float
    door_closed: bool
    stowed: dict[str, bool]
    off_table: list[str]
    success: bool

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def judge(task: TaskInstance, door_angle: float, box_poses: dict[str, np.ndarray]) -> Judgement:
    """The goal on ground truth: door < 0.2 rad, each goal box inside the cavity, no box
    knocked off the table (below its top or outside its footprint)."""
    asset = ArticulatedAsset.from_dict(dict(task.scene.asset))
    bounds = closed_bounds(asset)
    obj_pose = np.asarray(task.scene.object_pose)
    sizes = {b.name: np.asarray(b.size) for b in task.boxes}
    stowed = {
        n: box_inside(obj_pose, bounds, np.asarray(box_poses[n]), sizes[n])
        for n in task.goal_stowed
    }
    off = []
    for n, pose in box_poses.items():
        inside = box_inside(obj_pose, bounds, np.asarray(pose), sizes[n])
        if not inside and (pose[2] < TABLE_TOP_Z or not _center_on_table(np.asarray(pose))):
            off.append(n)
    closed = bool(door_angle < FULLY_CLOSED_MAX)
    return Judgement(
        door_angle=float(door_angle),
        door_closed=closed,
        stowed=stowed,
        off_table=sorted(off),
        success=closed and all(stowed.values()) and not off,
    )
