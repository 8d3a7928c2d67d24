"""Whether a tool start could be reached at all.

Execution teleports the tool to waypoints[0]: the free-space move there is the planner's
job. A learned sampler can put that first waypoint where no free-space move leads: behind
the door, inside the body, where the door's gap is narrower than the tool (*enclosed*), or
with the tool's centre inside the object (*inside*: deeper than the tool's radius, where
PyBullet resolves the overlap by shoving the door). The tables score such starts strictly.
"""

from __future__ import annotations

import numpy as np

from sim.push.scripted import door_extent, door_faces
from sim.world import LoadedAsset, World


def start_enclosed(
    world: World, la: LoadedAsset, angle: float, point: np.ndarray, tool_radius: float
) -> bool:
    """True when `point` lies behind the door's inner face, within the door's extent, while
    the gap at the free edge (length * sin(angle)) is narrower than the tool. The asset is
    posed in `world` with its door at `angle` (the frame read is the current door frame)."""
    length, h_min, h_max = door_extent(la)
    if length * np.sin(max(float(angle), 0.0)) >= 2.0 * tool_radius:
        return False
    origin, basis = world.door_basis(la)
    r, v, h = (np.asarray(point, dtype=np.float64) - origin) @ basis
    v_inner = door_faces(la)[0]
    return bool(0.0 <= r <= length and h_min <= h <= h_max and v < v_inner)


def tool_penetration(world: World, la: LoadedAsset) -> float:
    """How deep (m, >= 0) the gripper's tool, where it is now, overlaps the object."""
    cps = world.client.getClosestPoints(world.gripper.body, la.body, 0.0)
    return max([0.0, *(-pt[8] for pt in cps)])
