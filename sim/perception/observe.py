"""Observe an articulated object: partial world-frame point cloud at a given door angle."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.objects.urdf_asset import ArticulatedAsset
from sim.perception.camera import CameraConfig, CameraImage, Viewpoint, render, sample_viewpoint
from sim.perception.degrade import (
    NO_DEGRADE,
    DegradeConfig,
    DegradeParams,
    apply_degrade,
    sample_degrade,
)
from sim.perception.pointcloud import DEFAULT_N_POINTS, cloud_from_depth
from sim.world import LoadedAsset, World, get_world

MIN_VISIBLE_POINTS = 64


@dataclass
class Observation:
    points: np.ndarray  # [N, 3] float32 world frame
    depth: np.ndarray  # [H, W] degraded metric depth actually used
    mask: np.ndarray  # [H, W] bool object mask
    image: CameraImage
    viewpoint: Viewpoint
    degrade: DegradeParams


def viewpoint_for(
    world: World,
    la: LoadedAsset,
    seed_or_vp: Viewpoint | int | None,
    camera: CameraConfig | None = None,
) -> Viewpoint:
    """A Viewpoint as given, or one drawn in front of the object from an integer seed (kept
    `min_standoff` from the object with its door as it stands now)."""
    if isinstance(seed_or_vp, Viewpoint):
        return seed_or_vp
    rng = np.random.default_rng(np.random.SeedSequence([0xCA3, int(seed_or_vp or 0)]))
    center, front = world.center_and_front(la)
    return sample_viewpoint(rng, center, front, camera, surface=world.surface_points(la))


def observe_loaded(
    world: World,
    la: LoadedAsset,
    vp: Viewpoint,
    n_points: int,
    degrade: DegradeParams,
    rng: np.random.Generator,
    rgb: bool = False,
) -> Observation:
    """Render and back-project the already-posed asset `la` (the gripper is parked first)."""
    world.gripper.park()
    img = render(world.client, vp, rgb=rgb)
    mask = img.body == la.body
    door_mask = mask & np.isin(img.link, la.door_links)
    depth = apply_degrade(img.depth, door_mask, degrade, rng)
    if int(((depth > 0) & mask).sum()) < MIN_VISIBLE_POINTS:
        raise ValueError(
            f"object shows fewer than {MIN_VISIBLE_POINTS} valid pixels from viewpoint eye={vp.eye}"
        )
    pts = cloud_from_depth(depth, vp.intrinsics, vp.extrinsics, mask, n_points=n_points, rng=rng)
    return Observation(points=pts, depth=depth, mask=mask, image=img, viewpoint=vp, degrade=degrade)


def observe(
    asset: ArticulatedAsset,
    object_pose: np.ndarray,
    angle: float,
    viewpoint: Viewpoint | int | None = None,
    n_points: int = DEFAULT_N_POINTS,
    degrade: bool | DegradeConfig | DegradeParams = True,
    seed: int = 0,
    camera: CameraConfig | None = None,
) -> np.ndarray:
    """World-frame partial cloud [n_points, 3] float32 of `asset` with its door at `angle`.

    viewpoint: a `Viewpoint`, or an int seed for a random viewpoint in front of the object
        (None = seed 0). degrade: True draws camera degradations like the training data
        (from `seed`), False gives clean depth, or pass a config / concrete parameters.
    """
    return observe_full(
        asset, object_pose, angle, viewpoint, n_points, degrade, seed, camera
    ).points


def observe_full(
    asset: ArticulatedAsset,
    object_pose: np.ndarray,
    angle: float,
    viewpoint: Viewpoint | int | None = None,
    n_points: int = DEFAULT_N_POINTS,
    degrade: bool | DegradeConfig | DegradeParams = True,
    seed: int = 0,
    camera: CameraConfig | None = None,
    rgb: bool = False,
) -> Observation:
    """Like `observe` but returns depth, mask, image and viewpoint too."""
    if not np.isfinite(angle):
        raise ValueError(f"angle must be finite, got {angle}")
    world = get_world()
    la = world.activate(asset, object_pose, angle)
    vp = viewpoint_for(world, la, viewpoint, camera)
    rng = np.random.default_rng(np.random.SeedSequence([0x0B5, int(seed)]))
    if isinstance(degrade, DegradeParams):
        params = degrade
    elif isinstance(degrade, DegradeConfig):
        params = sample_degrade(rng, degrade)
    else:
        params = sample_degrade(rng) if degrade else NO_DEGRADE
    return observe_loaded(world, la, vp, n_points, params, rng, rgb=rgb)


def full_cloud(
    asset: ArticulatedAsset,
    object_pose: np.ndarray,
    angle: float,
    n_points: int = 1024,
    seed: int = 0,
) -> np.ndarray:
    """Complete surface cloud [n_points, 3] (area-weighted over all links) at `angle`."""
    world = get_world()
    la = world.activate(asset, object_pose, angle)
    return world.full_cloud(la, n_points, np.random.default_rng(seed))
