"""Scripted pushes open and close doors on train and held-out assets; execution API."""

from __future__ import annotations

import numpy as np
import pytest

from sim.objects.assets import get_assets
from sim.push.execute import execute_waypoints
from sim.push.scripted import (
    HORIZON,
    PushConfig,
    door_extent,
    handle_extent,
    narrow_open_floor,
    plan_push,
    sample_angles,
)
from sim.robot.gripper import TIP_RADIUS
from sim.scene import sample_object_pose
from sim.world import get_world


def _run(split: str, n: int, seed: int) -> list[tuple[int, float, float, float, bool]]:
    world = get_world()
    rng = np.random.default_rng(seed)
    cfg = PushConfig()
    out = []
    for i, a in enumerate(get_assets(split)[:n]):
        la = world.load(a)
        pose = sample_object_pose(la, rng)
        direction = 1 if i % 2 else -1
        while True:
            d, s, t = sample_angles(rng, cfg, a.theta_max)
            if d == direction:
                break
        world.activate(a, pose, s)
        plan = plan_push(world, la, s, t, rng, cfg)
        assert plan.waypoints.shape == (HORIZON, 3)
        res = execute_waypoints(a, pose, s, plan.waypoints)
        ok = res.stable and abs(res.states[HORIZON - 1] - t) < 0.1 + 0.1 * abs(t - s)
        out.append((d, s, t, float(res.states[HORIZON - 1]), ok))
    return out


@pytest.mark.parametrize(("split", "n"), [("train", 10), ("heldout", 8)])
def test_scripted_push_opens_and_closes(split: str, n: int) -> None:
    out = _run(split, n, seed=5)
    for direction in (1, -1):
        rows = [r for r in out if r[0] == direction]
        assert rows and np.mean([r[4] for r in rows]) >= 0.75, rows
        # the door moved the intended way
        assert all(direction * (r[3] - r[1]) > 0.03 for r in rows if r[4])


def test_full_close_and_full_open() -> None:
    a = get_assets("heldout")[0]
    world = get_world()
    la = world.load(a)
    pose = sample_object_pose(la, np.random.default_rng(0))
    for s, t in ((1.5, 0.0), (0.2, 1.57)):
        world.activate(a, pose, s)
        plan = plan_push(
            world, la, s, t, np.random.default_rng(1), radius_frac=0.85, height_frac=0.5
        )
        res = execute_waypoints(a, pose, s, plan.waypoints)
        assert abs(res.final_angle - t) < 0.1, (s, t, res.states)
        assert plan.direction == (1 if t > s else -1)
        # q_1 is a pre-contact approach: the door has not moved yet at z_2
        assert abs(res.states[1] - s) < 0.02


def _misread_success(cfg: PushConfig, misread: float, n: int = 12) -> float:
    """Success rate of pushes planned for a door angle off by `misread` in the harmful
    direction (closing: the door is more open than planned for; opening: more closed)."""
    world = get_world()
    ok = []
    for i in range(n):
        a = get_assets("heldout")[i % 12]
        la = world.load(a)
        rng = np.random.default_rng(100 + i)
        pose = sample_object_pose(la, rng)
        if i % 2:
            s, t = rng.uniform(0.25, 0.6), rng.uniform(0.9, 1.4)
            planned = s + misread
        else:
            s, t = rng.uniform(0.6, 1.4), rng.uniform(0.0, 0.2)
            planned = s - misread
        world.activate(a, pose, planned)
        plan = plan_push(world, la, planned, t, rng, cfg)
        res = execute_waypoints(a, pose, s, plan.waypoints)
        ok.append(abs(res.final_angle - t) < 0.1 + 0.1 * abs(t - s))
    return float(np.mean(ok))


def test_approach_tolerates_perception_error() -> None:
    # a perceived door 0.1 rad (3-4 cm at the push radius) off must still be pushed: the
    # pre-contact waypoint stays on the right side of the door
    # (door-face pushes; the handle primitive needs the handle located to ~1 cm)
    assert _misread_success(PushConfig(handle_open_p=0.0), 0.1) >= 0.9
    # the margin is what does it: approaching a few mm off the door fails under the same error
    tight = PushConfig(
        standoff_close=(0.005, 0.01), standoff_open_gap_frac=(0.02, 0.05), handle_open_p=0.0
    )
    assert _misread_success(tight, 0.1) <= 0.7


def test_handle_extent_matches_the_generator() -> None:
    world = get_world()
    found = 0
    for a in get_assets("heldout"):
        hd = handle_extent(world.load(a))
        assert (hd is not None) == bool(a.params["handle"]), a.asset_id
        if hd is not None:
            found += 1
            # microwave.door_boxes: 18 mm wide, its centre 35 mm from the free edge
            assert abs((hd.r_hi - hd.r_lo) - 0.018) < 0.004
            assert abs((hd.v_hi - hd.v_face) - a.params["handle_depth"]) < 0.004
    assert found >= 3


