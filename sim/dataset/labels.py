"""Door-state classes (docs/CONVENTIONS.md) and true-geometry collision labels."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from sim.world import LoadedAsset, World, yaw_quat

FULLY_CLOSED_MAX = 0.2
FULLY_OPEN_MIN = 1.4
HALF_CLOSED_MAX = 1.2
HALF_OPEN_MIN = 1.2
DOOR_CLASSES = ("fully_closed", "fully_open", "half_closed", "half_open")


def door_classes(angle: float | np.ndarray) -> dict[str, np.ndarray]:
    """Boolean membership of each class (classes overlap: fully_closed implies half_closed)."""
    a = np.asarray(angle, dtype=np.float64)
    return {
        "fully_closed": a < FULLY_CLOSED_MAX,
        "fully_open": a > FULLY_OPEN_MIN,
        "half_closed": a < HALF_CLOSED_MAX,
        "half_open": a > HALF_OPEN_MIN,
    }


def is_fully_closed(angle: float) -> bool:
    return bool(angle < FULLY_CLOSED_MAX)


def is_fully_open(angle: float) -> bool:
    return bool(angle > FULLY_OPEN_MIN)


def is_half_closed(angle: float) -> bool:
    return bool(angle < HALF_CLOSED_MAX)


def is_half_open(angle: float) -> bool:
    return bool(angle > HALF_OPEN_MIN)


def class_matrix(angles: np.ndarray) -> np.ndarray:
    """[..., 4] uint8 labels in DOOR_CLASSES order."""
    c = door_classes(angles)
    return np.stack([c[k] for k in DOOR_CLASSES], axis=-1).astype(np.uint8)


def box_intersects(
    world: World, la: LoadedAsset, center: np.ndarray, yaw: float, size: np.ndarray
) -> bool:
    """True if an axis-up box (full extents `size`, world centre, yaw) intersects the posed
    object at its current door angle (PyBullet closest points with distance <= 0)."""
    c = world.client
    # Query the bare shape (no body), so nothing is added to the simulated world. The shape
    # is not removed: removeCollisionShape only logs "TODO: dealloc" in pybullet 3.2.7, box
    # shapes are tiny, and collection uses a fresh world per shard.
    col = c.createCollisionShape(p.GEOM_BOX, halfExtents=[float(s) / 2 for s in size])
    pts = c.getClosestPoints(
        bodyA=-1,
        bodyB=la.body,
        distance=0.0,
        collisionShapeA=col,
        collisionShapePositionA=[float(v) for v in center],
        collisionShapeOrientationA=yaw_quat(yaw).tolist(),
    )
    return any(pt[8] <= 0.0 for pt in pts)


def sample_obstacle_near_door(
    world: World, la: LoadedAsset, rng: np.random.Generator, floor_z: float
) -> tuple[np.ndarray, float, np.ndarray]:
    """An obstacle box (centre, yaw, size) around the door's sweep, resting on `floor_z`.

    Placed at a random sweep angle and distance from the hinge, so whether it collides
    depends on the door angle.
    """
    size = rng.uniform([0.04, 0.04, 0.06], [0.16, 0.16, 0.3])
    length = float(np.quantile(la.door_rvh[:, 0], 0.99))
    psi = float(rng.uniform(-0.05, 1.75))
    r = float(rng.uniform(0.2, 1.05)) * length
    v = float(rng.uniform(0.0, 0.08))
    # Door point at sweep angle psi, found from the closed door frame rotated about the hinge.
    cur = world.get_angle(la)
    world.set_angle(la, 0.0)
    origin, basis = world.door_basis(la)
    world.set_angle(la, cur)
    e_r, e_v, axis = basis[:, 0], basis[:, 1], basis[:, 2]
    d = r * (math.cos(psi) * e_r + math.sin(psi) * e_v) + v * (
        -math.sin(psi) * e_r + math.cos(psi) * e_v
    )
    center = origin + d
    center[2] = floor_z + size[2] / 2
    del axis
    return center, float(rng.uniform(-math.pi, math.pi)), size
