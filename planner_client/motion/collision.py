"""Joint limits, configuration checks and collision queries for the Panda on its rail.

A configuration is the 8-vector [rail, panda_joint1..7]; the fingers are never moved here.
All checks set the robot's joints, so callers that must leave the robot untouched wrap them
in `preserved_configuration`.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from sim.robot.panda import ARM_JOINTS, RAIL_JOINT, Panda

DOF = 8
CONFIG_JOINTS: tuple[str, ...] = (RAIL_JOINT, *ARM_JOINTS)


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
    """

    def __init__(self, panda: Panda, obstacles: Iterable[int] = (), margin: float = 0.0) -> None:
        if not np.isfinite(margin) or margin < 0:
            raise ValueError(f"margin must be a finite number >= 0, got {margin!r}")
        self.panda = panda
        self.client = panda.client
        self.body = panda.body
        self.obstacles = check_obstacles(panda, obstacles)
        self.margin = float(margin)
        self.lower, self.upper = joint_limits(panda)
        self._joints = [panda.joint[n] for n in CONFIG_JOINTS]
        self._link_names = {v: k for k, v in panda.link.items()}
        # getBodyInfo is (base link name, body name); createMultiBody bodies have no body name.
        self._body_names = {
            o: (info[1] or info[0]).decode(errors="replace")
            for o, info in ((o, self.client.getBodyInfo(o)) for o in self.obstacles)
        }

    def set(self, q: Sequence[float] | np.ndarray) -> None:
        # One multi-joint reset is ~5x faster than eight resetJointState calls.
        self.client.resetJointStatesMultiDof(self.body, self._joints, [[float(v)] for v in q])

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
        for o in self.obstacles:
            for pt in self.client.getClosestPoints(self.body, o, self.margin):
                if pt[8] < self.margin:
                    link = self._link_names.get(pt[3], str(pt[3]))
                    what = "collides with" if pt[8] < 0 else "is within the margin of"
                    return f"{link} {what} body {o} ({self._body_names[o]}), d={pt[8]:.4f} m"
        return None

    def is_valid(self, q: Sequence[float] | np.ndarray) -> bool:
        return self.collision(q) is None