def test_handle_push_opens_a_closed_door() -> None:
    world = get_world()
    handled = [a for a in get_assets("heldout") if a.params["handle"]]
    rows = []
    for i, a in enumerate(handled):
        la = world.load(a)
        rng = np.random.default_rng(i)
        pose = sample_object_pose(la, rng)
        t = float(rng.uniform(0.6, 1.5))
        world.activate(a, pose, 0.0)
        plan = plan_push(world, la, 0.0, t, rng)
        assert plan.primitive == "handle" and plan.waypoints.shape == (HORIZON, 3)
        res = execute_waypoints(a, pose, 0.0, plan.waypoints)
        assert not res.start_in_collision
        rows.append(abs(res.final_angle - t) < 0.1 + 0.1 * t)
    assert np.mean(rows) >= 0.9, rows
    # without a handle there is no way in from closed
    plain = next(a for a in get_assets("heldout") if not a.params["handle"])
    la = world.load(plain)
    world.activate(plain, sample_object_pose(la, np.random.default_rng(0)), 0.0)
    with pytest.raises(ValueError, match="no handle"):
        plan_push(world, la, 0.0, 1.0, np.random.default_rng(0))


def test_narrow_gap_openings_fit_the_tool_and_open_the_door() -> None:
    cfg = PushConfig()
    world = get_world()
    plain = [a for a in get_assets("heldout") if not a.params["handle"]]
    rows = []
    for i, a in enumerate(plain):
        la = world.load(a)
        length = door_extent(la)[0]
        floor = narrow_open_floor(cfg, length)
        assert cfg.narrow_open_min <= floor < cfg.open_start_min, (a.asset_id, floor)
        rng = np.random.default_rng(20 + i)
        pose = sample_object_pose(la, rng)
        s = float(rng.uniform(floor, cfg.open_start_min))
        t = float(rng.uniform(0.5, 1.4))
        world.activate(a, pose, s)
        plan = plan_push(world, la, s, t, rng, cfg)
        # the contact sits where the gap clears the tool with the configured margin
        assert plan.primitive == "face"
        assert plan.radius * np.sin(s) - 2 * TIP_RADIUS >= cfg.narrow_gap_margin - 1e-9
        res = execute_waypoints(a, pose, s, plan.waypoints)
        assert not res.start_in_collision
        rows.append(abs(res.final_angle - t) < 0.1 + 0.1 * (t - s))
        # below the floor there is no way in, and a contact too close to the hinge is refused
        with pytest.raises(ValueError, match="narrower than the tool"):
            plan_push(world, la, 0.5 * floor, t, rng, cfg)
        with pytest.raises(ValueError, match="radius_frac"):
            plan_push(world, la, floor, t, rng, cfg, radius_frac=0.3)
    assert len(rows) >= 3 and np.mean(rows) >= 0.9, rows


def test_sample_angles_draws_narrow_starts_only_when_asked() -> None:
    cfg = PushConfig(narrow_open_p=0.1)
    rng = np.random.default_rng(0)
    draws = [sample_angles(rng, cfg, 1.6, False, 0.35) for _ in range(4000)]
    opening = [s for d, s, _ in draws if d > 0]
    narrow = np.mean([s < cfg.open_start_min for s in opening])
    assert abs(narrow - cfg.narrow_open_p) < 0.03, narrow
    assert min(opening) >= narrow_open_floor(cfg, 0.35)
    # without a door length, or with the default p = 0, no narrow starts, and the default
    # draws exactly what the door-length-free call does (the data of earlier versions)
    legacy = [sample_angles(rng, cfg, 1.6, False) for _ in range(1000)]
    assert min(s for d, s, _ in legacy if d > 0) >= cfg.open_start_min
    r1, r2 = np.random.default_rng(1), np.random.default_rng(1)
    default = PushConfig()
    assert default.narrow_open_p == 0.0
    for _ in range(500):
        assert sample_angles(r1, default, 1.6, False, 0.35) == sample_angles(r2, default, 1.6)


def test_execution_result_and_free_space_motion() -> None:
    a = get_assets("train", 1)[0]
    world = get_world()
    pose = sample_object_pose(world.load(a), np.random.default_rng(2))
    far = pose[:3] + np.array([0.0, -0.8, 0.2])  # in front of the microwave, well clear
    wps = far + np.linspace(0, 0.1, 5)[:, None] * np.array([1.0, 0.0, 0.0])
    res = execute_waypoints(a, pose, 0.7, wps)
    assert res.angles_per_waypoint.shape == (5,) and res.states.shape == (6,)
    assert res.reached.shape == (5, 3) and not res.contact
    assert np.allclose(res.states, 0.7, atol=1e-3) and abs(res.final_angle - 0.7) < 1e-3
    assert res.tracking_error.max() < 0.01 and res.stable


def test_execute_is_repeatable() -> None:
    a = get_assets("train", 2)[1]
    world = get_world()
    la = world.load(a)
    pose = sample_object_pose(la, np.random.default_rng(4))
    world.activate(a, pose, 1.0)
    plan = plan_push(world, la, 1.0, 0.3, np.random.default_rng(0))
    r1 = execute_waypoints(a, pose, 1.0, plan.waypoints)
    execute_waypoints(
        get_assets("train", 3)[2], pose, 0.4, plan.waypoints
    )  # something else between
    r2 = execute_waypoints(a, pose, 1.0, plan.waypoints)
    np.testing.assert_array_equal(r1.states, r2.states)


def test_bad_waypoints() -> None:
    a = get_assets("train", 1)[0]
    pose = np.array([0, 0.9, 0.45, 0, 0, 0, 1.0])
    with pytest.raises(ValueError, match="waypoints must have shape"):
        execute_waypoints(a, pose, 0.5, np.zeros((4, 2)))
    with pytest.raises(ValueError, match="waypoints contain NaN"):
        execute_waypoints(a, pose, 0.5, np.full((4, 3), np.nan))
    with pytest.raises(ValueError, match="initial_angle"):
        execute_waypoints(a, pose, float("inf"), np.zeros((4, 3)))
