"""The Adaptive algorithm on small numeric domains: binding, replanning, unsolvable, back ends."""

import time

import numpy as np
import pytest

from planner_client.tamp import (
    BACKENDS,
    AdaptiveConfig,
    StreamInfo,
    TampProblem,
    solve,
    stream,
    validate_plan,
)

WALK = """
(define (domain walk)
 (:requirements :strips :derived-predicates :negative-preconditions)
 (:predicates (num ?x) (step ?x ?y) (target ?y) (hazard ?z) (far ?y ?z) (at ?x) (unsafe ?y))
 (:action go :parameters (?x ?y)
   :precondition (and (at ?x) (step ?x ?y) (not (unsafe ?y)))
   :effect (and (at ?y) (not (at ?x))))
 ; a value is unsafe when it is near a hazard; 'far' comes from a test stream
 (:derived (unsafe ?y) (exists (?z) (and (hazard ?z) (not (far ?y ?z))))))
"""
WALK_PROBLEM = """
(define (problem w) (:domain walk) (:objects x0 h)
 (:init (num x0) (at x0) (hazard h))
 (:goal (exists (?y) (and (at ?y) (target ?y)))))
"""


def walk_problem() -> TampProblem:
    return TampProblem.from_pddl(WALK, WALK_PROBLEM, {"x0": 0, "h": 3})


def walk_streams(step_fn, kind="generator", goal=6):
    return [
        stream(
            "step", ["?x"], ["(num ?x)"], ["?y"], ["(num ?y)", "(step ?x ?y)"], step_fn, kind=kind
        ),
        stream(
            "is-target", ["?y"], ["(num ?y)"], [], ["(target ?y)"], lambda y: y >= goal, kind="test"
        ),
        stream(
            "far",
            ["?y", "?z"],
            ["(num ?y)", "(hazard ?z)"],
            [],
            ["(far ?y ?z)"],
            lambda y, z: abs(y - z) > 0.5,
            kind="test",
            info=StreamInfo(p_success=0.9, overhead=0.1, eager=True),
        ),
    ]


def batched_steps(x):
    while True:
        yield [(x + 1,), (x + 2,)]  # one call, a batch of two outputs


def check_real_plan(prob, sol, goal=6):
    assert sol.status == "solved", sol.stats
    for _, args in sol.plan:
        assert not any(a.startswith("#") for a in args)  # no placeholder survives binding
    ok, msg = validate_plan(
        prob.domain, {n: "object" for n in sol.values}, sol.facts, sol.plan, prob.goal
    )
    assert ok, msg
    visited = [sol.values[args[1]] for _, args in sol.plan]
    assert visited[-1] >= goal and 3 not in visited
    assert all(b - a in (1, 2) for a, b in zip([0] + visited, visited, strict=False))


@pytest.mark.parametrize("backend", BACKENDS)
def test_placeholders_bound_to_real_values(backend):
    prob = walk_problem()
    sol = solve(prob, walk_streams(batched_steps), AdaptiveConfig(planner=backend, max_time=30))
    check_real_plan(prob, sol)
    st = sol.stats
    assert st.stream_calls["step"] >= 2 and st.stream_successes["step"] == st.stream_calls["step"]
    assert st.stream_calls["far"] >= 3  # eager tests on every real value
    assert st.search_iterations >= 2 and st.skeletons >= 1 and st.plan_cost == len(sol.plan)


def test_stream_seconds_per_stream():
    def slow_steps(x):
        while True:
            time.sleep(0.01)  # each call takes at least this long
            yield [(x + 1,), (x + 2,)]

    sol = solve(walk_problem(), walk_streams(slow_steps), AdaptiveConfig(max_time=30))
    st = sol.stats
    assert st.stream_seconds["step"] >= 0.01 * st.stream_calls["step"] > 0
    assert sum(st.stream_seconds.values()) == pytest.approx(st.sample_time)
    assert st.to_dict()["stream_seconds"].keys() == st.stream_calls.keys()


def test_replans_after_sampler_failure():
    calls = {}

    def flaky(x):
        calls[x] = 0
        while True:
            calls[x] += 1
            yield None if calls[x] == 1 else [(x + 2,)]  # fails first, then succeeds

    prob = walk_problem()
    sol = solve(prob, walk_streams(flaky), AdaptiveConfig(max_time=30))
    check_real_plan(prob, sol)
    st = sol.stats
    assert st.stream_calls["step"] > st.stream_successes["step"] >= 3
    assert st.skeletons >= 2  # the failure led to a new skeleton
    assert all(n >= 2 for n in calls.values() if n)


def test_unsolvable_when_streams_exhaust():
    prob = walk_problem()
    sol = solve(
        prob,
        walk_streams(lambda x: (x + 1,) if x < 2 else None, kind="function"),
        AdaptiveConfig(max_time=30),
    )
    assert sol.status == "unsolvable" and sol.plan is None
    assert "exhausted" in sol.stats.reason


def test_timeout_when_sampler_never_succeeds():
    def never(x):
        while True:
            yield None

    sol = solve(walk_problem(), walk_streams(never), AdaptiveConfig(max_time=1.0))
    assert sol.status == "timeout"
    assert sol.stats.stream_calls["step"] >= 2


