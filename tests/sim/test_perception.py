"""Simulated perception: clouds on the object, world frame, degradations, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from sim.objects.assets import get_assets
from sim.perception.degrade import DegradeConfig, apply_degrade, sample_degrade
from sim.perception.observe import full_cloud, observe, observe_full
from sim.scene import sample_object_pose
from sim.world import get_world


@pytest.fixture(scope="module")
def asset_pose():  # type: ignore[no-untyped-def]
    a = get_assets("train", 3)[2]
    return a, sample_object_pose(get_world().load(a), np.random.default_rng(11))


@pytest.mark.parametrize("angle", [0.0, 0.6, 1.5])
def test_clean_cloud_lies_on_surface(asset_pose, surface, nearest, angle: float) -> None:  # type: ignore[no-untyped-def]
    a, pose = asset_pose
    pc = observe(a, pose, angle, viewpoint=3, n_points=1024, degrade=False)
    assert pc.shape == (1024, 3) and pc.dtype == np.float32
    d = nearest(pc, surface(a, pose, angle))
    assert np.quantile(d, 0.95) < 0.008 and np.median(d) < 0.004


def test_degraded_cloud_close_to_surface(asset_pose, surface, nearest) -> None:  # type: ignore[no-untyped-def]
    a, pose = asset_pose
    pc = observe(a, pose, 0.8, viewpoint=4, n_points=2048, degrade=True, seed=2)
    assert pc.shape == (2048, 3)
    d = nearest(pc, surface(a, pose, 0.8), cell=0.03)
    assert np.quantile(d, 0.9) < 0.015


def test_full_cloud_on_surface_and_moves_with_door(asset_pose, surface, nearest) -> None:  # type: ignore[no-untyped-def]
    a, pose = asset_pose
    f0 = full_cloud(a, pose, 0.0, 1024, seed=0)
    f1 = full_cloud(a, pose, 1.2, 1024, seed=0)
    assert f0.shape == (1024, 3)
    assert nearest(f1, surface(a, pose, 1.2)).max() < 0.01
    assert np.abs(f0 - f1).max() > 0.1  # same samples, door points moved


def test_observe_is_deterministic_and_world_frame(asset_pose) -> None:  # type: ignore[no-untyped-def]
    a, pose = asset_pose
    p1 = observe(a, pose, 0.5, viewpoint=7, seed=1)
    p2 = observe(a, pose, 0.5, viewpoint=7, seed=1)
    np.testing.assert_array_equal(p1, p2)
    # moving the object moves the cloud by the same offset (world frame)
    moved = pose.copy()
    moved[:3] += [0.05, -0.03, 0.0]
    obs = observe_full(a, moved, 0.5, viewpoint=7, seed=1)
    assert np.linalg.norm(obs.points.mean(0) - p1.mean(0) - [0.05, -0.03, 0.0]) < 0.03
    # the viewpoint is in front of the object
    world = get_world()
    la = world.activate(a, pose, 0.5)
    centre, front = world.center_and_front(la)
    assert (np.asarray(obs.viewpoint.eye) - centre) @ front > 0.3


def test_n_points_configurable(asset_pose) -> None:  # type: ignore[no-untyped-def]
    a, pose = asset_pose
    assert observe(a, pose, 0.5, n_points=256).shape == (256, 3)
    with pytest.raises(ValueError, match="n_points"):
        observe(a, pose, 0.5, n_points=0)
    with pytest.raises(ValueError, match="object_pose"):
        observe(a, np.zeros(5), 0.5)
    with pytest.raises(ValueError, match="angle"):
        observe(a, pose, float("nan"))


def test_degradations_drop_door_returns() -> None:
    rng = np.random.default_rng(0)
    depth = np.full((64, 64), 1.0, dtype=np.float32)
    door = np.zeros((64, 64), dtype=bool)
    door[:, 32:] = True
    cfg = DegradeConfig(door_glass_prob=1.0, door_missing=(0.6, 0.6), dropout=(0.0, 0.0))
    params = sample_degrade(rng, cfg)
    out = apply_degrade(depth, door, params, rng)
    lost_door = (out[door] == 0).mean()
    lost_rest = (out[~door] == 0).mean()
    assert lost_door > 0.2 and lost_rest < 0.05
    valid = out[~door] > 0
    assert 0 < np.std(out[~door][valid] - 1.0) < 0.01  # range noise, mm-scale
    assert sample_degrade(rng, DegradeConfig(enabled=False)).noise_base == 0.0


def test_cloud_clearance_and_the_start_rule() -> None:
    from sim.perception.clearance import cloud_clearance, pick_by_clearance, start_clearance_m
    from sim.robot.gripper import TIP_RADIUS

    rng = np.random.default_rng(0)
    cloud = rng.normal(size=(300, 3)).astype(np.float32)
    pts = rng.normal(size=(7, 3))
    want = np.array([np.linalg.norm(cloud - p, axis=1).min() for p in pts])
    np.testing.assert_allclose(cloud_clearance(pts, cloud), want, rtol=1e-6)
    assert start_clearance_m() > TIP_RADIUS  # the tool plus a sensor-noise margin
    with pytest.raises(ValueError, match="empty"):
        cloud_clearance(pts, np.zeros((0, 3)))
    c = start_clearance_m()
    assert pick_by_clearance(np.array([0.0, c, 2 * c])) == 1
    assert pick_by_clearance(np.array([0.0, c, 2 * c]), np.array([9.0, 0.0, 1.0])) == 2
    assert pick_by_clearance(np.array([0.1 * c, 0.5 * c, 0.2 * c]), np.array([3, 2, 1.0])) == 1


def test_the_start_rule_prefers_starts_off_the_decoded_surface() -> None:
    from sim.perception.clearance import (
        SURFACE_START_CLEARANCE_M,
        pick_by_clearance,
        start_clearance_m,
    )

    c, s = start_clearance_m(), SURFACE_START_CLEARANCE_M
    clear = np.array([0.0, 2 * c, 2 * c, 2 * c])
    score = np.array([9.0, 3.0, 2.0, 1.0])
    assert pick_by_clearance(clear, score) == 1
    # the best clear start sits inside the decoded surface: the next best that keeps off it
    assert pick_by_clearance(clear, score, np.array([1.0, 0.5 * s, 2 * s, 2 * s])) == 2
    assert pick_by_clearance(clear, None, np.array([1.0, 0.5 * s, 0.9 * s, 2 * s])) == 3
    # it only narrows the choice: with no clear start off the surface, the cloud's rule alone
    assert pick_by_clearance(clear, score, np.array([9.0, 0.1 * s, 0.2 * s, 0.3 * s])) == 1
    # and a start the observed cloud rules out stays out, however far from the surface
    assert (
        pick_by_clearance(np.array([0.0, 2 * c]), np.array([9.0, 1.0]), np.array([9.0, 0.0])) == 1
    )


def test_standoff_backoff_solves_for_the_distance() -> None:
    from sim.perception.camera import standoff_backoff

    eye, ray = np.zeros(3), np.array([1.0, 0.0, 0.0])
    on_axis = np.array([[-0.1, 0.0, 0.0]])  # 0.1 m in front of the eye, on its ray
    s = standoff_backoff(eye, ray, on_axis, 0.3)
    assert s == pytest.approx(0.2)
    assert np.linalg.norm(on_axis[0] - (eye + s * ray)) == pytest.approx(0.3)
    off_axis = np.array([[-0.1, 0.2, 0.0]])  # 0.224 m away, 0.2 m from the ray
    s = standoff_backoff(eye, ray, off_axis, 0.3)
    assert np.linalg.norm(off_axis[0] - (eye + s * ray)) == pytest.approx(0.3)
    assert standoff_backoff(eye, ray, np.array([[-0.1, 0.4, 0.0]]), 0.3) == 0.0  # far enough
    assert standoff_backoff(eye, ray, on_axis, 0.0) == 0.0  # rule off


def test_viewpoints_keep_their_standoff_from_an_open_door() -> None:
    from sim.perception.camera import CameraConfig
    from sim.perception.observe import viewpoint_for

    a = get_assets("train", 3)[0]
    world = get_world()
    la = world.load(a)
    pose = sample_object_pose(la, np.random.default_rng(3))
    la = world.activate(a, pose, 1.3)  # wide open: the door swings towards the camera
    surface = world.surface_points(la)
    moved = 0
    for seed in range(60):
        free = viewpoint_for(world, la, seed, CameraConfig(min_standoff=0.0))
        vp = viewpoint_for(world, la, seed)
        d = np.linalg.norm(surface - np.asarray(vp.eye), axis=1).min()
        assert d > 0.3 - 1e-6
        assert vp.target == free.target  # same draw, only moved back along its ray
        if vp.eye != free.eye:
            moved += 1
            ray_free = np.asarray(free.eye) - free.target
            ray = np.asarray(vp.eye) - vp.target
            assert np.linalg.norm(ray) > np.linalg.norm(ray_free)
            np.testing.assert_allclose(
                ray / np.linalg.norm(ray), ray_free / np.linalg.norm(ray_free)
            )
        else:
            assert np.linalg.norm(surface - np.asarray(free.eye), axis=1).min() >= 0.3
    assert moved > 0  # the door does come within the standoff of some draws


def test_the_ranking_a_planner_falls_back_on() -> None:
    """rank_by_clearance: every candidate once, its first the pick; the clear ones by score,
    those off the decoded surface before those near it, then the rest by clearance."""
    from sim.perception.clearance import (
        SURFACE_START_CLEARANCE_M,
        pick_by_clearance,
        rank_by_clearance,
        start_clearance_m,
    )

    c, s = start_clearance_m(), SURFACE_START_CLEARANCE_M
    clear = np.array([0.0, 2 * c, 2 * c, 0.5 * c, 2 * c])
    score = np.array([9.0, 1.0, 3.0, 8.0, 2.0])
    assert rank_by_clearance(clear, score).tolist() == [2, 4, 1, 3, 0]
    assert rank_by_clearance(clear).tolist() == [1, 2, 4, 3, 0]  # seed order when unscored
    surf = np.array([9.0, 2 * s, 0.5 * s, 9.0, 2 * s])
    assert rank_by_clearance(clear, score, surf).tolist() == [4, 1, 2, 3, 0]
    rng = np.random.default_rng(3)
    for _ in range(50):
        cl, sc, sf = rng.uniform(0, 2 * c, 6), rng.normal(size=6), rng.uniform(0, 2 * s, 6)
        r = rank_by_clearance(cl, sc, sf)
        assert sorted(r.tolist()) == list(range(6))
        # the pick, written out: the best score among the clear starts off the surface (else
        # among the clear ones), else the most clearance
        ok = cl >= c
        if (ok & (sf >= s)).any():
            ok = ok & (sf >= s)
        want = int(np.where(ok, sc, -np.inf).argmax()) if ok.any() else int(cl.argmax())
        assert r[0] == want == pick_by_clearance(cl, sc, sf)
