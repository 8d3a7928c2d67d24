"""2D pick-and-place: plans are geometrically valid; obstacle removal, reordering, failing
samplers and infeasibility; both planner back ends; seeded determinism; CLI."""

import json

import pytest

from planner_client.domains.two_d import (
    load_world,
    make_problem,
    make_streams,
    pddl_problem,
    problem_names,
)
from planner_client.domains.two_d.check import goal_in_regions, simulate
from planner_client.domains.two_d.world import Traj
from planner_client.tamp import AdaptiveConfig, parse_problem, solve, validate_plan

GOALS = {
    "simple": {"b1": "goal"},
    "obstacle": {"b1": "goal"},
    "swap": {"b1": "right", "b2": "left"},
    "wall": {"b1": "goal"},
}


def _solve(name, seed=0, planner="pyperplan", max_time=60.0):
    world = load_world(name)
    prob = make_problem(world)
    sol = solve(prob, make_streams(world, seed), AdaptiveConfig(planner=planner, max_time=max_time))
    return world, prob, sol


def _check(world, prob, sol, goal):
    assert sol.status == "solved", sol.stats
    values = sol.plan_values()
    final, errors = simulate(world, values)
    assert errors == []  # no collisions, kinematics hold, trajectories connect
    assert goal_in_regions(world, final["poses"], goal) == []
    ok, msg = validate_plan(
        prob.domain, {n: "object" for n in sol.values}, sol.facts, sol.plan, prob.goal
    )
    assert ok, msg


def test_named_problems_and_pddl():
    assert set(GOALS) | {"unsolvable"} <= set(problem_names())
    text = pddl_problem(load_world("obstacle"))
    prob = parse_problem(text)
    assert ("atpose", "b2", "b2-p0") in prob.init and (
        "contained",
        "b2",
        "b2-p0",
        "goal",
    ) in prob.init


@pytest.mark.parametrize("name", ["simple", "obstacle", "swap", "wall"])
def test_plans_are_geometrically_valid(name):
    world, prob, sol = _solve(name)
    _check(world, prob, sol, GOALS[name])
    acts = [a for a, _ in sol.plan]
    if name == "obstacle":  # b2 sits in the one-block goal region: it must be moved first
        assert [args[0] for a, args in sol.plan if a == "pick"][0] == "b2"
    if name == "swap":
        assert acts.count("pick") >= 3  # one block goes through the buffer
    if name == "wall":  # tight region + 20% motion failures + narrow passage
        st = sol.stats
        assert st.stream_calls["sample-pose"] > st.stream_successes["sample-pose"]
        assert st.skeletons >= 2


def test_unsolvable_goal_region_too_small():
    _, _, sol = _solve("unsolvable")
    assert sol.status == "unsolvable" and sol.plan is None
    assert sol.stats.total_time < 10


def test_seeded_determinism():
    _, _, a = _solve("obstacle", seed=3)
    _, _, b = _solve("obstacle", seed=3)
    assert a.plan == b.plan and a.stats.stream_calls == b.stats.stream_calls
    assert a.plan_values() == b.plan_values()


def test_validator_catches_collisions():
    world, _, sol = _solve("simple")
    values = sol.plan_values()
    name, (q1, t, q2) = values[0]
    low = Traj(waypoints=(q1, (q1[0], 0.2), (q2[0], 0.2), q2))  # sweeps through the table blocks
    bad = [(name, (q1, low, q2))] + values[1:]
    errors = simulate(world, bad)[1]
    assert any("collides" in e or "obstacle" in e for e in errors)


def test_backends_agree_on_simple():
    _, _, a = _solve("simple", planner="pyperplan")
    _, _, b = _solve("simple", planner="fast_downward")
    assert a.status == b.status == "solved" and len(a.plan) == len(b.plan) == 4


@pytest.mark.slow
@pytest.mark.parametrize("name", ["obstacle", "swap", "wall", "unsolvable"])
def test_backends_agree_on_2d_problems(name):
    _, _, a = _solve(name, planner="pyperplan")
    world, prob, b = _solve(name, planner="fast_downward", max_time=120)
    assert a.status == b.status
    if name in GOALS:
        _check(world, prob, b, GOALS[name])
        assert len(a.plan) == len(b.plan)


def test_cli_json_and_png(tmp_path):
    from typer.testing import CliRunner

    from dimsam_cli.main import app

    png = tmp_path / "plan.png"
    res = CliRunner().invoke(
        app,
        [
            "plan",
            "--domain",
            "2d",
            "--problem",
            "simple",
            "--seed",
            "1",
            "--json",
            "--png",
            str(png),
        ],
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["status"] == "solved" and out["geometric_violations"] == []
    assert out["stats"]["stream_calls"]["sample-pose"] >= 1 and len(out["plan"]) == 4
    assert png.exists() and png.stat().st_size > 5000
    res = CliRunner().invoke(app, ["plan", "--problem", "unsolvable", "--json"])
    assert res.exit_code == 0 and json.loads(res.output)["status"] == "unsolvable"
