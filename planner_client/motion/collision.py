"""Joint limits, configuration checks and collision queries for the Panda on its rail.

A configuration is the 8-vector [rail, panda_joint1..7]; the fingers are never moved here,
except to the holding opening an `Attachment` names. All checks set the robot's joints, so
callers that must leave the robot untouched wrap them in `preserved_configuration`.

An `Attachment` is an object held rigidly in the hand: the checker moves it with the grasp
target and requires it to keep `margin` from the obstacles and to touch no robot link other
than the hand and fingers.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any
from weakref import WeakKeyDictionary

import numpy as np
import pybullet as p

from sim.robot.panda import ARM_JOINTS, EE_LINK, FINGER_JOINTS, RAIL_JOINT, Panda

DOF = 8
CONFIG_JOINTS: tuple[str, ...] = (RAIL_JOINT, *ARM_JOINTS)
# Links a held object may touch: it is squeezed between the fingers, next to the palm.
# contact_only bodies: touching is allowed, entering deeper than this is not (m)
CONTACT_TOLERANCE = 0.001
HOLDING_LINKS = frozenset({"panda_hand", "panda_leftfinger", "panda_rightfinger", EE_LINK})
# The order the links of a robot are checked against a mesh obstacle in, the one last found
# too close first (shared by every checker of that robot: most are short-lived, one per IK)
_MESH_LINK_ORDER: WeakKeyDictionary[Panda, list[int]] = WeakKeyDictionary()


def _pose_matrix(
    pos: Sequence[float] | np.ndarray, quat: Sequence[float] | np.ndarray
) -> np.ndarray:
    """4x4 from a position and an xyzw quaternion."""
    x, y, z, w = (float(v) for v in quat)
    n = x * x + y * y + z * z + w * w
    s = 2.0 / n if n > 0 else 0.0
    m = np.eye(4)
    m[:3, :3] = [
        [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
        [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
        [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
    ]
    m[:3, 3] = [float(v) for v in pos]
    return m


def _matrix_quat(r: np.ndarray) -> tuple[float, float, float, float]:
    """xyzw quaternion of a rotation matrix (Shepperd's method: stable for every angle)."""
    t = float(r[0, 0] + r[1, 1] + r[2, 2])
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0, 0.0, 0.0, (r[k, j] - r[j, k]) / s]
        q[i] = s / 4
        q[j] = (r[j, i] + r[i, j]) / s
        q[k] = (r[k, i] + r[i, k]) / s
    arr = np.asarray(q, dtype=np.float64)
    arr = arr / np.linalg.norm(arr)
    return tuple(float(v) for v in (arr if arr[3] >= 0 else -arr))  # type: ignore[return-value]


@dataclass(frozen=True)
class Attachment:
    """An object held rigidly in the hand, for collision checking while carrying it.

    in_hand: 4x4 pose of the object's frame (a box: its centre) in the grasp-target frame
        (`panda_grasptarget`); `planner_client.motion.grasp.object_in_hand` gives it.
    size: full extents (m) of a box: the checker adds a collision-only box of that size to
        the robot's client (in no collision group, so a simulation never feels it) and
        removes it on `CollisionChecker.close()`.
    body: instead of `size`, an existing body id in the robot's client (say, the planner's
        model of the box): the checker moves it with the hand and puts it back on close().
        If it is also listed among the obstacles, it is skipped there.
    finger: opening per finger (m, panda_finger_joint1/2) to hold while checking, e.g. half
        the grasp width; None leaves the fingers where they are.
    """

    in_hand: np.ndarray = field(compare=False)
    size: tuple[float, float, float] | None = None
    body: int | None = None
    finger: float | None = None

    def __post_init__(self) -> None:
        m = np.asarray(self.in_hand, dtype=np.float64)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise ValueError(f"in_hand must be a finite 4x4 matrix, got shape {m.shape}")
        if not np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-6):
            raise ValueError("in_hand's rotation part must be orthonormal")
        object.__setattr__(self, "in_hand", m.copy())
        if (self.size is None) == (self.body is None):
            raise ValueError("an Attachment needs exactly one of size or body")
        if self.size is not None:
            sz = tuple(float(v) for v in self.size)
            if len(sz) != 3 or not all(np.isfinite(v) and v > 0 for v in sz):
                raise ValueError(f"size must be 3 positive extents (m), got {self.size!r}")
            object.__setattr__(self, "size", sz)
        if self.finger is not None and not (np.isfinite(self.finger) and self.finger >= 0):
            raise ValueError(f"finger must be a finite opening >= 0 (m), got {self.finger!r}")


