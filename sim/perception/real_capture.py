"""Load a real RGB-D capture from files and turn it into a world-frame partial cloud.

Accepted files:
- depth: 16-bit PNG in millimetres, or `.npy` float in metres (0 = missing return).
- intrinsics: `.json` with `{"fx", "fy", "cx", "cy"}` or `{"K": 3x3}`, or `.npy` / `.txt` 3x3.
- extrinsics: camera-to-world 4x4 (OpenCV camera axes: x right, y down, z forward) as
  `.json` (`{"T_world_camera": 4x4}` or a bare 4x4 list), `.npy` or `.txt`.
- mask: PNG (non-zero = object) or `.npy` (bool / int).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sim.perception.pointcloud import DEFAULT_N_POINTS, cloud_from_depth


def _exists(name: str, path: str | Path) -> Path:
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{name} file not found: {p}")
    return p


def load_depth(path: str | Path) -> np.ndarray:
    p = _exists("depth", path)
    if p.suffix.lower() == ".npy":
        return np.load(p, allow_pickle=False).astype(np.float64)
    if p.suffix.lower() == ".png":
        from PIL import Image

        img = np.asarray(Image.open(p))
        if img.ndim != 2 or img.dtype not in (np.uint16, np.int32, np.uint8):
            raise ValueError(
                f"depth PNG must be single-channel 16-bit millimetres, got {img.dtype} {img.shape}"
            )
        if img.dtype == np.uint8:
            raise ValueError("depth PNG is 8-bit; expected 16-bit millimetres")
        return img.astype(np.float64) / 1000.0
    raise ValueError(f"depth must be .png (uint16 mm) or .npy (metres), got {p.suffix}")


def _load_matrix(name: str, path: str | Path, key: str) -> np.ndarray:
    p = _exists(name, path)
    suf = p.suffix.lower()
    if suf == ".npy":
        return np.load(p, allow_pickle=False).astype(np.float64)
    if suf == ".json":
        d = json.loads(p.read_text())
        if isinstance(d, dict):
            if name == "intrinsics" and {"fx", "fy", "cx", "cy"} <= d.keys():
                return np.array([[d["fx"], 0, d["cx"]], [0, d["fy"], d["cy"]], [0, 0, 1.0]])
            if key in d:
                return np.asarray(d[key], dtype=np.float64)
            raise ValueError(
                f"{name} JSON needs key {key!r}"
                + (" or fx/fy/cx/cy" if name == "intrinsics" else "")
            )
        return np.asarray(d, dtype=np.float64)
    if suf in (".txt", ".csv"):
        return np.loadtxt(p, delimiter="," if suf == ".csv" else None).astype(np.float64)
    raise ValueError(f"{name} must be .json, .npy or .txt, got {suf}")


def load_intrinsics(path: str | Path) -> np.ndarray:
    return _load_matrix("intrinsics", path, "K")


def load_extrinsics(path: str | Path) -> np.ndarray:
    return _load_matrix("extrinsics", path, "T_world_camera")


def load_mask(path: str | Path) -> np.ndarray:
    p = _exists("mask", path)
    if p.suffix.lower() == ".npy":
        return np.load(p, allow_pickle=False) != 0
    from PIL import Image

    m = np.asarray(Image.open(p))
    if m.ndim == 3:
        m = m[..., :3].max(axis=2)
    return m != 0


def cloud_from_files(
    depth: str | Path,
    intrinsics: str | Path,
    extrinsics: str | Path,
    mask: str | Path,
    n_points: int = DEFAULT_N_POINTS,
    seed: int = 0,
) -> np.ndarray:
    """World-frame partial cloud [n_points, 3] float32 of a real capture on disk."""
    return cloud_from_depth(
        load_depth(depth),
        load_intrinsics(intrinsics),
        load_extrinsics(extrinsics),
        load_mask(mask),
        n_points=n_points,
        rng=np.random.default_rng(seed),
    )
