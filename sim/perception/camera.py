"""Simulated depth camera (TinyRenderer) with OpenCV-convention intrinsics / extrinsics.

The simulated camera produces exactly what a real capture provides (metric z-depth image,
3x3 intrinsics K, 4x4 camera-to-world extrinsics with x right / y down / z forward, and an
object mask), so simulation and real data share `sim.perception.pointcloud.cloud_from_depth`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import pybullet as p


@dataclass(frozen=True)
class CameraConfig:
    width: int = 128
    height: int = 128
    fov_deg: float = 60.0  # vertical field of view
    near: float = 0.05
    far: float = 4.0
    distance: tuple[float, float] = (0.6, 1.1)  # m from the object centre
    azimuth_deg: tuple[float, float] = (-50.0, 50.0)  # about z, relative to the front normal
    elevation_deg: tuple[float, float] = (10.0, 45.0)
    target_jitter: float = 0.03  # m, look-at point noise
    # Nearest the eye may come to the object's surface (its door as it stands included). A
    # depth camera reads nothing nearer than its minimum range (about 0.28 m for a RealSense
    # D435 at full resolution), and `distance` is from the closed object's centre, so a
    # door swung towards the camera could otherwise put it centimetres from the panel. A
    # viewpoint that comes nearer backs off along its ray; 0 turns the rule off.
    min_standoff: float = 0.3


@dataclass(frozen=True)
class Viewpoint:
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    width: int = 128
    height: int = 128
    fov_deg: float = 60.0
    near: float = 0.05
    far: float = 4.0

    def to_dict(self) -> dict[str, object]:
        return asdict(self)

    @property
    def intrinsics(self) -> np.ndarray:
        """3x3 K (pixel centres at integer coordinates, OpenCV convention)."""
        fy = (self.height / 2) / math.tan(math.radians(self.fov_deg) / 2)
        fx = fy  # square pixels; pybullet's aspect = width / height
        return np.array(
            [[fx, 0, self.width / 2 - 0.5], [0, fy, self.height / 2 - 0.5], [0, 0, 1.0]]
        )

    @property
    def extrinsics(self) -> np.ndarray:
        """4x4 camera-to-world transform, camera axes x right, y down, z forward."""
        eye, tgt = np.asarray(self.eye), np.asarray(self.target)
        f = tgt - eye
        f /= np.linalg.norm(f)
        up = np.array([0.0, 0.0, 1.0])
        if abs(f @ up) > 0.99:
            up = np.array([0.0, 1.0, 0.0])
        r = np.cross(f, up)
        r /= np.linalg.norm(r)
        d = np.cross(f, r)
        t = np.eye(4)
        t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = r, d, f, eye
        return t


def standoff_backoff(
    eye: np.ndarray, ray: np.ndarray, surface: np.ndarray, standoff: float
) -> float:
    """How far the eye must move along the unit `ray` (pointing away from what it looks at)
    for every `surface` point [M, 3] to be at least `standoff` from it: the largest root of
    |w - s ray| = standoff over the points whose distance to the ray is under `standoff`."""
    if standoff <= 0 or len(surface) == 0:
        return 0.0
    w = np.asarray(surface, dtype=np.float64) - eye
    along = w @ ray
    perp2 = np.einsum("ij,ij->i", w, w) - along**2
    near = perp2 < standoff**2
    if not near.any():
        return 0.0
    need = along[near] + np.sqrt(standoff**2 - perp2[near])
    return float(max(need.max(), 0.0))


def sample_viewpoint(
    rng: np.random.Generator,
    center: np.ndarray,
    front_dir: np.ndarray,
    config: CameraConfig | None = None,
    surface: np.ndarray | None = None,
) -> Viewpoint:
    """A random viewpoint in front of an object (`front_dir`: its outward front normal).

    surface: world points [M, 3] on the object as the camera will see it; the eye then keeps
    `config.min_standoff` from all of them (backing off along its ray, drawing nothing more,
    so every other viewpoint is the one drawn without it)."""
    cfg = config or CameraConfig()
    fd = np.asarray(front_dir, dtype=np.float64).copy()
    fd[2] = 0.0
    fd /= max(np.linalg.norm(fd), 1e-9)
    base_az = math.atan2(fd[1], fd[0])
    az = base_az + math.radians(rng.uniform(*cfg.azimuth_deg))
    el = math.radians(rng.uniform(*cfg.elevation_deg))
    dist = rng.uniform(*cfg.distance)
    target = np.asarray(center, dtype=np.float64) + rng.uniform(-1, 1, 3) * cfg.target_jitter
    ray = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    eye = target + dist * ray
    if surface is not None:
        eye = eye + standoff_backoff(eye, ray, surface, cfg.min_standoff) * ray
    return Viewpoint(
        eye=tuple(float(v) for v in eye),  # type: ignore[arg-type]
        target=tuple(float(v) for v in target),  # type: ignore[arg-type]
        width=cfg.width,
        height=cfg.height,
        fov_deg=cfg.fov_deg,
        near=cfg.near,
        far=cfg.far,
    )


@dataclass
class CameraImage:
    depth: np.ndarray  # [H, W] float32 metres (z-depth), 0 where nothing was hit
    body: np.ndarray  # [H, W] int32 body uid, -1 background
    link: np.ndarray  # [H, W] int32 link index (-1 base)
    rgb: np.ndarray | None  # [H, W, 3] uint8
    viewpoint: Viewpoint


def render(client, vp: Viewpoint, rgb: bool = False) -> CameraImage:  # type: ignore[no-untyped-def]
    """Render depth + segmentation (and optionally colour) from `vp`."""
    view = client.computeViewMatrix(vp.eye, vp.target, [0, 0, 1])
    proj = client.computeProjectionMatrixFOV(vp.fov_deg, vp.width / vp.height, vp.near, vp.far)
    _, _, col, dep, seg = client.getCameraImage(
        vp.width,
        vp.height,
        view,
        proj,
        renderer=p.ER_TINY_RENDERER,
        flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
        shadow=0,
    )
    dep = np.asarray(dep, dtype=np.float64).reshape(vp.height, vp.width)
    seg = np.asarray(seg, dtype=np.int64).reshape(vp.height, vp.width)
    z = vp.far * vp.near / (vp.far - (vp.far - vp.near) * dep)
    hit = seg >= 0
    z = np.where(hit, z, 0.0).astype(np.float32)
    body = np.where(hit, seg & ((1 << 24) - 1), -1).astype(np.int32)
    link = np.where(hit, (seg >> 24) - 1, -1).astype(np.int32)
    img = np.asarray(col, dtype=np.uint8).reshape(vp.height, vp.width, 4)[..., :3] if rgb else None
    return CameraImage(depth=z, body=body, link=link, rgb=img, viewpoint=vp)
