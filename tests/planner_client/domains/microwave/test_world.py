import numpy as np

from planner_client.domains.microwave.world import STRAY_NEIGHBOURS, without_strays


def _brute_force(points: np.ndarray, radius: float) -> np.ndarray:
    d2 = ((points[:, None] - points[None]) ** 2).sum(-1)
    return points[(d2 < radius**2).sum(1) - 1 >= STRAY_NEIGHBOURS]


def test_without_strays_keeps_exactly_the_points_with_enough_neighbours() -> None:
    rng = np.random.default_rng(3)
    dense = rng.normal([0.1, 0.8, 0.5], 0.03, (900, 3))  # a surface-like cluster
    strays = rng.uniform(-0.5, 0.5, (60, 3)) + [0.0, 0.8, 0.5]
    ties = np.repeat(dense[:3], 2, axis=0)  # equal x values across block boundaries
    pts = np.concatenate([dense, strays, ties])
    kept = without_strays(pts, 0.02)
    expected = _brute_force(pts, 0.02)
    np.testing.assert_array_equal(kept, expected)  # same points, in the input's order
    assert 0 < len(kept) < len(pts)
