"""The kinematic door reference: analytic sweeps, limits, and agreement with PyBullet."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.kinematic_push import DoorGeometry, sweep_final_angle, true_geometry

RAD = 0.012
GEOM = DoorGeometry(
    origin=np.zeros(3),
    basis=np.eye(3),
    length=0.4,
    h_min=0.0,
    h_max=0.4,
    v_inner=-0.01,
    v_outer=0.01,
    theta_max=1.6,
)


def arc(phi0: float, phi1: float, rho: float = 0.3, h: float = 0.2, n: int = 8) -> np.ndarray:
    phi = np.linspace(phi0, phi1, n)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), np.full(n, h)], axis=1)


def test_a_closing_sweep_leaves_the_door_against_the_tool() -> None:
    final = sweep_final_angle(arc(1.3, 0.4), GEOM, theta1=1.0, tool_radius=RAD)
    assert final == pytest.approx(0.4 - np.arcsin((0.01 + RAD) / 0.3), abs=0.01)


def test_an_opening_sweep_from_the_inner_face() -> None:
    final = sweep_final_angle(arc(0.7, 1.4), GEOM, theta1=1.0, tool_radius=RAD)
    assert final == pytest.approx(1.4 + np.arcsin((0.01 + RAD) / 0.3), abs=0.01)


def test_paths_that_miss_the_door_leave_it_still() -> None:
    beyond = arc(1.3, 0.4, rho=0.6)  # past the free edge
    above = arc(1.3, 0.4, h=0.6)  # over the top
    for path in (beyond, above):
        assert sweep_final_angle(path, GEOM, theta1=1.0, tool_radius=RAD) == 1.0


def test_the_door_stops_at_its_limits() -> None:
    assert sweep_final_angle(arc(1.3, -0.5), GEOM, theta1=1.0, tool_radius=RAD) == 0.0
    assert sweep_final_angle(arc(0.7, 2.5), GEOM, theta1=1.0, tool_radius=RAD) == GEOM.theta_max


def test_bad_waypoints_are_rejected() -> None:
    with pytest.raises(ValueError, match="waypoints"):
        sweep_final_angle(np.zeros((4, 2)), GEOM, 0.5)
    with pytest.raises(ValueError, match="waypoints"):
        sweep_final_angle(np.full((4, 3), np.nan), GEOM, 0.5)


def test_it_agrees_with_pybullet_on_scripted_pushes() -> None:
    pytest.importorskip("pybullet")
    from sim.objects.assets import get_assets
    from sim.push.execute import execute_waypoints
    from sim.push.scripted import PushConfig, plan_push, sample_angles
    from sim.scene import sample_object_pose
    from sim.world import get_world

    world, cfg, rng = get_world(), PushConfig(), np.random.default_rng(3)
    errors, moved = [], []
    for a in get_assets("heldout"):
        la = world.load(a)
        pose = sample_object_pose(la, rng)
        _, s, t = sample_angles(rng, cfg, a.theta_max)
        world.activate(a, pose, s)
        plan = plan_push(world, la, s, t, rng, cfg)
        q = plan.waypoints[:-1]
        sim_final = execute_waypoints(a, pose, s, q).final_angle
        errors.append(abs(sweep_final_angle(q, true_geometry(a, pose), s) - sim_final))
        moved.append(abs(sim_final - s))
    # it ignores inertia and the body: close, not exact (median 0.011-0.014 rad on the 800
    # DiffPush candidates of a Table I seed, `dimsam eval ranking`)
    # (the largest misses are doors pushed to closed: the body stops the tool a few cm short)
    med = np.median(errors)
    assert med < 0.05 and med < 0.2 * np.median(moved) and max(errors) < 0.15, (errors, moved)
