"""Whether a tool start behind a nearly closed door could be reached at all.

Execution teleports the tool to waypoints[0]: the free-space move there is the planner's
job. A learned sampler can put that first waypoint behind the door, inside the body, where
the door's gap is narrower than the tool and no free-space move leads. The tables report how
often the executed starts are such places, so a figure that leans on them can be seen.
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
