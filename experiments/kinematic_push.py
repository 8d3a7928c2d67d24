"""A kinematic door: where a point tool sweeping along waypoints leaves a door, from geometry.

A reference for the ranking audit (experiments/ranking.py), not a model the robot has: fed the
simulator's *true* hinge frame and door extent, it says how well candidates could be ranked if
the door's geometry were known exactly, which the learned outcome model has to infer from a
partial cloud.

The door is a slab in its closed hinge frame (r from the hinge, v along the opening motion, h
along the axis): r in [0, length], v in [v_inner, v_outer], h in [h_min, h_max], rotated by the
door angle about the axis. The tool is a sphere of the gripper's radius. A tool entering the
slab from the outer face pushes the door closed, from the inner face open, until it rests on
that face; the door does not move by itself (its joint friction holds it) and stops at 0 and
at its limit. Inertia, the body and the handle are ignored.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from sim.objects.urdf_asset import ArticulatedAsset


@dataclass(frozen=True)
class DoorGeometry:
    origin: np.ndarray  # [3] a point on the hinge axis (world)
    basis: np.ndarray  # [3, 3] columns e_r, e_v, axis of the closed door (world)
    length: float  # hinge to free edge (m)
    h_min: float
    h_max: float
    v_inner: float  # inner face (towards the body), door frame v
    v_outer: float  # outer face
    theta_max: float  # the door's upper limit (rad)


def true_geometry(asset: ArticulatedAsset, pose: np.ndarray) -> DoorGeometry:
    """The simulator's door geometry of `asset` at `pose` (closed-door frame)."""
    from sim.push.scripted import door_extent, door_faces
    from sim.world import get_world

    world = get_world()
    la = world.activate(asset, pose, 0.0)
    origin, basis = world.door_basis(la)
    length, h_min, h_max = door_extent(la)
    v_inner, v_outer = door_faces(la)
    return DoorGeometry(
        origin=origin,
        basis=basis,
        length=length,
        h_min=h_min,
        h_max=h_max,
        v_inner=v_inner,
        v_outer=v_outer,
        theta_max=float(asset.theta_max),
    )


def sweep_final_angle(
    waypoints: np.ndarray,
    geom: DoorGeometry,
    theta1: float,
    tool_radius: float | None = None,
    step: float = 0.004,
) -> float:
    """Door angle after the tool starts at waypoints[0] and moves through the rest [K, 3]."""
    if tool_radius is None:
        from sim.robot.gripper import TIP_RADIUS

        tool_radius = TIP_RADIUS
    w = np.asarray(waypoints, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != 3 or len(w) < 1 or not np.all(np.isfinite(w)):
        raise ValueError(f"waypoints must be finite [K, 3], got shape {w.shape}")
    c = (w - geom.origin) @ geom.basis  # closed-frame (x along e_r, y along e_v, h)
    pts = [c[:1]]
    for a, b in zip(c[:-1], c[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        pts.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    path = np.concatenate(pts)
    rad = tool_radius
    mid = 0.5 * (geom.v_inner + geom.v_outer)
    theta = float(theta1)
    prev_v: float | None = None
    side = 0  # face the tool is pressing: +1 outer (closing), -1 inner (opening), 0 none
    for x, y, h in path:
        rho, phi = float(np.hypot(x, y)), float(np.arctan2(y, x))
        v = rho * np.sin(phi - theta)
        r = rho * np.cos(phi - theta)
        overlaps = (
            geom.h_min - rad < h < geom.h_max + rad
            and -rad < r < geom.length + rad
            and geom.v_inner - rad < v < geom.v_outer + rad
        )
        if not overlaps or prev_v is None or rho <= 1e-6:
            side = 0
        else:
            # the face is the one the tool came from, and stays so while it presses (a door
            # held at a limit does not let the tool through to the other face)
            side = side or (1 if prev_v >= mid else -1)
            if side > 0:
                s = np.clip((geom.v_outer + rad) / rho, -1.0, 1.0)
                theta = min(theta, phi - float(np.arcsin(s)))
            else:
                s = np.clip((geom.v_inner - rad) / rho, -1.0, 1.0)
                theta = max(theta, phi - float(np.arcsin(s)))
            theta = float(np.clip(theta, 0.0, geom.theta_max))
            v = rho * np.sin(phi - theta)
        prev_v = v
    return theta
