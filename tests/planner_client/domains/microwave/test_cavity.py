"""Cavity placements from points alone, checked against the true object."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from planner_client.domains.microwave.cavity import fit_at, sample_stow_poses  # noqa: E402
from sim.dataset.labels import box_intersects  # noqa: E402
from sim.objects.urdf_asset import ArticulatedAsset  # noqa: E402
from sim.scene import TABLE_TOP_Z  # noqa: E402
from sim.tasks import box_inside, closed_bounds, sample_task  # noqa: E402
from sim.world import get_world  # noqa: E402


def _true_surface(seed: int, angle: float):
    task = sample_task("stow-close", seed)
    asset = ArticulatedAsset.from_dict(dict(task.scene.asset))
    pose = np.asarray(task.scene.object_pose)
    world = get_world()
    la = world.activate(asset, pose, angle)
    pts = world.surface_points(la)
    pts = pts[np.random.default_rng(0).choice(len(pts), min(8192, len(pts)), replace=False)]
    return asset, pose, world, la, pts


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_placements_lie_inside_and_clear_of_the_true_object(seed: int) -> None:
    asset, pose, world, la, pts = _true_surface(seed, 1.45)
    size = np.array([0.045, 0.045, 0.08])
    bounds = closed_bounds(asset)
    world.activate(asset, pose, 1.45)
    gen = sample_stow_poses(pts, size, np.random.default_rng(seed), floor_min=TABLE_TOP_Z + 0.004)
    found = [p for p in (next(gen) for _ in range(5)) if p is not None]
    assert len(found) >= 3
    for p in found:
        assert box_inside(pose, bounds, p, size)
        yaw = 2 * np.arctan2(p[5], p[6])
        assert not box_intersects(world, la, p[:3], yaw, size)


def test_nothing_fits_a_box_taller_than_the_cavity_or_beside_the_object() -> None:
    _, pose, _, _, pts = _true_surface(0, 1.45)
    tall = np.array([0.04, 0.04, 0.5])
    gen = sample_stow_poses(pts, tall, np.random.default_rng(0), floor_min=TABLE_TOP_Z + 0.004)
    assert next(gen) is None
    # on the table half a metre to the side there is no floor and no ceiling of the object
    beside = pose[:2] + np.array([0.5, 0.0])
    assert fit_at(pts, beside, 0.0, np.array([0.04, 0.04, 0.05]), TABLE_TOP_Z + 0.004) is None
