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
# free-space move reaches (docs/decisions/0010-decoded-surface-start-test.md): the sampled
# starts that are reachable sit a median 8 cm from that surface, the unreachable ones 1.8-2.3 cm.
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


def rank_by_clearance(
    clearance: np.ndarray,
    score: np.ndarray | None = None,
    surface_clearance: np.ndarray | None = None,
) -> np.ndarray:
    """Every candidate in order of preference, given q_1's clearances [k] (m) to the observed
    cloud: the clear ones by `score` (best first; default: seed order), then the others by
    clearance (most first). With `surface_clearance` [k] (m, to the decoded complete surface)
    the clear ones that also keep SURFACE_START_CLEARANCE_M from it go first; it only narrows
    the choice, so a start the observed cloud allows is never ruled out alone. The first is
    `pick_by_clearance`'s; the rest are what a planner falls back on when it cannot execute
    the first (an arm that cannot reach it)."""
    clr = np.asarray(clearance, dtype=float)
    ok = clr >= start_clearance_m()
    tiers = [ok]
    if surface_clearance is not None:
        both = ok & (np.asarray(surface_clearance) >= SURFACE_START_CLEARANCE_M)
        tiers = [both, ok & ~both]
    sc = np.zeros(len(clr)) if score is None else np.asarray(score, dtype=float)
    order = [np.flatnonzero(t)[np.argsort(-sc[t], kind="stable")] for t in tiers]
    rest = np.flatnonzero(~ok)
    order.append(rest[np.argsort(-clr[rest], kind="stable")])
    return np.concatenate(order).astype(int)


def pick_by_clearance(
    clearance: np.ndarray,
    score: np.ndarray | None = None,
    surface_clearance: np.ndarray | None = None,
) -> int:
    """Candidate to execute given q_1's clearances [k] (m) to the observed cloud: among the
    clear ones the best `score` (default: the first, i.e. seed order); if none is clear, the
    one with the most clearance (rank_by_clearance, whose first it is)."""
    return int(rank_by_clearance(clearance, score, surface_clearance)[0])
