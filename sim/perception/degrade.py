"""Depth-image degradations that mimic a real RGB-D camera (e.g. a RealSense D435).

Applied to the metric depth image before back-projection: range-dependent Gaussian noise,
i.i.d. pixel dropout, missing returns at depth discontinuities, and blob-shaped missing
returns on the door (reflective glass). Missing pixels get depth 0, as real sensors report.
Episode-level parameters are drawn once (`sample_degrade`) so every step of a trajectory
sees the same "camera", while per-frame noise is fresh.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class DegradeConfig:
    """Ranges for episode-level degradation parameters; `enabled=False` gives clean depth."""

    enabled: bool = True
    noise_base: tuple[float, float] = (0.0005, 0.002)  # m
    noise_quadratic: tuple[float, float] = (0.001, 0.004)  # m per m^2 of depth
    dropout: tuple[float, float] = (0.0, 0.05)
    edge_dropout: tuple[float, float] = (0.2, 0.7)
    edge_threshold: float = 0.03  # m depth jump that counts as an edge
    door_glass_prob: float = 0.75  # fraction of episodes where the door loses returns
    door_missing: tuple[float, float] = (0.15, 0.7)  # ~fraction of door pixels lost
    blob_cells: int = 6  # coarse grid of the smooth random field making the holes

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass(frozen=True)
class DegradeParams:
    noise_base: float = 0.0
    noise_quadratic: float = 0.0
    dropout: float = 0.0
    edge_dropout: float = 0.0
    edge_threshold: float = 0.03
    door_missing: float = 0.0
    blob_cells: int = 6

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


NO_DEGRADE = DegradeParams()


def sample_degrade(rng: np.random.Generator, cfg: DegradeConfig | None = None) -> DegradeParams:
    cfg = cfg or DegradeConfig()
    if not cfg.enabled:
        return NO_DEGRADE
    glass = rng.random() < cfg.door_glass_prob
    return DegradeParams(
        noise_base=float(rng.uniform(*cfg.noise_base)),
        noise_quadratic=float(rng.uniform(*cfg.noise_quadratic)),
        dropout=float(rng.uniform(*cfg.dropout)),
        edge_dropout=float(rng.uniform(*cfg.edge_dropout)),
        edge_threshold=cfg.edge_threshold,
        door_missing=float(rng.uniform(*cfg.door_missing)) if glass else 0.0,
        blob_cells=cfg.blob_cells,
    )


def _smooth_field(rng: np.random.Generator, h: int, w: int, cells: int) -> np.ndarray:
    """Bilinearly upsampled uniform noise: values in [0,1] with blob structure."""
    g = rng.random((cells + 1, cells + 1))
    ys = np.linspace(0, cells, h)
    xs = np.linspace(0, cells, w)
    y0 = np.minimum(ys.astype(int), cells - 1)
    x0 = np.minimum(xs.astype(int), cells - 1)
    fy = (ys - y0)[:, None]
    fx = (xs - x0)[None, :]
    a = g[y0][:, x0]
    b = g[y0][:, x0 + 1]
    c = g[y0 + 1][:, x0]
    d = g[y0 + 1][:, x0 + 1]
    return a * (1 - fy) * (1 - fx) + b * (1 - fy) * fx + c * fy * (1 - fx) + d * fy * fx


def apply_degrade(
    depth: np.ndarray,
    door_mask: np.ndarray | None,
    params: DegradeParams,
    rng: np.random.Generator,
) -> np.ndarray:
    """Degraded copy of `depth` [H,W] (0 = missing); `door_mask` marks door pixels."""
    if params == NO_DEGRADE:
        return depth.copy()
    d = depth.astype(np.float64).copy()
    valid = d > 0
    h, w = d.shape
    sigma = params.noise_base + params.noise_quadratic * d**2
    d = np.where(valid, d + rng.normal(size=d.shape) * sigma, 0.0)
    drop = rng.random(d.shape) < params.dropout
    if params.edge_dropout > 0:
        pad = np.pad(depth, 1, mode="edge")
        jump = np.zeros_like(depth, dtype=bool)
        for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
            jump |= np.abs(pad[dy : dy + h, dx : dx + w] - depth) > params.edge_threshold
        drop |= jump & (rng.random(d.shape) < params.edge_dropout)
    if door_mask is not None and params.door_missing > 0:
        field = _smooth_field(rng, h, w, params.blob_cells)
        drop |= door_mask & (field < params.door_missing)
    d[drop] = 0.0
    return np.maximum(d, 0.0).astype(np.float32)
