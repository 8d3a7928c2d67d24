"""Door-state classes and collision labels against true geometry."""

from __future__ import annotations

import numpy as np

from sim.dataset.labels import box_intersects, class_matrix, door_classes, sample_obstacle_near_door
from sim.objects.assets import get_assets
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
