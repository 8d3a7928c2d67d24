"""Task scene: table, microwave at a randomised pose, obstacle boxes and objects to stow.

World frame (docs/CONVENTIONS.md): z up, robot on a rail along X at y = 0, the table and the
microwave in front of it at y ~ 0.8, the microwave's front facing the robot (-y).
Everything placed has a known size and pose (`SceneSpec`), JSON-serialisable for planners.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pybullet as p
from pybullet_utils import bullet_client

from sim.client import direct_client
from sim.objects.urdf_asset import ArticulatedAsset
from sim.world import LoadedAsset, World, get_world, quat_to_matrix, yaw_quat

TABLE_TOP_Z = 0.45
TABLE_CENTER_XY = (0.0, 0.85)
TABLE_SIZE = (1.6, 0.8)
MICROWAVE_XY = (0.0, 0.9)
FACING_YAW = -math.pi / 2  # front normal towards -y (the robot)
POS_JITTER = 0.1
# The task scene's rail runs 0.15 m in front of the push tables' (y = 0): from y = 0 the Panda
# reaches no further than y ~ 0.8 at the table's height, short of the cavity's back half and
# the table's far half; from here it reaches y ~ 0.95. (Nearer still, a wide door swung open
# reaches the robot's base.)
RAIL_Y = 0.15
YAW_JITTER = math.radians(20.0)


OBJECT_MASS = 0.2  # kg, a box the robot picks
OBSTACLE_MASS = 0.5  # kg, heavier: pushed aside less easily by a brushing arm
BOX_FRICTION = 0.8  # lateral; the Panda's finger pads have 1.0, the table PyBullet's 0.5


@dataclass
class SceneBox:
    """A box with known size and pose, a movable rigid body in the built scene.

    mass: kg; None takes OBSTACLE_MASS for names starting with "obstacle", else OBJECT_MASS
        (so specs written before the field existed build as today's).
    friction: lateral friction coefficient (PyBullet multiplies the two bodies' values).
    """

    name: str
    size: tuple[float, float, float]  # full extents, m
    pose: tuple[float, ...]  # xyz + quat xyzw of the box centre
    color: tuple[float, float, float, float] = (0.8, 0.3, 0.2, 1.0)
    mass: float | None = None
    friction: float = BOX_FRICTION

    def __post_init__(self) -> None:
        if self.mass is None:
            self.mass = OBSTACLE_MASS if self.name.startswith("obstacle") else OBJECT_MASS
        if not (math.isfinite(self.mass) and self.mass > 0):
            raise ValueError(f"box {self.name!r}: mass must be > 0 kg, got {self.mass!r}")
        if not (math.isfinite(self.friction) and self.friction >= 0):
            raise ValueError(f"box {self.name!r}: friction must be >= 0, got {self.friction!r}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SceneBox:
        return cls(
            name=str(d["name"]),
            size=tuple(float(v) for v in d["size"]),  # type: ignore[arg-type]
            pose=tuple(float(v) for v in d["pose"]),
            color=tuple(float(v) for v in d.get("color", (0.8, 0.3, 0.2, 1.0))),  # type: ignore[arg-type]
            mass=None if d.get("mass") is None else float(d["mass"]),
            friction=float(d.get("friction", BOX_FRICTION)),
        )


@dataclass
class SceneSpec:
    asset: dict[str, object]
    object_pose: tuple[float, ...]
    door_angle: float
    obstacles: list[SceneBox] = field(default_factory=list)
    objects: list[SceneBox] = field(default_factory=list)
    table_top_z: float = TABLE_TOP_Z

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SceneSpec:
        """Inverse of `to_dict` (JSON round trip); boxes without `mass` / `friction` get
        the defaults."""
        return cls(
            asset=dict(d["asset"]),
            object_pose=tuple(float(v) for v in d["object_pose"]),
            door_angle=float(d["door_angle"]),
            obstacles=[SceneBox.from_dict(b) for b in d.get("obstacles", [])],
            objects=[SceneBox.from_dict(b) for b in d.get("objects", [])],
            table_top_z=float(d.get("table_top_z", TABLE_TOP_Z)),
        )

    def box(self, name: str) -> SceneBox:
        """The obstacle or object called `name`."""
        for b in (*self.obstacles, *self.objects):
            if b.name == name:
                return b
        names = [b.name for b in (*self.obstacles, *self.objects)]
        raise KeyError(f"no box named {name!r}; boxes: {names}")


def nominal_yaw(la: LoadedAsset) -> float:
    """Yaw that turns the asset's own front normal towards the robot."""
    return FACING_YAW - math.atan2(la.front_local[1], la.front_local[0])


def sample_object_pose(
    la: LoadedAsset,
    rng: np.random.Generator,
    pos_jitter: float = POS_JITTER,
    yaw_jitter: float = YAW_JITTER,
) -> np.ndarray:
    """Random base pose on the table: xy within +-pos_jitter, yaw within +-yaw_jitter."""
    xy = np.asarray(MICROWAVE_XY) + rng.uniform(-pos_jitter, pos_jitter, 2)
    yaw = nominal_yaw(la) + rng.uniform(-yaw_jitter, yaw_jitter)
    z = TABLE_TOP_Z - la.bottom_local_z
    return np.concatenate([[xy[0], xy[1], z], yaw_quat(yaw)])


def _box_footprint(center: np.ndarray, size: np.ndarray, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    corners = np.array([[sx * size[0] / 2, sy * size[1] / 2] for sx in (-1, 1) for sy in (-1, 1)])
    return corners @ np.array([[c, s], [-s, c]]) + center[:2]


def _overlap_2d(a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    """Separating-axis test of two convex footprints (with margin)."""
    for poly in (a, b):
        for i in range(len(poly)):
            edge = poly[(i + 1) % len(poly)] - poly[i]
            n = np.array([-edge[1], edge[0]]) / (np.linalg.norm(edge) + 1e-12)
            pa, pb = a @ n, b @ n
            if pa.max() + margin < pb.min() or pb.max() + margin < pa.min():
                return False
    return True


def sample_scene(
    asset: ArticulatedAsset,
    rng: np.random.Generator,
    n_obstacles: int = 1,
    n_objects: int = 1,
    door_angle: float | None = None,
    world: World | None = None,
) -> SceneSpec:
    """Random scene: the asset on the table plus boxes that do not overlap the closed object,
    the open door's sweep (for stowable objects) or each other."""
    world = world or get_world()
    la = world.load(asset)
    pose = sample_object_pose(la, rng)
    angle = float(rng.uniform(0, min(1.57, asset.theta_max))) if door_angle is None else door_angle
    world.activate(asset, pose, 0.0)
    lo, hi = world.object_aabb(la)
    mw_fp = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    center, front = world.center_and_front(la)
    placed: list[np.ndarray] = [mw_fp]
    out: dict[str, list[SceneBox]] = {"obstacle": [], "object": []}
    tx0, ty0 = TABLE_CENTER_XY[0] - TABLE_SIZE[0] / 2, TABLE_CENTER_XY[1] - TABLE_SIZE[1] / 2
    for kind, n in (("obstacle", n_obstacles), ("object", n_objects)):
        for k in range(n):
            for _ in range(200):
                if kind == "obstacle":
                    size = rng.uniform([0.05, 0.05, 0.08], [0.15, 0.15, 0.3])
                    # in front of the microwave, where the door swings
                    ang = math.atan2(front[1], front[0]) + rng.uniform(-1.2, 1.2)
                    rad = rng.uniform(0.25, 0.55)
                    xy = center[:2] + rad * np.array([math.cos(ang), math.sin(ang)])
                    col = (0.8, 0.3, 0.2, 1.0)
                else:
                    size = rng.uniform([0.03, 0.03, 0.04], [0.07, 0.07, 0.1])
                    xy = rng.uniform(
                        [tx0 + 0.05, ty0 + 0.05],
                        [tx0 + TABLE_SIZE[0] - 0.05, ty0 + TABLE_SIZE[1] - 0.05],
                    )
                    col = (0.2, 0.4, 0.85, 1.0)
                yaw = float(rng.uniform(-math.pi, math.pi))
                if not (tx0 < xy[0] < tx0 + TABLE_SIZE[0] and ty0 < xy[1] < ty0 + TABLE_SIZE[1]):
                    continue
                fp = _box_footprint(np.asarray(xy), size, yaw)
                if any(_overlap_2d(fp, q, 0.02) for q in placed):
                    continue
                placed.append(fp)
                pos = (float(xy[0]), float(xy[1]), TABLE_TOP_Z + float(size[2]) / 2)
                quat = tuple(float(v) for v in yaw_quat(yaw))
                out[kind].append(
                    SceneBox(f"{kind}_{k}", tuple(float(s) for s in size), pos + quat, col)
                )  # type: ignore[arg-type]
                break
    return SceneSpec(
        asset=asset.to_dict(),
        object_pose=tuple(float(v) for v in pose),
        door_angle=angle,
        obstacles=out["obstacle"],
        objects=out["object"],
    )


@dataclass
class BuiltScene:
    client: bullet_client.BulletClient
    spec: SceneSpec
    microwave: int
    table: int
    boxes: dict[str, int]
    robot: object | None = None


def build_scene(
    spec: SceneSpec,
    with_robot: bool = False,
    client: bullet_client.BulletClient | None = None,
    rail_x: float = 0.0,
) -> BuiltScene:
    """Instantiate `spec` in its own DIRECT client (table, microwave, boxes, optional Panda).

    Boxes are movable rigid bodies (`SceneBox.mass`, `.friction`) resting on the table; the
    door is passive, held by a velocity motor with the asset's friction. The Panda starts
    at HOME with its rail at `rail_x` (m) and its fingers open (0.04 m each)."""
    if not math.isfinite(rail_x):
        raise ValueError(f"rail_x must be finite, got {rail_x!r}")
    c = client or direct_client()
    c.setGravity(0, 0, -9.81)
    h = TABLE_TOP_Z
    tcol = c.createCollisionShape(
        p.GEOM_BOX, halfExtents=[TABLE_SIZE[0] / 2, TABLE_SIZE[1] / 2, h / 2]
    )
    tvis = c.createVisualShape(
        p.GEOM_BOX,
        halfExtents=[TABLE_SIZE[0] / 2, TABLE_SIZE[1] / 2, h / 2],
        rgbaColor=[0.55, 0.4, 0.25, 1],
    )
    table = c.createMultiBody(
        0, tcol, tvis, basePosition=[TABLE_CENTER_XY[0], TABLE_CENTER_XY[1], h / 2]
    )
    asset = ArticulatedAsset.from_dict(dict(spec.asset))
    pose = np.asarray(spec.object_pose)
    mw = c.loadURDF(asset.urdf_path, pose[:3].tolist(), pose[3:].tolist(), useFixedBase=True)
    door = next(
        i
        for i in range(c.getNumJoints(mw))
        if c.getJointInfo(mw, i)[1].decode() == asset.door_joint
    )
    c.resetJointState(mw, door, asset.joint_from_angle(spec.door_angle))
    c.setJointMotorControl2(
        mw, door, p.VELOCITY_CONTROL, targetVelocity=0, force=asset.door_friction
    )
    boxes = {}
    for b in [*spec.obstacles, *spec.objects]:
        he = [s / 2 for s in b.size]
        col = c.createCollisionShape(p.GEOM_BOX, halfExtents=he)
        vis = c.createVisualShape(p.GEOM_BOX, halfExtents=he, rgbaColor=list(b.color))
        body = c.createMultiBody(
            float(b.mass or OBJECT_MASS),
            col,
            vis,
            basePosition=list(b.pose[:3]),
            baseOrientation=list(b.pose[3:]),
        )
        # a little spinning / rolling friction so a box set down does not spin or creep
        c.changeDynamics(
            body, -1, lateralFriction=b.friction, spinningFriction=0.002, rollingFriction=0.0002
        )
        boxes[b.name] = body
    robot = None
    if with_robot:
        from sim.robot.panda import RAIL_JOINT, Panda

        robot = Panda(c, base_y=RAIL_Y)
        robot.set_joint(RAIL_JOINT, rail_x)
    return BuiltScene(client=c, spec=spec, microwave=mw, table=table, boxes=boxes, robot=robot)


def relative_pose_in_object(
    object_pose: np.ndarray, pos: np.ndarray, yaw: float
) -> tuple[np.ndarray, float]:
    """A world point and yaw expressed in the object's base frame (object assumed upright)."""
    rot = quat_to_matrix(object_pose[3:])
    rel = rot.T @ (np.asarray(pos) - object_pose[:3])
    obj_yaw = math.atan2(rot[1, 0], rot[0, 0])
    dyaw = (yaw - obj_yaw + math.pi) % (2 * math.pi) - math.pi
    return rel, dyaw
