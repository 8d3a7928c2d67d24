"""Door-state classes and collision labels against true geometry."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sim.dataset.labels import (
    box_intersects,
    cavity_box,
    class_matrix,
    door_classes,
    sample_obstacle_around_object,
    sample_obstacle_in_cavity,
    sample_obstacle_near_door,
)
from sim.objects.assets import get_assets
from sim.objects.urdf_asset import load_urdf_asset
from sim.scene import TABLE_TOP_Z, sample_object_pose
from sim.world import get_world


def test_door_classes_thresholds() -> None:
    c = door_classes(np.array([0.1, 0.3, 1.19, 1.25, 1.45]))
    assert c["fully_closed"].tolist() == [True, False, False, False, False]
    assert c["half_closed"].tolist() == [True, True, True, False, False]
    assert c["half_open"].tolist() == [False, False, False, True, True]
    assert c["fully_open"].tolist() == [False, False, False, False, True]
    assert class_matrix(np.array([0.0, 1.5])).tolist() == [[1, 0, 1, 0], [0, 1, 0, 1]]


def test_box_at_door_edge_depends_on_angle() -> None:
    a = get_assets("train", 1)[0]
    world = get_world()
    la = world.load(a)
    pose = sample_object_pose(la, np.random.default_rng(0))
    world.activate(a, pose, 1.2)
    origin, basis = world.door_basis(la)
    length = float(np.quantile(la.door_rvh[:, 0], 0.99))
    h_mid = float(la.door_rvh[:, 2].mean())
    edge = origin + basis @ np.array([0.8 * length, 0.0, h_mid])  # on the open door
    size = np.array([0.04, 0.04, 0.04])
    assert box_intersects(world, la, edge, 0.0, size)
    world.set_angle(la, 0.0)
    assert not box_intersects(world, la, edge, 0.0, size)  # door closed: clear
    far = origin + np.array([3.0, 3.0, 0.0])
    assert not box_intersects(world, la, far, 0.3, size)
    centre, _ = world.center_and_front(la)
    assert box_intersects(
        world, la, centre + np.array([0, 0, 0.1]), 0.0, np.array([0.6, 0.6, 0.05])
    )


def test_labels_agree_with_sampled_geometry() -> None:
    """A label is 1 exactly when the true surface enters the box (up to sampling margin)."""
    world = get_world()
    rng = np.random.default_rng(3)
    labels = []
    for i in range(60):
        a = get_assets("train")[i % 6]
        la = world.load(a)
        pose = sample_object_pose(la, rng)
        angle = float(rng.uniform(0, 1.57))
        world.activate(a, pose, angle)
        centre, yaw, size = sample_obstacle_near_door(world, la, rng, TABLE_TOP_Z)
        lab = box_intersects(world, la, centre, yaw, size)
        labels.append(lab)
        pts = world.full_cloud(la, 16384, np.random.default_rng(0))
        c, s = np.cos(yaw), np.sin(yaw)
        local = (pts - centre) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        inside_shrunk = np.all(np.abs(local) < size / 2 - 0.004, axis=1).any()
        outside_grown = not np.all(np.abs(local) < size / 2 + 0.02, axis=1).any()
        if inside_shrunk:
            assert lab, i
        if outside_grown:
            assert not lab, i
    assert 0.25 < np.mean(labels) < 0.75


def _base(world, la):  # type: ignore[no-untyped-def]
    t = world.base_frame(la)
    return t[:3, :3], t[:3, 3], math.atan2(t[1, 0], t[0, 0])


def test_cavity_box_is_the_free_interior() -> None:
    """The cavity box (from the generator's parameters) is free at every door angle, and a
    box 1 cm larger hits the walls; with and without control panel, hinged either side."""
    world = get_world()
    rng = np.random.default_rng(1)
    seen = set()
    for a in get_assets("train")[:12]:
        la = world.load(a)
        seen.add((a.params["hinge"], a.params["panel_width"] > 0))
        lo, hi = cavity_box(la)  # type: ignore[misc]
        assert np.all(hi - lo > 0.1)
        pose = sample_object_pose(la, rng)
        for angle in (0.0, 0.7, 1.55):
            world.activate(a, pose, angle)
            rot, origin, yaw = _base(world, la)
            centre = origin + rot @ ((lo + hi) / 2)
            assert not box_intersects(world, la, centre, yaw, hi - lo - 0.004), (a.asset_id, angle)
            assert box_intersects(world, la, centre, yaw, hi - lo + 0.01), (a.asset_id, angle)
    assert len(seen) == 4


def test_cavity_box_needs_generator_parameters(cabinet_urdf: Path) -> None:
    world = get_world()
    la = world.load(load_urdf_asset(str(cabinet_urdf)))
    assert cavity_box(la) is None
    with pytest.raises(ValueError, match="no known cavity"):
        sample_obstacle_in_cavity(world, la, np.random.default_rng(0))


def test_a_box_through_the_front_hits_the_closed_door_only() -> None:
    a = get_assets("train", 1)[0]
    world = get_world()
    la = world.load(a)
    lo, hi = cavity_box(la)  # type: ignore[misc]
    pose = sample_object_pose(la, np.random.default_rng(0))
    size = np.array([0.08, 0.06, 0.06])
    local = np.array([hi[0] - 0.01, (lo[1] + hi[1]) / 2, lo[2] + 0.001 + size[2] / 2])
    hits = []
    for angle in (0.0, 1.4):
        world.activate(a, pose, angle)
        rot, origin, yaw = _base(world, la)
        hits.append(box_intersects(world, la, origin + rot @ local, yaw, size))
    assert hits == [True, False]


@pytest.mark.parametrize("kind", ["around", "cavity"])
def test_new_kinds_agree_with_sampled_geometry(kind: str) -> None:
    """As for the door-sweep boxes: a label is 1 when the true surface enters the box and 0
    when it stays clear of a grown box; boxes lie where their kind says."""
    world = get_world()
    rng = np.random.default_rng(5)
    labels = []
    for i in range(60):
        a = get_assets("train")[i % 6]
        la = world.load(a)
        pose = sample_object_pose(la, rng)
        angle = float(rng.uniform(0, 1.57) if i % 2 else rng.uniform(0, 0.5))
        world.activate(a, pose, angle)
        pts = world.full_cloud(la, 16384, np.random.default_rng(0))
        if kind == "around":
            centre, yaw, size = sample_obstacle_around_object(world, la, rng, TABLE_TOP_Z)
            assert np.all((size >= 0.04) & (size <= 0.3))
            assert TABLE_TOP_Z <= centre[2] <= pts[:, 2].max() + 0.3 + 1e-9
        else:
            centre, yaw, size = sample_obstacle_in_cavity(world, la, rng)
            assert np.all(size <= 0.12 + 1e-9)
            lo, hi = cavity_box(la)  # type: ignore[misc]
            rot, origin, _ = _base(world, la)
            c_local = rot.T @ (centre - origin)
            assert (
                lo[2] - 0.011 <= c_local[2] - size[2] / 2
                and c_local[2] + size[2] / 2 <= hi[2] + 0.011
            )
            assert lo[0] - 0.011 <= c_local[0] <= hi[0] + 0.12
        lab = box_intersects(world, la, centre, yaw, size)
        labels.append(lab)
        c, s = np.cos(yaw), np.sin(yaw)
        local = (pts - centre) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        if np.all(np.abs(local) < size / 2 - 0.004, axis=1).any():
            assert lab, i
        if not np.all(np.abs(local) < size / 2 + 0.02, axis=1).any():
            assert not lab, i
    assert 0.1 < np.mean(labels) < 0.8
