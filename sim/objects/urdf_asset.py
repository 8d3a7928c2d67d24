"""Articulated assets from any URDF whose articulation of interest is a revolute door.

Nothing downstream assumes an asset came from the procedural generator: everything goes
through `ArticulatedAsset`, which maps the door joint value q to the project's door angle
convention (theta = 0 closed, positive open, see docs/CONVENTIONS.md):

    theta = sign * (q - q_closed),   sign = +1 if closed at the lower limit else -1.
"""

from __future__ import annotations

import hashlib
import logging
import os
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from sim.client import direct_client

log = logging.getLogger(__name__)

DEFAULT_DOOR_FRICTION = 0.1  # N m, used when the URDF gives no <dynamics friction>
DEFAULT_DOOR_DAMPING = 0.05


@dataclass
class JointInfo:
    name: str
    type: str
    parent: str
    child: str
    lower: float
    upper: float
    damping: float
    friction: float


@dataclass
class ArticulatedAsset:
    """An object with one revolute door; `urdf_path` may come from anywhere."""

    asset_id: str
    urdf_path: str
    door_joint: str
    door_link: str
    closed_at: str  # "lower" or "upper": which joint limit is the closed door
    joint_lower: float
    joint_upper: float
    door_friction: float = DEFAULT_DOOR_FRICTION
    door_damping: float = DEFAULT_DOOR_DAMPING
    source: str = "urdf"  # "procedural" or "urdf"
    params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.closed_at not in ("lower", "upper"):
            raise ValueError(f"closed_at must be 'lower' or 'upper', got {self.closed_at!r}")

    @property
    def sign(self) -> float:
        return 1.0 if self.closed_at == "lower" else -1.0

    @property
    def q_closed(self) -> float:
        return self.joint_lower if self.closed_at == "lower" else self.joint_upper

    @property
    def theta_max(self) -> float:
        """Largest door angle the joint limits allow (rad)."""
        return float(self.joint_upper - self.joint_lower)

    def joint_from_angle(self, theta: float) -> float:
        return float(self.q_closed + self.sign * theta)

    def angle_from_joint(self, q: float) -> float:
        return float(self.sign * (q - self.q_closed))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ArticulatedAsset:
        return cls(**d)


def parse_joints(urdf_path: str) -> list[JointInfo]:
    root = ET.parse(urdf_path).getroot()
    out = []
    for j in root.findall("joint"):
        lim = j.find("limit")
        dyn = j.find("dynamics")
        parent = j.find("parent")
        child = j.find("child")
        out.append(
            JointInfo(
                name=j.get("name", ""),
                type=j.get("type", ""),
                parent=parent.get("link", "") if parent is not None else "",
                child=child.get("link", "") if child is not None else "",
                lower=float(lim.get("lower", 0.0)) if lim is not None else 0.0,
                upper=float(lim.get("upper", 0.0)) if lim is not None else 0.0,
                damping=float(dyn.get("damping", 0.0)) if dyn is not None else 0.0,
                friction=float(dyn.get("friction", 0.0)) if dyn is not None else 0.0,
            )
        )
    return out


def descendants(joints: list[JointInfo], link: str) -> list[str]:
    """`link` and every link below it in the kinematic tree."""
    out = [link]
    frontier = [link]
    while frontier:
        cur = frontier.pop()
        for j in joints:
            if j.parent == cur and j.child not in out:
                out.append(j.child)
                frontier.append(j.child)
    return out


def _closed_limit_by_aabb(urdf_path: str, joint_name: str, lower: float, upper: float) -> str:
    """The closed limit is the one where the object's bounding box is smallest."""

    c = direct_client()
    try:
        body = c.loadURDF(urdf_path, useFixedBase=True)
        idx = next(
            i
            for i in range(c.getNumJoints(body))
            if c.getJointInfo(body, i)[1].decode() == joint_name
        )
        vols = []
        for q in (lower, upper):
            c.resetJointState(body, idx, q)
            lo = np.full(3, np.inf)
            hi = np.full(3, -np.inf)
            for link in range(-1, c.getNumJoints(body)):
                a, b = c.getAABB(body, link)
                lo, hi = np.minimum(lo, a), np.maximum(hi, b)
            vols.append(float(np.prod(hi - lo)))
        return "lower" if vols[0] <= vols[1] else "upper"
    finally:
        c.disconnect()


def load_urdf_asset(
    urdf_path: str,
    door_joint: str | None = None,
    closed_at: str = "auto",
    asset_id: str | None = None,
    door_friction: float | None = None,
    door_damping: float | None = None,
) -> ArticulatedAsset:
    """Describe an external URDF as an `ArticulatedAsset`.

    door_joint: name of the door's revolute joint; None picks the single revolute joint (if
        several, the one carrying the most geometry, with a warning).
    closed_at: "lower", "upper" or "auto" (the limit with the smaller bounding box is closed).
    """
    from sim.objects.geometry import parse_link_geometry

    if not os.path.isfile(urdf_path):
        raise ValueError(f"urdf_path does not exist: {urdf_path}")
    urdf_path = os.path.abspath(urdf_path)
    joints = parse_joints(urdf_path)
    revolute = [j for j in joints if j.type == "revolute"]
    if door_joint is not None:
        match = [j for j in joints if j.name == door_joint]
        if not match:
            raise ValueError(
                f"door_joint {door_joint!r} not in {urdf_path}; joints: {[j.name for j in joints]}"
            )
        if match[0].type != "revolute":
            raise ValueError(f"door_joint {door_joint!r} is {match[0].type}, expected revolute")
        dj = match[0]
    elif not revolute:
        raise ValueError(f"no revolute joint in {urdf_path}; cannot find a door")
    elif len(revolute) == 1:
        dj = revolute[0]
    else:
        geoms = parse_link_geometry(urdf_path)

        def area(j: JointInfo) -> float:
            return sum(
                sum(pr.area for pr in geoms[name].primitives)
                for name in descendants(joints, j.child)
                if name in geoms
            )

        dj = max(revolute, key=area)
        log.warning(
            "%s has %d revolute joints %s; using %r as the door (pass door_joint to choose)",
            urdf_path,
            len(revolute),
            [j.name for j in revolute],
            dj.name,
        )
    if not dj.upper > dj.lower:
        raise ValueError(f"door joint {dj.name!r} needs limits with upper > lower")
    if closed_at == "auto":
        closed_at = _closed_limit_by_aabb(urdf_path, dj.name, dj.lower, dj.upper)
    if asset_id is None:
        h = hashlib.sha1(urdf_path.encode()).hexdigest()[:8]
        asset_id = f"urdf_{os.path.basename(os.path.dirname(urdf_path)) or 'asset'}_{h}"
    return ArticulatedAsset(
        asset_id=asset_id,
        urdf_path=urdf_path,
        door_joint=dj.name,
        door_link=dj.child,
        closed_at=closed_at,
        joint_lower=dj.lower,
        joint_upper=dj.upper,
        door_friction=door_friction
        if door_friction is not None
        else (dj.friction or DEFAULT_DOOR_FRICTION),
        door_damping=door_damping
        if door_damping is not None
        else (dj.damping or DEFAULT_DOOR_DAMPING),
        source="urdf",
    )