def test_seeded_determinism_and_backend_agreement():
    def run(seed, backend="pyperplan"):
        rng = np.random.default_rng(seed)

        def steps(x):
            while True:
                yield (int(x + rng.integers(1, 3)),)

        prob = walk_problem()
        sol = solve(prob, walk_streams(steps), AdaptiveConfig(planner=backend, seed=seed))
        check_real_plan(prob, sol)
        return sol

    a, b = run(7), run(7)
    assert a.plan_values() == b.plan_values()
    assert a.stats.stream_calls == b.stats.stream_calls
    c = run(7, "fast_downward")
    assert len(c.plan) == len(a.plan)


MICROWAVE = """
(define (domain microwave)
 (:requirements :strips :derived-predicates :negative-preconditions :existential-preconditions)
 (:predicates (articulated ?o) (item ?o) (latent ?o ?z) (diffpush ?o ?z1 ?tr ?z2)
              (dooropen ?o ?z) (doorclosed ?o ?z) (atlatent ?o ?z) (atplace ?o ?p) (place ?o ?p)
              (nocollision ?o ?z ?o2 ?p2) (stowed ?o) (unsafe ?o ?z))
 (:action push :parameters (?o ?z1 ?tr ?z2)
   :precondition (and (diffpush ?o ?z1 ?tr ?z2) (atlatent ?o ?z1) (not (unsafe ?o ?z2)))
   :effect (and (atlatent ?o ?z2) (not (atlatent ?o ?z1))))
 (:action stow :parameters (?i ?m ?z)
   :precondition (and (item ?i) (atlatent ?m ?z) (dooropen ?m ?z))
   :effect (stowed ?i))
 ; the paper's Unsafe(o, z), with the learned PairwiseCollision as its complement NoCollision
 (:derived (unsafe ?o ?z)
   (exists (?o2 ?p2) (and (atplace ?o2 ?p2) (not (nocollision ?o ?z ?o2 ?p2))))))
"""
STOW_CLOSE = """
(define (problem stow-close) (:domain microwave) (:objects m o1 obst pobst z0)
 (:init (articulated m) (item o1) (latent m z0) (atlatent m z0) (place obst pobst)
        (atplace obst pobst))
 (:goal (and (stowed o1) (exists (?z) (and (atlatent m ?z) (doorclosed m ?z))))))
"""


@pytest.mark.parametrize("backend", BACKENDS)
def test_microwave_stow_close_existential_goal(backend):
    rng = np.random.default_rng(0)

    def diff_push(o, z1):  # stands in for one batched diffusion call: 4 trajectories per call
        while True:
            zs = rng.uniform(0.0, 1.57, size=4)
            yield [((float(z1), float(z)), round(float(z), 6)) for z in zs]

    cheap = StreamInfo(p_success=0.5, overhead=0.1, eager=True)
    streams = [
        stream(
            "diff-push",
            ["?o", "?z1"],
            ["(articulated ?o)", "(latent ?o ?z1)"],
            ["?tr", "?z2"],
            ["(latent ?o ?z2)", "(diffpush ?o ?z1 ?tr ?z2)"],
            diff_push,
            info=StreamInfo(p_success=0.9, overhead=2.0),
        ),
        stream(
            "door-open",
            ["?o", "?z"],
            ["(latent ?o ?z)"],
            [],
            ["(dooropen ?o ?z)"],
            lambda o, z: z > 1.4,
            kind="test",
            info=cheap,
        ),
        stream(
            "door-closed",
            ["?o", "?z"],
            ["(latent ?o ?z)"],
            [],
            ["(doorclosed ?o ?z)"],
            lambda o, z: z < 0.2,
            kind="test",
            info=cheap,
        ),
        stream(
            "no-collision",
            ["?o", "?z", "?o2", "?p2"],
            ["(latent ?o ?z)", "(place ?o2 ?p2)"],
            [],
            ["(nocollision ?o ?z ?o2 ?p2)"],
            lambda o, z, o2, p2: not 0.6 < z < 0.9,
            kind="test",
            info=cheap,
        ),
    ]
    prob = TampProblem.from_pddl(MICROWAVE, STOW_CLOSE, {"z0": 0.1})
    sol = solve(prob, streams, AdaptiveConfig(planner=backend, max_time=60))
    assert sol.status == "solved", sol.stats
    names = [a for a, _ in sol.plan]
    assert names[0] == "push" and names[-1] == "push" and names.count("stow") == 1
    # open before stowing, closed again at the end (Adaptive plans need not be shortest)
    i = names.index("stow")
    z_stow = sol.values[sol.plan[i][1][2]]
    z_closed = sol.values[sol.plan[-1][1][3]]
    assert z_stow > 1.4 and z_closed < 0.2
    visited = [sol.values[args[3]] for a, args in sol.plan if a == "push"]
    assert not any(0.6 < z < 0.9 for z in visited)  # never collides with the obstacle
    assert sol.stats.stream_calls["diff-push"] >= 1
    ok, msg = validate_plan(
        prob.domain, {n: "object" for n in sol.values}, sol.facts, sol.plan, prob.goal
    )
    assert ok, msg


def test_config_validation():
    with pytest.raises(ValueError):
        AdaptiveConfig(planner="nope")
    cfg = AdaptiveConfig()
    assert cfg.search_sample_ratio == pytest.approx(1 / 15) and cfg.planner == "pyperplan"
