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


# --- obstacle kinds of the collision labels (FORMAT.md, `obstacle_kind`) --------------------

# index = the stored `obstacle_kind`; data collected before the kinds existed is all 0
COLLISION_KINDS = ("door_sweep", "around", "cavity", "reach")
CAVITY_REST_GAP = 0.001  # m between a resting box and the cavity floor (contact is a hit)


def cavity_box(la: LoadedAsset) -> tuple[np.ndarray, np.ndarray] | None:
    """The free interior of the asset's cavity, (lo, hi) corners in its base link frame, from
    the procedural generator's parameters (sim/objects/microwave.py: walls of `wall`
    thickness, the control panel beside the cavity, the open front at x = depth / 2 that
    the closed door covers). None for assets without those parameters (external URDFs)."""
    prm = la.asset.params
    if la.asset.source != "procedural" or not {"depth", "width", "height", "wall"} <= prm.keys():
        return None
    d, w, h, t = (float(prm[k]) for k in ("depth", "width", "height", "wall"))
    pw = float(prm.get("panel_width", 0.0))
    y_lo, y_hi = -w / 2 + t, w / 2 - t
    if pw > 0:  # the panel stands on the side opposite the hinge
        if prm.get("hinge", "left") == "left":
            y_hi = w / 2 - pw
        else:
            y_lo = -w / 2 + pw
    return np.array([-d / 2 + t, y_lo, t]), np.array([d / 2, y_hi, h - t])


def _base_pose(world: World, la: LoadedAsset) -> tuple[np.ndarray, np.ndarray, float]:
    """(rotation, origin, yaw) of the asset's base link frame in the world."""
    t = world.base_frame(la)
    return t[:3, :3], t[:3, 3], math.atan2(t[1, 0], t[0, 0])


def _footprint_half(size: np.ndarray, yaw: float) -> np.ndarray:
    """Half extents along x, y of a box of `size` turned by `yaw` about z."""
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    return np.array([c * size[0] + s * size[1], s * size[0] + c * size[1]]) / 2


def sample_obstacle_around_object(
    world: World,
    la: LoadedAsset,
    rng: np.random.Generator,
    floor_z: float,
    above: float = 0.3,
    margin: float = 0.3,
) -> tuple[np.ndarray, float, np.ndarray]:
    """An upright box (centre, yaw, size) anywhere in front of, around or above the object,
    as a planner's arm links, tool or held object would be: sides 0.04-0.30 m, any yaw,
    centre height from `floor_z` (the table top) to `above` over the object's top.

    Half are drawn uniformly in the object's bounding box at its current door angle grown
    by `margin` horizontally (base frame) and up to `above` over its top; half near a random
    point of the object's surface (offsets up to half the box plus 5 cm), where whether the
    box touches it is decided by centimetres.
    """
    size = rng.uniform(0.04, 0.30, 3)
    yaw_rel = float(rng.uniform(-math.pi, math.pi))
    rot, origin, base_yaw = _base_pose(world, la)
    pts = world.surface_points(la)
    local = (pts - origin) @ rot
    lo, hi = local.min(0), local.max(0)
    top_z = float(pts[:, 2].max())
    if rng.random() < 0.5:
        c_local = rng.uniform(
            [lo[0] - margin, lo[1] - margin, 0.0], [hi[0] + margin, hi[1] + margin, 0.0]
        )
        center = origin + rot @ c_local
        center[2] = float(rng.uniform(floor_z, top_z + above))
    else:
        anchor = pts[int(rng.integers(len(pts)))]
        center = anchor + rng.uniform(-1.0, 1.0, 3) * (size / 2 + 0.05)
        center[2] = float(np.clip(center[2], floor_z, top_z + above))
    return center, float(base_yaw + yaw_rel), size


