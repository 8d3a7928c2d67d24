"""Whether a tool start is clear of the observed cloud: the check a robot can make on the
partial cloud it has before it moves the tool to a sampled pre-contact waypoint q_1.

The partial cloud misses the object's hidden side, so a start can be clear of every observed
point and still sit inside the door. The encoder's decoder reconstructs the complete surface
from z_1 (the service's `decode`); a start is preferred when it also keeps
SURFACE_START_CLEARANCE_M from that surface.

numpy only, so the planner side (the demo, planner_client) and the paper-table harnesses
apply the same rule.
"""

from __future__ import annotations

import numpy as np

from sim.robot.gripper import TIP_RADIUS

# the pre-contact waypoint must leave room for the tool tip (TIP_RADIUS) plus this much
# sensor noise
START_MARGIN_M = 0.008


# from the decoded complete surface: the tool's radius plus the decoder's error. 3 cm is the
# smallest margin that kept every Table I pick of tuning seeds 2 / 3 off a start no
# free-space move reaches (docs/RESULTS.md, session 14): the sampled starts that are
# reachable sit a median 8 cm from that surface, the unreachable ones 1.8-2.3 cm.
SURFACE_START_CLEARANCE_M = 0.03
# points of the decoded surface the test reads
SURFACE_POINTS = 2048


def start_clearance_m() -> float:
    """Distance (m) q_1 must keep from every observed point."""
    return TIP_RADIUS + START_MARGIN_M


def cloud_clearance(points: np.ndarray, cloud: np.ndarray) -> np.ndarray:
    """Distance from each of `points` [k, 3] to the nearest point of the observed `cloud`
    [N, 3] (float64)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    c = np.asarray(cloud, dtype=np.float64).reshape(-1, 3)
    if len(c) == 0:
        raise ValueError("cloud must not be empty")
    return np.sqrt(((p[:, None, :] - c[None, :, :]) ** 2).sum(-1).min(1))


def pick_by_clearance(
    clearance: np.ndarray,
    score: np.ndarray | None = None,
    surface_clearance: np.ndarray | None = None,
) -> int:
    """Candidate to execute given q_1's clearances [k] (m) to the observed cloud: among the
    clear ones the best `score` (default: the first, i.e. seed order); if none is clear, the
    one with the most clearance. With `surface_clearance` [k] (m, to the decoded complete
    surface) the clear ones that also keep SURFACE_START_CLEARANCE_M from it go first; it
    only narrows the choice, so a start the observed cloud allows is never ruled out alone."""
    ok = np.asarray(clearance) >= start_clearance_m()
    if surface_clearance is not None:
        both = ok & (np.asarray(surface_clearance) >= SURFACE_START_CLEARANCE_M)
        if both.any():
            ok = both
    if not ok.any():
        return int(np.asarray(clearance).argmax())
    if score is None:
        return int(np.flatnonzero(ok)[0])
    return int(np.where(ok, np.asarray(score, dtype=float), -np.inf).argmax())
