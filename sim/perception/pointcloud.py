"""Depth image + intrinsics + extrinsics + mask -> fixed-size world-frame point cloud.

The one back-projection path shared by simulated and real captures.
"""

from __future__ import annotations

import numpy as np

DEFAULT_N_POINTS = 1024


def _check_matrix(name: str, m: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    m = np.asarray(m, dtype=np.float64)
    if m.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name} contains NaN or inf")
    return m


def validate_capture(
    depth: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray, mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Check shapes / values; raises ValueError naming the offending argument."""
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.size == 0:
        raise ValueError(f"depth must be a 2-D [H, W] image, got shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.number):
        raise ValueError(f"depth must be numeric, got dtype {depth.dtype}")
    depth = depth.astype(np.float64)
    if not np.all(np.isfinite(depth)):
        raise ValueError("depth contains NaN or inf; encode missing returns as 0")
    if np.any(depth < 0):
        raise ValueError("depth has negative values; expected metres >= 0 (0 = missing)")
    k = _check_matrix("intrinsics", intrinsics, (3, 3))
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ValueError(
            f"intrinsics focal lengths must be positive, got fx={k[0, 0]} fy={k[1, 1]}"
        )
    t = _check_matrix("extrinsics", extrinsics, (4, 4))
    r = t[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-3) or not np.allclose(t[3], [0, 0, 0, 1]):
        raise ValueError("extrinsics must be a rigid 4x4 camera-to-world transform")
    mask = np.asarray(mask)
    if mask.shape != depth.shape:
        raise ValueError(f"mask shape {mask.shape} does not match depth shape {depth.shape}")
    mask = mask.astype(bool)
    if not mask.any():
        raise ValueError("mask is empty: no pixel belongs to the object")
    return depth, k, t, mask


def backproject(
    depth: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray, mask: np.ndarray
) -> np.ndarray:
    """All valid masked pixels as world points [P, 3] (no resampling)."""
    depth, k, t, mask = validate_capture(depth, intrinsics, extrinsics, mask)
    v, u = np.nonzero(mask & (depth > 0))
    z = depth[v, u]
    x = (u - k[0, 2]) * z / k[0, 0]
    y = (v - k[1, 2]) * z / k[1, 1]
    pc = np.stack([x, y, z], axis=1)
    return pc @ t[:3, :3].T + t[:3, 3]


def resample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Exactly `n` points: a random subset, or random repeats when there are fewer."""
    if n <= 0:
        raise ValueError(f"n_points must be positive, got {n}")
    if len(points) == 0:
        raise ValueError("cannot resample an empty point cloud")
    idx = rng.choice(len(points), size=n, replace=len(points) < n)
    return points[idx]


def cloud_from_depth(
    depth: np.ndarray,
    intrinsics: np.ndarray,
    extrinsics: np.ndarray,
    mask: np.ndarray,
    n_points: int = DEFAULT_N_POINTS,
    rng: np.random.Generator | None = None,
    min_points: int = 1,
) -> np.ndarray:
    """World-frame partial cloud [n_points, 3] float32 from one masked depth image.

    depth: [H,W] metres (z-depth), 0 = missing. intrinsics: 3x3 K. extrinsics: 4x4
    camera-to-world (x right, y down, z forward). mask: [H,W] bool, True on the object.
    """
    pts = backproject(depth, intrinsics, extrinsics, mask)
    if len(pts) < min_points:
        raise ValueError(
            f"mask selects only {len(pts)} pixels with valid depth (need {min_points}); "
            "check depth units and that mask overlaps valid depth"
        )
    return resample(pts, n_points, rng or np.random.default_rng(0)).astype(np.float32)
