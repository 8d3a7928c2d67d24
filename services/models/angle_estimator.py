"""DoorAngleEstimator: partial point cloud -> door angle (rad), a perception model beside z.

The encoder's angle head reads the door angle from z, and z is a compromise between
reconstruction, the hinge frame and the angle: on Table I's held-out target clouds its reading
is off by 0.052 rad on average (seed 0), which is the whole Table I budget. Retraining the
encoder for the angle would change z and with it every model downstream. This is a copy of the
encoder (same backbone, initialised from its weights) fine-tuned on the angle alone, used
where an accurate reading is what matters: the angle a target cloud asks for (which candidate
to execute) and a closed loop's "at target" test. It never changes z.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from services.models.encoder import EncoderConfig, PointNet2Encoder
from services.models.mirror import reflect_x


@dataclass
class AngleEstimatorConfig(EncoderConfig):
    """The encoder backbone's fields (copied from the encoder it starts from); the angle head
    is the output, so it is always on, and the door-frame head is not needed. Defaults: the
    shipped estimator (checkpoints/microwave/angle_estimator)."""

    aux_angle: bool = True
    aux_frame: bool = False
    test_subsets: int = 8
    # knots of the monotone raw-reading -> angle map (0: raw readings, no calibration)
    calibration_knots: int = 40
    # inference: also read the cloud reflected through the plane x = mirror_plane_x (the same
    # angle, services/models/mirror.py) and average the two readings (each over test_subsets)
    test_mirror: bool = True

    # what a missing field of a config.json without config_format (format 1) means: the
    # defaults these fields had before they were made the shipped model's (checkpoint.py)
    FORMAT1_DEFAULTS: ClassVar[dict[str, Any]] = {
        **EncoderConfig.FORMAT1_DEFAULTS,
        "aux_frame": False,
        "calibration_knots": 0,
        "test_mirror": False,
    }


def fit_calibration(raw: np.ndarray, true: np.ndarray, knots: int) -> tuple[np.ndarray, ...]:
    """Knots (raw, angle) [knots] of a monotone piecewise-linear map: per quantile bin of the
    raw readings, their median and the median true angle (medians, because the tables score
    absolute errors), made non-decreasing; raw knots strictly increasing."""
    raw, true = np.asarray(raw, np.float64).ravel(), np.asarray(true, np.float64).ravel()
    if raw.shape != true.shape or len(raw) < 2 * knots or knots < 2:
        raise ValueError(
            f"calibration needs >= {2 * max(knots, 2)} (raw, true) pairs of one shape and "
            f">= 2 knots, got {raw.shape} / {true.shape} and {knots}"
        )
    if not (np.isfinite(raw).all() and np.isfinite(true).all()):
        raise ValueError("calibration readings and angles must be finite")
    order = np.argsort(raw, kind="stable")
    bins = np.array_split(order, knots)
    kr = np.array([np.median(raw[b]) for b in bins])
    kt = np.maximum.accumulate(np.array([np.median(true[b]) for b in bins]))
    kr = kr + 1e-6 * np.arange(knots)  # equal medians (a point mass) stay ordered
    return kr.astype(np.float32), kt.astype(np.float32)


def interp(x: Tensor, xp: Tensor, fp: Tensor) -> Tensor:
    """np.interp in torch: piecewise linear through (xp, fp), constant beyond the ends."""
    i = torch.searchsorted(xp, x.contiguous()).clamp(1, len(xp) - 1)
    x0, x1, f0, f1 = xp[i - 1], xp[i], fp[i - 1], fp[i]
    w = ((x - x0) / (x1 - x0).clamp_min(1e-12)).clamp(0.0, 1.0)
    return f0 + w * (f1 - f0)


class DoorAngleEstimator(PointNet2Encoder):
    config_class = AngleEstimatorConfig
    kind = "angle_estimator"

    def __init__(self, cfg: AngleEstimatorConfig | None = None) -> None:
        cfg = dataclasses.replace(cfg or AngleEstimatorConfig(), aux_angle=True, aux_frame=False)
        if cfg.test_mirror and cfg.mirror_plane_x is None:
            raise ValueError("test_mirror needs mirror_plane_x: the plane the scenes mirror about")
        super().__init__(cfg)
        if cfg.calibration_knots:
            k = cfg.calibration_knots
            # identity until fitted: raw readings pass through unchanged
            self.register_buffer("calib_raw", torch.linspace(0.0, 1.6, k))
            self.register_buffer("calib_angle", torch.linspace(0.0, 1.6, k))

    def forward(self, points: Tensor, resample: bool = True) -> Tensor:  # type: ignore[override]
        """World-frame partial clouds [B, N, 3] -> door angles [B] (rad)."""
        assert self.angle_head is not None
        angle = self.angle_head(super().forward(points, resample)).squeeze(-1)
        if self.cfg.test_mirror and not self.training:
            mirrored = reflect_x(points, self.cfg.mirror_plane_x)  # type: ignore[arg-type]
            angle = 0.5 * (angle + self.angle_head(super().forward(mirrored, resample)).squeeze(-1))
        return angle

    @classmethod
    def from_encoder(
        cls, enc: PointNet2Encoder, test_subsets: int | None = None, test_mirror: bool = False
    ) -> DoorAngleEstimator:
        """An estimator that starts as `enc` and its angle head: before fine-tuning it reads
        exactly what the encoder's head reads (with the encoder's test_subsets unless
        `test_subsets` is given; `test_mirror`: see AngleEstimatorConfig. Both are inference
        options, the weights do not depend on them)."""
        if enc.angle_head is None:
            raise ValueError("the encoder has no angle head to start from (aux_angle=False)")
        fields = {f.name for f in dataclasses.fields(AngleEstimatorConfig)}
        # uncalibrated: it reads exactly what the encoder's head reads until calibrated
        cfg = AngleEstimatorConfig(
            **{k: v for k, v in dataclasses.asdict(enc.cfg).items() if k in fields},
            calibration_knots=0,
        )
        if test_subsets is not None:
            if test_subsets < 1:
                raise ValueError(f"test_subsets must be >= 1, got {test_subsets}")
            cfg = dataclasses.replace(cfg, test_subsets=test_subsets)
        est = cls(dataclasses.replace(cfg, test_mirror=test_mirror))
        state = {k: v for k, v in enc.state_dict().items() if not k.startswith("frame_head.")}
        est.load_state_dict(state, strict=True)
        return est.to(next(enc.parameters()).device)

    @torch.no_grad()
    def read_raw(self, points: Tensor, batch: int = 256) -> Tensor:
        """The network's uncalibrated angles [B] of clouds [B, N, 3], in batches."""
        return torch.cat([self(points[i : i + batch]) for i in range(0, len(points), batch)])

    @torch.no_grad()
    def read(self, points: Tensor, batch: int = 256) -> Tensor:
        """Angles [B] of clouds [B, N, 3]: the raw readings through the calibration (if any)."""
        return self.calibrate(self.read_raw(points, batch))

    def calibrate(self, raw: Tensor) -> Tensor:
        if not self.cfg.calibration_knots:
            return raw
        return interp(raw, self.calib_raw.to(raw), self.calib_angle.to(raw))

    def with_calibration(
        self, raw: np.ndarray, true: np.ndarray, knots: int = 40
    ) -> DoorAngleEstimator:
        """A copy of this estimator (same weights) whose readings go through the monotone map
        fitted on raw readings `raw` of clouds whose true angles are `true`."""
        kr, kt = fit_calibration(raw, true, knots)
        est = type(self)(dataclasses.replace(self.cfg, calibration_knots=knots))
        state = {k: v for k, v in self.state_dict().items() if not k.startswith("calib_")}
        missing, unexpected = est.load_state_dict(state, strict=False)
        assert set(missing) == {"calib_raw", "calib_angle"} and not unexpected, missing
        est.calib_raw.copy_(torch.from_numpy(kr))
        est.calib_angle.copy_(torch.from_numpy(kt))
        return est.to(next(self.parameters()).device).train(self.training)