def sample_obstacle_in_cavity(
    world: World,
    la: LoadedAsset,
    rng: np.random.Generator,
    protrude: float = 0.12,
) -> tuple[np.ndarray, float, np.ndarray]:
    """An object-sized box (centre, yaw, size; sides 3-12 cm) in the asset's cavity
    (`cavity_box`), as a stowed object or one being put in: half rest on the cavity floor
    (CAVITY_REST_GAP above it), half anywhere in its volume; half nearly aligned with the
    cavity (yaw within 0.3 rad), half at any yaw; its front face from the back wall to
    `protrude` beyond the open front (through the closed door's plane), half of them within
    4 cm of that plane. Most lie within the walls (one in five may touch one); whether the
    door hits it decides the rest.
    Raises ValueError for an asset without a known cavity."""
    cav = cavity_box(la)
    if cav is None:
        raise ValueError(f"{la.asset.asset_id}: no known cavity (not a procedural microwave)")
    lo, hi = cav
    ext = hi - lo
    size = rng.uniform(0.03, 0.12, 3)
    yaw_rel = float(
        rng.uniform(-0.3, 0.3) if rng.random() < 0.5 else rng.uniform(-math.pi, math.pi)
    )
    # shrink a box whose footprint or height does not fit the cavity
    half = _footprint_half(size, yaw_rel)
    fit = min(1.0, *(0.95 * ext[:2] / (2 * half)), 0.95 * ext[2] / size[2])
    size, half = size * fit, half * fit
    slack = 0.01 if rng.random() < 0.2 else -0.002  # > 0: may touch a side wall
    cy = float(rng.uniform(lo[1] + half[1] - slack, hi[1] - half[1] + slack))
    # half near the closed door's plane (4 cm inside to `protrude` out), half anywhere
    back = lo[0] + 2 * half[0] - slack
    front = float(
        rng.uniform(max(back, hi[0] - 0.04) if rng.random() < 0.5 else back, hi[0] + protrude)
    )
    cx = front - half[0]
    if rng.random() < 0.5:
        cz = lo[2] + CAVITY_REST_GAP + size[2] / 2
    else:
        cz = float(rng.uniform(lo[2] + size[2] / 2 - slack, hi[2] - size[2] / 2 + slack))
    rot, origin, base_yaw = _base_pose(world, la)
    center = origin + rot @ np.array([cx, cy, cz])
    return center, float(base_yaw + yaw_rel), size


def sample_obstacle_reaching_in(
    world: World, la: LoadedAsset, rng: np.random.Generator, protrude: float = 0.18
) -> tuple[np.ndarray, float, np.ndarray]:
    """A box the size of an arm link (one side 8-26 cm, the others 3-14 cm; the hand is 21
    cm across) reaching into the asset's cavity (`cavity_box`), as the hand, wrist and held
    box are when a stowed object slides in: its centre from the cavity's back half to
    `protrude` out of the open front, anywhere across it (walls decide), half of them just
    above the floor (the hand holding a box low), half at any height; any yaw. The cavity's
    walls, floor, ceiling and the door decide the label.
    Raises ValueError for an asset without a known cavity."""
    cav = cavity_box(la)
    if cav is None:
        raise ValueError(f"{la.asset.asset_id}: no known cavity (not a procedural microwave)")
    lo, hi = cav
    size = rng.permutation([rng.uniform(0.08, 0.26), *rng.uniform(0.03, 0.14, 2)])
    yaw_rel = float(rng.uniform(-math.pi, math.pi))
    cx = float(rng.uniform((lo[0] + hi[0]) / 2, hi[0] + protrude))
    cy = float(rng.uniform(lo[1], hi[1]))
    if rng.random() < 0.5:
        cz = lo[2] + CAVITY_REST_GAP + float(rng.uniform(0.0, 0.03)) + size[2] / 2
    else:
        cz = float(rng.uniform(lo[2], hi[2]))
    rot, origin, base_yaw = _base_pose(world, la)
    center = origin + rot @ np.array([cx, cy, cz])
    return center, float(base_yaw + yaw_rel), size
