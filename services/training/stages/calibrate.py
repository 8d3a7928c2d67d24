"""Stage `calibrate`: the angle estimator's monotone read-out map, (re)fitted on the training
pushes' final states with the network's weights kept (`angle` fits it too)."""

from __future__ import annotations

from typing import Any

import numpy as np

from services.models.angle_estimator import DoorAngleEstimator
from services.models.checkpoint import CONFIG_NAME
from services.training.config import CalibrationStageConfig
from services.training.context import StageContext
from services.training.data import TrajectoryData
from services.training.loop import pick_device, to_tensor
from services.training.manifest import read_extra


def calibrate_angle_estimator(
    est: DoorAngleEstimator,
    data: TrajectoryData,
    cfg: CalibrationStageConfig,
    val: TrajectoryData | None,
) -> tuple[DoorAngleEstimator, dict]:
    """The estimator with a monotone read-out map fitted on the training pushes' *final*
    states, whose angles are distributed like the targets a push is asked for (a tenth of
    them closed, a sixth at the limit, where the raw read-out shrinks inwards)."""
    dev = next(est.parameters()).device
    raw = est.read_raw(to_tensor(data.clouds[:, -1], dev)).cpu().numpy()
    # at least 5 clouds per knot (a small dataset gets a coarser map, a tiny one none)
    knots = min(cfg.angle_calibration_knots, len(raw) // 5)
    m: dict[str, Any] = {"knots": knots, "fit_clouds": len(raw)}
    if knots < 2:
        m["skipped"] = f"{len(raw)} final states are too few to fit a calibration"
        return est, m
    cal = est.with_calibration(raw, data.angles[:, -1], knots).eval()
    if val is not None:  # final states of held-out pushes: raw against calibrated
        truth = val.angles[:, -1]
        vraw = est.read_raw(to_tensor(val.clouds[:, -1], dev))  # one pass for both figures
        m["val_final_states"] = {
            "n": len(truth),
            "raw_mae_rad": float(np.abs(vraw.cpu().numpy() - truth).mean()),
            "calibrated_mae_rad": float(np.abs(cal.calibrate(vraw).cpu().numpy() - truth).mean()),
        }
    return cal, m


def run(ctx: StageContext, cfg: CalibrationStageConfig) -> dict:
    """Fit (or refit) the calibration of a checkpoint's trained angle estimator, weights kept."""
    data, val = ctx.data, ctx.heldout()
    est_dir = ctx.out / "angle_estimator"
    if not (est_dir / CONFIG_NAME).exists():
        raise FileNotFoundError(f"{est_dir}: no angle estimator to calibrate (`train angle`)")
    est = DoorAngleEstimator.from_pretrained(est_dir, pick_device()).eval()
    # read_raw bypasses an existing map, so a refit starts from the network's own read-out
    cal, cm = calibrate_angle_estimator(est, data, cfg, val)
    m = dict(read_extra(est_dir).get("metrics", {}))
    m["calibration"] = cm
    cal.save_pretrained(est_dir, extra={"metrics": m})
    return cm
