"""Arm IK and joint-space motion planning for the Panda on its rail: checked IK answers,
plans around a box, invalid endpoints, input validation, seeded determinism, timeouts and
restoring the robot's configuration."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import planner_client.motion.planner as planner_mod
from planner_client.motion import (
    CollisionChecker,
    MotionConfig,
    interpolate_path,
    joint_limits,
    orientation_error,
    path_is_valid,
    plan_motion,
    solve_ik,
)
from sim.robot.panda import Panda
from tests.planner_client.motion.conftest import DOWN
from tests.planner_client.motion.conftest import box_body as _box

RES = 0.05


def _snapshot(panda: Panda) -> np.ndarray:
    return np.array([panda.get_joint(n) for n in panda.movable])


@pytest.fixture
def panda(scene: dict[str, Any]) -> Panda:
    r: Panda = scene["panda"]
    r.set_config(0.1, [0.1, -0.6, 0.0, -2.2, 0.0, 1.6, 0.7], 0.03)
    return r


# -- IK -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "pos, orn",
    [
        ([0.3, 0.5, 0.8], None),
        ([-0.7, 0.6, 0.6], None),
        ([0.2, 0.45, 0.7], DOWN),
        ([0.9, 0.5, 0.55], DOWN),
    ],
)
def test_ik_reaches_reachable_targets(panda: Panda, pos: list[float], orn: Any) -> None:
    before = _snapshot(panda)
    q = solve_ik(panda, pos, orn, rng=np.random.default_rng(1))
    np.testing.assert_array_equal(_snapshot(panda), before)  # configuration restored
    assert q is not None and q.shape == (8,)
    lo, hi = joint_limits(panda)
    assert np.all(q >= lo) and np.all(q <= hi)
    panda.set_config(q[0], q[1:])
    ee_pos, ee_orn = panda.ee_pose()
    assert np.linalg.norm(ee_pos - pos) < 0.005
    if orn is not None:
        assert orientation_error(ee_orn, np.asarray(orn)) < 0.05
    assert not panda.self_collisions()


def test_ik_unreachable_returns_none(panda: Panda) -> None:
    before = _snapshot(panda)
    assert solve_ik(panda, [0.0, 0.0, 3.5], rng=np.random.default_rng(0), restarts=5) is None
    np.testing.assert_array_equal(_snapshot(panda), before)


def test_ik_respects_obstacles(scene: dict[str, Any], panda: Panda) -> None:
    box = scene["box"]
    target = [0.12, 0.55, 0.85]  # just above the box top (z = 0.75) and beside it
    q = solve_ik(panda, target, DOWN, rng=np.random.default_rng(2), obstacles=[box], margin=0.01)
    assert q is not None
    assert CollisionChecker(panda, [box], margin=0.01).is_valid(q)


def test_ik_is_seeded(scene: dict[str, Any], panda: Panda) -> None:
    # Low and close to the base: the attempt from the current configuration fails, so the
    # answer comes from a random restart.
    kw: dict[str, Any] = {"obstacles": [scene["box"]], "margin": 0.01}
    target = [0.1, 0.3, 0.3]
    rngs = [np.random.default_rng(7), np.random.default_rng(7)]
    a = solve_ik(panda, target, DOWN, rng=rngs[0], **kw)
    b = solve_ik(panda, target, DOWN, rng=rngs[1], **kw)
    assert a is not None and b is not None
    np.testing.assert_array_equal(a, b)
    fresh = np.random.default_rng(7).bit_generator.state
    assert rngs[0].bit_generator.state != fresh  # restarts were drawn


def test_ik_rejects_bad_input(panda: Panda) -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="pos"):
        solve_ik(panda, [0.1, 0.2], rng=rng)
    with pytest.raises(ValueError, match="pos"):
        solve_ik(panda, [0.1, np.nan, 0.5], rng=rng)
    with pytest.raises(ValueError, match="orn"):
        solve_ik(panda, [0.1, 0.5, 0.5], [0.0, 0.0, 0.0, 0.0], rng=rng)
    with pytest.raises(ValueError, match="obstacles"):
        solve_ik(panda, [0.1, 0.5, 0.5], rng=rng, obstacles=[9999])
    with pytest.raises(TypeError, match="rng"):
        solve_ik(panda, [0.1, 0.5, 0.5], rng=0)  # type: ignore[arg-type]


# -- planning -------------------------------------------------------------------------------
def test_plan_goes_around_the_box(scene: dict[str, Any], panda: Panda) -> None:
    box, qa, qb = scene["box"], scene["qa"], scene["qb"]
    straight = interpolate_path(np.stack([qa, qb]), RES)
    assert not path_is_valid(panda, straight, [box])  # the direct joint-space line collides
    before = _snapshot(panda)
    plan = plan_motion(panda, qa, qb, [box], MotionConfig(seed=0, resolution=RES))
    np.testing.assert_array_equal(_snapshot(panda), before)  # fingers included
    assert plan.solved, plan.reason
    assert plan.reason is None and plan.planning_time_s > 0
    path = plan.path
    assert path.ndim == 2 and path.shape[1] == 8 and len(path) > 2
    np.testing.assert_array_equal(path[0], qa)
    np.testing.assert_array_equal(path[-1], qb)
    assert np.linalg.norm(np.diff(path, axis=0), axis=1).max() <= RES + 1e-9
    lo, hi = joint_limits(panda)
    assert np.all(path >= lo) and np.all(path <= hi)
    checker = CollisionChecker(panda, [box], margin=0.01)
    assert all(checker.is_valid(q) for q in path)
    assert path_is_valid(panda, path, [box], margin=0.01, max_step=RES)


def test_same_seed_same_path(scene: dict[str, Any], panda: Panda) -> None:
    box, qa, qb = scene["box"], scene["qa"], scene["qb"]
    cfg = MotionConfig(seed=3, time_limit_s=5.0)
    a = plan_motion(panda, qa, qb, [box], cfg)
    plan_motion(panda, qb, qa, [box], MotionConfig(seed=11))  # RNG use in between
    b = plan_motion(panda, qa, qb, [box], cfg)
    assert a.solved and b.solved
    np.testing.assert_array_equal(a.path, b.path)


def test_unsimplified_plan_is_valid(scene: dict[str, Any], panda: Panda) -> None:
    box, qa, qb = scene["box"], scene["qa"], scene["qb"]
    plan = plan_motion(panda, qa, qb, [box], MotionConfig(seed=1, simplify=False, resolution=0.1))
    assert plan.solved and plan.stats["simplified"] is False
    assert path_is_valid(panda, plan.path, [box], margin=0.01, max_step=0.1)


def test_invalid_start_or_goal_is_reported_without_planning(
    scene: dict[str, Any], panda: Panda, monkeypatch: pytest.MonkeyPatch
) -> None:
    box, qa, qb = scene["box"], scene["qa"], scene["qb"]
    inside = solve_ik(panda, [0.0, 0.55, 0.6], DOWN, rng=np.random.default_rng(0))
    assert inside is not None  # the gripper reaches into the box

    class NoOmpl:
        def __getattr__(self, name: str) -> Any:
            raise AssertionError(f"OMPL used ({name}) for an invalid endpoint")

    monkeypatch.setattr(planner_mod, "og", NoOmpl())
    before = _snapshot(panda)
    plan = plan_motion(panda, inside, qb, [box])
    assert not plan.solved and plan.path.shape == (0, 8)
    assert plan.reason is not None and plan.reason.startswith("start")
    assert "body" in plan.reason
    plan = plan_motion(panda, qa, inside, [box])
    assert not plan.solved and plan.reason is not None and plan.reason.startswith("goal")
    folded = np.array([0.0, 0.0, 1.5, 0.0, -3.0, 0.0, 3.7, 0.0])  # arm folded onto itself
    plan = plan_motion(panda, folded, qb, [box])
    assert not plan.solved and plan.reason is not None
    assert plan.reason.startswith("start") and "self-collision" in plan.reason
    np.testing.assert_array_equal(_snapshot(panda), before)


def test_bad_input_raises_naming_the_field(scene: dict[str, Any], panda: Panda) -> None:
    box, qa, qb = scene["box"], scene["qa"], scene["qb"]
    with pytest.raises(ValueError, match="start must have shape"):
        plan_motion(panda, qa[:7], qb, [box])
    with pytest.raises(ValueError, match="goal must have shape"):
        plan_motion(panda, qa, np.stack([qb, qb]), [box])
    with pytest.raises(ValueError, match="goal must be finite"):
        plan_motion(panda, qa, np.where(np.arange(8) == 2, np.nan, qb), [box])
    with pytest.raises(ValueError, match="start must be finite"):
        plan_motion(panda, np.full(8, np.inf), qb)
    with pytest.raises(ValueError, match="start is outside the joint limits: rail_joint"):
        plan_motion(panda, np.r_[1.5, qa[1:]], qb)
    with pytest.raises(ValueError, match="goal is outside the joint limits: panda_joint4"):
        plan_motion(panda, qa, np.r_[qb[:4], 0.5, qb[5:]])
    with pytest.raises(ValueError, match="start must be 8 numbers"):
        plan_motion(panda, None, qb)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="obstacles"):
        plan_motion(panda, qa, qb, [panda.body])
    with pytest.raises(ValueError, match="obstacles"):
        plan_motion(panda, qa, qb, ["box"])  # type: ignore[list-item]
    with pytest.raises(ValueError, match="time_limit_s"):
        MotionConfig(time_limit_s=0.0)
    with pytest.raises(ValueError, match="resolution"):
        MotionConfig(resolution=-0.1)
    with pytest.raises(ValueError, match="margin"):
        MotionConfig(margin=float("nan"))
    with pytest.raises(ValueError, match="seed"):
        MotionConfig(seed=-1)
    with pytest.raises(ValueError, match="path must have shape"):
        path_is_valid(panda, qa, [box])


def test_infeasible_query_times_out_unsolved(panda: Panda) -> None:
    # A tall slab across the rail: the carriage (and the arm's base on it) cannot pass it.
    wall = _box(panda, [0.0, 0.0, 1.3], [0.05, 0.6, 1.0])
    try:
        q = np.array([0.0, 0.0, -0.6, 0.0, -2.3, 0.0, 1.7, 0.785])
        start, goal = np.r_[-0.6, q[1:]], np.r_[0.6, q[1:]]
        before = _snapshot(panda)
        plan = plan_motion(panda, start, goal, [wall], MotionConfig(time_limit_s=0.3))
        assert not plan.solved and plan.path.shape == (0, 8)
        assert plan.reason is not None and "time limit" in plan.reason
        np.testing.assert_array_equal(_snapshot(panda), before)
    finally:
        panda.client.removeBody(wall)


def test_validity_errors_are_raised_not_swallowed(
    scene: dict[str, Any], panda: Panda, monkeypatch: pytest.MonkeyPatch
) -> None:
    box, qa, qb = scene["box"], scene["qa"], scene["qb"]
    calls = {"n": 0}
    real = CollisionChecker.is_valid

    def flaky(self: CollisionChecker, q: Any) -> bool:
        calls["n"] += 1
        if calls["n"] > 5:
            raise RuntimeError("checker broke")
        return real(self, q)

    monkeypatch.setattr(CollisionChecker, "is_valid", flaky)
    before = _snapshot(panda)
    with pytest.raises(RuntimeError, match="checker broke"):
        plan_motion(panda, qa, qb, [box])
    np.testing.assert_array_equal(_snapshot(panda), before)


def test_path_failing_revalidation_is_not_solved(
    scene: dict[str, Any], panda: Panda, monkeypatch: pytest.MonkeyPatch
) -> None:
    box, qa, qb = scene["box"], scene["qa"], scene["qb"]
    inside = solve_ik(panda, [0.0, 0.55, 0.6], DOWN, rng=np.random.default_rng(0))
    assert inside is not None
    real = planner_mod.interpolate_path

    def corrupted(waypoints: np.ndarray, resolution: float) -> np.ndarray:
        path = real(waypoints, resolution)
        path[len(path) // 2] = inside  # as if OMPL had let a colliding state through
        return path

    monkeypatch.setattr(planner_mod, "interpolate_path", corrupted)
    plan = plan_motion(panda, qa, qb, [box], MotionConfig(seed=0))
    assert not plan.solved and plan.path.shape == (0, 8)
    assert plan.reason is not None and plan.reason.startswith("re-validation failed")


def test_start_equal_goal(scene: dict[str, Any], panda: Panda) -> None:
    plan = plan_motion(panda, scene["qa"], scene["qa"], [scene["box"]])
    assert plan.solved and plan.path.shape == (2, 8)


def test_interpolate_path_keeps_waypoints_and_step() -> None:
    pts = np.array([[0.0] * 8, [0.3] + [0.0] * 7, [0.3] + [0.0] * 7, [0.3, 0.17] + [0.0] * 6])
    out = interpolate_path(pts, 0.1)
    assert np.linalg.norm(np.diff(out, axis=0), axis=1).max() <= 0.1 + 1e-12
    for w in pts:
        assert np.any(np.all(out == w, axis=1))
    np.testing.assert_array_equal(out[0], pts[0])
    np.testing.assert_array_equal(out[-1], pts[-1])


def test_planning_is_quiet_and_keeps_ompl_log_level(
    scene: dict[str, Any], panda: Panda, capfd: pytest.CaptureFixture[str]
) -> None:
    from ompl import util as ou

    level = ou.getLogLevel()
    plan = plan_motion(panda, scene["qb"], scene["qa"], [scene["box"]], MotionConfig(seed=4))
    assert plan.solved
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # OMPL's informational lines are silenced
    assert ou.getLogLevel() == level
