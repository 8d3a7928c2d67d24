"""The scene generator is mirror-symmetric about the plane x = MICROWAVE_XY[0].

The learned models read each observation a second time through that reflection
(services/models/mirror.py); that is only sound if the reflected cloud is itself a cloud the
generator produces: of the same microwave hinged on the other side, at the reflected pose,
seen from the reflected camera, with the door at the same angle.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim.objects.assets import asset_from_params
from sim.objects.microwave import generate_urdf, sample_params
from sim.perception.camera import CameraConfig, Viewpoint
from sim.perception.observe import observe
from sim.scene import MICROWAVE_XY, POS_JITTER, YAW_JITTER, nominal_yaw, yaw_quat
from sim.world import get_world

PLANE_X = MICROWAVE_XY[0]


def _reflect(p: np.ndarray) -> np.ndarray:
    out = np.array(p, dtype=np.float64, copy=True)
    out[..., 0] = 2 * PLANE_X - out[..., 0]
    return out


def _asset(params, name: str, tmp_path):
    path = tmp_path / f"{name}.urdf"
    path.write_text(generate_urdf(params, name=name))
    return asset_from_params(params, name, str(path))


def _chamfer(a: np.ndarray, b: np.ndarray) -> float:
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    return float(0.5 * (d.min(1).mean() + d.min(0).mean()))


def test_the_jitter_and_views_are_symmetric() -> None:
    # poses: x within PLANE_X +- POS_JITTER, yaw within the facing yaw +- YAW_JITTER;
    # views: an azimuth range symmetric about the front normal
    assert POS_JITTER > 0 and YAW_JITTER > 0
    lo, hi = CameraConfig().azimuth_deg
    assert lo == -hi


@pytest.mark.parametrize("seed,angle", [(3, 0.0), (11, 0.6), (42, 1.3)])
def test_a_reflected_scene_renders_the_reflected_cloud(seed: int, angle: float, tmp_path) -> None:
    params = sample_params(seed)
    other = "right" if params.hinge == "left" else "left"
    a = _asset(params, f"sym_a_{seed}", tmp_path)
    b = _asset(dataclasses.replace(params, hinge=other), f"sym_b_{seed}", tmp_path)
    world = get_world()
    la, lb = world.load(a), world.load(b)
    rng = np.random.default_rng(seed)
    dx, dy, dyaw = rng.uniform(-1, 1, 3) * (POS_JITTER, POS_JITTER, YAW_JITTER)
    z = 0.8  # any height: the reflection keeps it
    pose_a = np.r_[PLANE_X + dx, MICROWAVE_XY[1] + dy, z, yaw_quat(nominal_yaw(la) + dyaw)]
    pose_b = np.r_[PLANE_X - dx, MICROWAVE_XY[1] + dy, z, yaw_quat(nominal_yaw(lb) - dyaw)]
    eye = np.array([PLANE_X + 0.35, MICROWAVE_XY[1] - 0.9, 1.3])
    target = np.array([PLANE_X + dx, MICROWAVE_XY[1] + dy, 0.95])
    va = Viewpoint(eye=tuple(eye), target=tuple(target))  # type: ignore[arg-type]
    vb = Viewpoint(eye=tuple(_reflect(eye)), target=tuple(_reflect(target)))  # type: ignore[arg-type]
    n = 4096  # every visible pixel, about: the comparison is not blurred by subsampling
    ca = observe(a, pose_a, angle, va, n_points=n, degrade=False)
    cb = observe(b, pose_b, angle, vb, n_points=n, degrade=False)
    same = _chamfer(ca, _reflect(cb))
    # a real difference for scale: the reflected scene with the door 0.2 rad elsewhere
    moved = observe(b, pose_b, angle + 0.2 if angle < 1.0 else angle - 0.2, vb, n, False)
    # equal up to the pixel grid (~3 mm here; resampling one scene alone gives 0-3 mm)
    assert same < 0.005, same
    assert _chamfer(ca, _reflect(moved)) > 2 * same
    # and the reflection is not the scene itself: the two objects stand at x = c -+ dx
    assert not math.isclose(float(ca[:, 0].mean()), float(cb[:, 0].mean()), abs_tol=1e-3)
