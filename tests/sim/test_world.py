"""World: a bounded number of asset bodies stays in the client, evicted ones come back intact."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from sim.objects.assets import get_assets  # noqa: E402
from sim.world import World  # noqa: E402


def test_bodies_stay_bounded_and_evicted_assets_reload() -> None:
    w = World(max_resident=3)
    assets = get_assets("train", 5)
    pose = np.array([0.7, 0.0, 0.0, 0, 0, 0, 1.0])
    first = w.activate(assets[0], pose, 0.4)
    angle0 = w.get_angle(first)
    n_fixed = w.client.getNumBodies()  # the first asset plus anything the world itself made
    for a in assets[1:]:
        w.activate(a, pose, 0.2)
    # each step simulates every body in the client, so evicted assets must really be gone
    assert len(w.resident) == 3 and w.client.getNumBodies() == n_fixed + 2
    assert first.body == -1
    again = w.activate(assets[0], pose, 0.4)
    assert again is first and first.body >= 0
    assert abs(w.get_angle(again) - angle0) < 1e-6
    # the door model is cached, not recomputed, and the reloaded body has the same links
    assert w.client.getNumJoints(first.body) > first.door_index


def test_full_cloud_reuses_a_given_surface_and_refuses_it_with_door_only() -> None:
    w = World(max_resident=2)
    la = w.activate(get_assets("train", 1)[0], np.array([0.7, 0.0, 0.0, 0, 0, 0, 1.0]), 0.6)
    surface = w.surface_points(la)
    a = w.full_cloud(la, 256, np.random.default_rng(0))
    b = w.full_cloud(la, 256, np.random.default_rng(0), surface=surface)
    np.testing.assert_array_equal(a, b)  # the same draw from the same points
    door = w.full_cloud(la, 256, np.random.default_rng(0), door_only=True)
    assert len(door) == 256
    with pytest.raises(ValueError, match="door_only"):
        w.full_cloud(la, 256, np.random.default_rng(0), door_only=True, surface=surface)
