"""The candidate pushes of one decision, each with what the choice rule knows of it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PushCandidates:
    """k sampled pushes for one observation, in sample order, and their ranking.

    q [k, T, 3]: world waypoints (q_1 the pre-contact start, q_1..q_{T-1} drive the door,
    q_T the retreat); z [k, T, d_z]: the sampled latent states, each in the latent space of
    the reading it was drawn from (`branches`: "observed" or "mirrored"; a mirrored one's
    decoded clouds must be reflected through `mirror_plane_x`).

    predicted_angle / predicted_std [k]: the push-outcome model's final door angle (None
    without one); p_goal [k]: the goal's probability (goal-directed decisions); score [k]:
    what the ranking maximised (None: seed order); cloud_clearance [k] / surface_clearance
    [k]: q_1's distance (m) to the observed cloud and to the decoded complete surface (None
    when the start test did not read it); order [k]: every candidate, best first."""

    q: np.ndarray
    z: np.ndarray
    branches: tuple[str, ...]
    mirror_plane_x: float | None
    order: np.ndarray
    cloud_clearance: np.ndarray
    surface_clearance: np.ndarray | None = None
    predicted_angle: np.ndarray | None = None
    predicted_std: np.ndarray | None = None
    p_goal: np.ndarray | None = None
    score: np.ndarray | None = None
    seed: int | None = None

    def __len__(self) -> int:
        return len(self.q)

    @property
    def best(self) -> int:
        """The candidate to execute."""
        return int(self.order[0])

    def preferred(self, m: int) -> np.ndarray:
        """The first m candidates by preference (indices), what an executor falls back on."""
        return self.order[:m]

    def plane_of(self, i: int) -> float | None:
        """The mirror plane candidate i's latents are reflected through (None: as observed)."""
        return self.mirror_plane_x if self.branches[i] == "mirrored" else None