def joint_limits(panda: Panda) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) of [rail, 7 arm joints], as stored in the robot's URDF."""
    lo, hi = zip(*(panda.limits(n) for n in CONFIG_JOINTS), strict=True)
    return np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)


def as_config(name: str, q: Any, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """`q` as a float 8-vector inside the limits, or ValueError naming `name`."""
    if q is None:
        raise ValueError(f"{name} must be {DOF} numbers [rail, 7 arm joints], got None")
    try:
        arr = np.asarray(q, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be {DOF} numbers [rail, 7 arm joints]: {e}") from None
    if arr.shape != (DOF,):
        raise ValueError(
            f"{name} must have shape ({DOF},) [rail, 7 arm joints], got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    bad = [
        f"{CONFIG_JOINTS[i]}={arr[i]:.6g} not in [{lower[i]:.6g}, {upper[i]:.6g}]"
        for i in range(DOF)
        if not lower[i] <= arr[i] <= upper[i]
    ]
    if bad:
        raise ValueError(f"{name} is outside the joint limits: {'; '.join(bad)}")
    return arr.copy()


def check_obstacles(panda: Panda, obstacles: Iterable[int]) -> tuple[int, ...]:
    """Obstacle body ids as a tuple of ints that exist in the robot's client."""
    ids = tuple(obstacles)
    n_bodies = panda.client.getNumBodies()
    existing = {panda.client.getBodyUniqueId(i) for i in range(n_bodies)}
    for o in ids:
        if isinstance(o, bool) or not isinstance(o, int | np.integer):
            raise ValueError(f"obstacles must be PyBullet body ids (int), got {o!r}")
        if int(o) == panda.body:
            raise ValueError("obstacles must not contain the robot's own body id")
        if int(o) not in existing:
            raise ValueError(f"obstacles: no body with id {int(o)} in the robot's client")
    return tuple(int(o) for o in ids)


@contextmanager
def preserved_configuration(panda: Panda) -> Iterator[None]:
    """Restore every movable joint (position and velocity) on exit, whatever happens inside."""
    c, body = panda.client, panda.body
    saved = [(panda.joint[n], *c.getJointState(body, panda.joint[n])[:2]) for n in panda.movable]
    try:
        yield
    finally:
        for j, pos, vel in saved:
            c.resetJointState(body, j, pos, vel)


class CollisionChecker:
    """Validity of configurations: joint limits, self-collision, clearance to obstacles.

    Self-collision uses contact points after one `performCollisionDetection()` (they honour
    the URDF self-collision flags and the filtered link pairs); obstacle clearance uses
    closest-point queries so that a positive `margin` is exact rather than bounded by the
    contact breaking threshold.

    attachment: an object held in the hand (see `Attachment`); call `close()` (or use the
        checker as a context manager) to remove what it added to the client.
    contact_only: bodies the robot (and the held object) may touch but not penetrate by
        more than 1 mm; they get no margin. Any of them listed in `obstacles` too is
        contact-only.
    """

    def __init__(
        self,
        panda: Panda,
        obstacles: Iterable[int] = (),
        margin: float = 0.0,
        attachment: Attachment | None = None,
        contact_only: Iterable[int] = (),
    ) -> None:
        if not np.isfinite(margin) or margin < 0:
            raise ValueError(f"margin must be a finite number >= 0, got {margin!r}")
        if attachment is not None and not isinstance(attachment, Attachment):
            raise TypeError(f"attachment must be an Attachment, got {type(attachment).__name__}")
        self.panda = panda
        self.client = panda.client
        self.body = panda.body
        # contact_only bodies may be touched, not entered: the box being grasped in the last
        # centimetres of the approach, the support a held box is put down on
        self.contact_only = check_obstacles(panda, contact_only)
        self.obstacles = tuple(
            o for o in check_obstacles(panda, obstacles) if o not in self.contact_only
        )
        self.margin = float(margin)
        self.lower, self.upper = joint_limits(panda)
        self._joints = [panda.joint[n] for n in CONFIG_JOINTS]
        self._link_names = {v: k for k, v in panda.link.items()}
        # getBodyInfo is (base link name, body name); createMultiBody bodies have no body name.
        self._body_names = {
            o: (info[1] or info[0]).decode(errors="replace")
            for o, info in (
                (o, self.client.getBodyInfo(o)) for o in (*self.obstacles, *self.contact_only)
            )
        }
        # triangle-mesh obstacles (observed clouds, decoded surfaces): a whole-body query of
        # the arm near one returns every close triangle pair (hundreds in contact); one link
        # at a time stops at the first link too close (1.1-1.6x faster on planner queries)
        self._meshes = frozenset(
            o
            for o in (*self.obstacles, *self.contact_only)
            if any(d[2] == p.GEOM_MESH for d in self.client.getCollisionShapeData(o, -1))
        )
        self.attachment = attachment
        self._held: int | None = None  # body id of the held object while checking
        self._held_saved: tuple[Any, Any] | None = None
        self._created = False
        if attachment is not None:
            self._attach(attachment)

    # -- the held object ------------------------------------------------------------------
    def _attach(self, att: Attachment) -> None:
        c = self.client
        if att.body is not None:
            (held,) = check_obstacles(self.panda, [att.body])
            self._held = held
            self._held_saved = c.getBasePositionAndOrientation(held)
        else:
            assert att.size is not None
            shape = c.createCollisionShape(p.GEOM_BOX, halfExtents=[v / 2 for v in att.size])
            self._held = int(c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape))
            # group 0 / mask 0: nothing in a simulation touches it; closest-point queries do
            c.setCollisionFilterGroupMask(self._held, -1, 0, 0)
            self._created = True
        # the held object is carried, so it is no obstacle of its own (nor of the arm)
        self._obstacles_robot = tuple(o for o in self.obstacles if o != self._held)
        self._contact_only_held = tuple(o for o in self.contact_only if o != self._held)
        self._holding_links = {self.panda.link[n] for n in HOLDING_LINKS if n in self.panda.link}
        self._ee = self.panda.link[EE_LINK]
        self._fingers = [self.panda.joint[n] for n in FINGER_JOINTS]

    def close(self) -> None:
        """Remove the collision box an `Attachment(size=...)` added, or put an
        `Attachment(body=...)` back where it was. Safe to call twice."""
        if self._held is None:
            return
        if self._created:
            self.client.removeBody(self._held)
        elif self._held_saved is not None:
            self.client.resetBasePositionAndOrientation(self._held, *self._held_saved)
        self._held = None

    def __enter__(self) -> CollisionChecker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def held_pose(self) -> np.ndarray:
        """4x4 world pose of the held object at the robot's current configuration."""
        if self.attachment is None:
            raise ValueError("this checker holds no object")
        st = self.client.getLinkState(self.body, self._ee, computeForwardKinematics=True)
        held: np.ndarray = _pose_matrix(st[4], st[5]) @ self.attachment.in_hand
        return held

    def set(self, q: Sequence[float] | np.ndarray) -> None:
        # One multi-joint reset is ~5x faster than eight resetJointState calls.
        self.client.resetJointStatesMultiDof(self.body, self._joints, [[float(v)] for v in q])
        if self.attachment is not None and self.attachment.finger is not None:
            f = float(self.attachment.finger)
            self.client.resetJointStatesMultiDof(self.body, self._fingers, [[f], [f]])

    def within_limits(self, q: Sequence[float] | np.ndarray) -> bool:
        arr = np.asarray(q, dtype=np.float64)
        return bool(np.all(arr >= self.lower) and np.all(arr <= self.upper))

    def collision(self, q: Sequence[float] | np.ndarray) -> str | None:
        """Why `q` is invalid (limits, self-collision, obstacle), or None when it is valid."""
        if not self.within_limits(q):
            return "outside the joint limits"
        self.set(q)
        self.client.performCollisionDetection()
        for pt in self.client.getContactPoints(self.body, self.body):
            if pt[8] < 0 and pt[3] != pt[4]:
                a, b = sorted((self._link_names[pt[3]], self._link_names[pt[4]]))
                return f"self-collision between {a} and {b}"
        if self.attachment is not None:
            return self._collision_holding()
        for o in self.obstacles:
            pt = self._robot_near(o, self.margin, self.margin)
            if pt is not None:
                link = self._link_names.get(pt[3], str(pt[3]))
                what = "collides with" if pt[8] < 0 else "is within the margin of"
                return f"{link} {what} body {o} ({self._body_names[o]}), d={pt[8]:.4f} m"
        return self._contact_only_collision(self.body, self.contact_only)

    def _robot_near(self, o: int, distance: float, below: float) -> Any:
        """A closest point of the robot to obstacle `o` (queried within `distance`) nearer
        than `below`, or None: for a mesh obstacle link by link, the link last found too
        close first."""
        c = self.client
        if o not in self._meshes:
            for pt in c.getClosestPoints(self.body, o, distance):
                if pt[8] < below:
                    return pt
            return None
        order = _MESH_LINK_ORDER.get(self.panda)
        if order is None:  # distal links first: the hand and tool meet objects most
            order = sorted(set(self.panda.link.values()), reverse=True)
            _MESH_LINK_ORDER[self.panda] = order
        for i, link in enumerate(order):
            for pt in c.getClosestPoints(self.body, o, distance, linkIndexA=link):
                if pt[8] < below:
                    if i:
                        order.insert(0, order.pop(i))
                    return pt
        return None

    def _contact_only_collision(self, body: int, others: tuple[int, ...]) -> str | None:
        for o in others:
            if body == self.body:
                pt = self._robot_near(o, 0.0, -CONTACT_TOLERANCE)
                if pt is not None:
                    return (
                        f"{self._link_names[pt[3]]} penetrates body {o} "
                        f"({self._body_names[o]}), d={pt[8]:.4f} m"
                    )
                continue
            for pt in self.client.getClosestPoints(body, o, 0.0):
                if pt[8] < -CONTACT_TOLERANCE:
                    who = "held object" if body != self.body else self._link_names[pt[3]]
                    return f"{who} penetrates body {o} ({self._body_names[o]}), d={pt[8]:.4f} m"
        return None

    def _collision_holding(self) -> str | None:
        """Obstacle clearance of the arm and the held object, and the object against the
        arm links that are not holding it (the robot's joints are already set)."""
        c, held = self.client, self._held
        if held is None:
            raise RuntimeError("CollisionChecker was closed; its attachment is gone")
        for o in self._obstacles_robot:
            pt = self._robot_near(o, self.margin, self.margin)
            if pt is not None:
                link = self._link_names.get(pt[3], str(pt[3]))
                what = "collides with" if pt[8] < 0 else "is within the margin of"
                return f"{link} {what} body {o} ({self._body_names[o]}), d={pt[8]:.4f} m"
        t = self.held_pose()
        c.resetBasePositionAndOrientation(held, t[:3, 3].tolist(), list(_matrix_quat(t[:3, :3])))
        for o in self._obstacles_robot:
            for pt in c.getClosestPoints(held, o, self.margin):
                if pt[8] < self.margin:
                    what = "collides with" if pt[8] < 0 else "is within the margin of"
                    return f"held object {what} body {o} ({self._body_names[o]}), d={pt[8]:.4f} m"
        for pt in c.getClosestPoints(held, self.body, 0.0):
            if pt[8] < 0 and pt[4] not in self._holding_links:
                link = self._link_names.get(pt[4], str(pt[4]))
                return f"held object collides with {link}, d={pt[8]:.4f} m"
        return self._contact_only_collision(
            self.body, self._contact_only_held
        ) or self._contact_only_collision(held, self._contact_only_held)

    def is_valid(self, q: Sequence[float] | np.ndarray) -> bool:
        return self.collision(q) is None
