"""The microwave TAMP loop through a real sampler service, over HTTP and Zenoh: the planner
(task search, IK, RRTConnect, the learned samplers as streams) plans small seeded problems,
the plans execute with the full arm in PyBullet, and ground truth judges them."""

from __future__ import annotations

import itertools
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace

import numpy as np
import pytest
import torch

pytest.importorskip("pybullet")

from experiments.tamp import (  # noqa: E402
    TampConfig,
    closed_loop,
    observed_again,
    problem_of,
    seen_stowed,
)
from experiments.tamp_execution import SceneRun, execute_plan  # noqa: E402
from planner_client.clients import HttpSamplerClient, ZenohSamplerClient  # noqa: E402
from planner_client.domains.microwave import PlannerConfig, plan_task  # noqa: E402
from planner_client.domains.microwave.articulation import WIDEST  # noqa: E402
from planner_client.domains.microwave.planner import planning_streams  # noqa: E402
from planner_client.domains.microwave.streams import STOW_BUDGET  # noqa: E402
from planner_client.domains.microwave.world import BoxPose, LatentState  # noqa: E402
from services.cluster import ClusterConfig, LocalCluster  # noqa: E402
from services.engine.engine import SamplerEngine  # noqa: E402
from services.models.bundle import ModelBundle  # noqa: E402
from services.server import SamplerServer  # noqa: E402
from shared_schemas import Limits  # noqa: E402
from shared_schemas.client import SamplerClientBase  # noqa: E402
from sim.robot.executor import SceneExecutor  # noqa: E402
from sim.scene import build_scene  # noqa: E402
from sim.tasks import sample_task  # noqa: E402
from tests.service_fixtures import make_settings  # noqa: E402

# small and quick: 4 candidates of 10 DDIM steps per push decision
CFG = PlannerConfig(seed=0, max_time=150.0, push_candidates=4, push_steps=10)
SEED = 1


@contextmanager
def _streams(http, task, seed: int = CFG.seed):  # noqa: ANN001, ANN202
    """The planner's problem, streams and observed state for `task` (its scene closed
    after)."""
    problem = problem_of(task)
    with planning_streams(problem, http, replace(CFG, seed=seed)) as streams:
        yield problem, streams, streams.z0


@pytest.fixture(scope="module")
def server() -> Iterator[SamplerServer]:
    torch.set_num_threads(1)
    engine = SamplerEngine({"microwave": ModelBundle.from_pretrained(None)})
    settings = make_settings(limits=Limits(), warmup=False)
    with SamplerServer(settings, engine=engine) as s:
        yield s


@pytest.fixture(scope="module")
def http(server: SamplerServer) -> Iterator[HttpSamplerClient]:
    c = HttpSamplerClient(server.http_url, timeout=300)
    yield c
    c.close()


def _close_without_obstacle():
    """Close, with the blocking box taken away: the goal needs one push."""
    task = sample_task("close", SEED)
    task.scene.obstacles = []
    return task


@pytest.fixture(scope="module")
def http_plan(http):  # noqa: ANN001, ANN201
    task = _close_without_obstacle()
    return task, plan_task(problem_of(task), http, CFG)


def test_a_push_plan_through_http_closes_the_door(http_plan) -> None:  # noqa: ANN001
    task, plan = http_plan
    assert plan.solved, plan.stats
    assert [a.name for a in plan.actions] == ["push"]
    assert plan.sampler["by_operation"]["diffpush/guided"]["requests"] >= 1
    ex = execute_plan(task, plan)
    assert ex["judgement"]["success"], ex
    assert ex["judgement"]["door_angle"] < 0.2


def test_zenoh_plans_what_http_plans(server, http_plan) -> None:  # noqa: ANN001
    task, plan = http_plan
    with ZenohSamplerClient(server.settings.zenoh_listen[0], timeout=300) as zc:
        other = plan_task(problem_of(task), zc, CFG)
    assert other.solved and [a.name for a in other.actions] == ["push"]
    push = [s.path for s in plan.steps if s.label == "push"][0]
    push_z = [s.path for s in other.steps if s.label == "push"][0]
    assert np.allclose(push, push_z)  # seeded requests: the same samples whichever transport


def test_a_plan_that_misses_in_execution_is_reported_as_such(http_plan) -> None:  # noqa: ANN001
    task, plan = http_plan
    # the door is not where the observation showed it: the planned push meets no door
    wrong = replace(
        task, scene=replace(task.scene, door_angle=min(1.55, task.scene.door_angle + 0.4))
    )
    ex = execute_plan(wrong, plan)
    assert not ex["judgement"]["success"] and not ex["judgement"]["door_closed"]


def test_looking_again_after_a_miss_replans_from_where_the_door_is(http, http_plan) -> None:  # noqa: ANN001
    """The miss above, in closed loop: the robot observes the door where the wrong push left
    it, plans again from that cloud and executes the new plan in the same world."""
    task, plan = http_plan
    wrong = replace(
        task, scene=replace(task.scene, door_angle=min(1.55, task.scene.door_angle + 0.4))
    )
    cfg = TampConfig(task="close", seed=SEED, max_time=CFG.max_time, replans=1)
    with SceneRun(wrong) as run:
        run.execute(plan)
        missed = run.door_angle()
        loop = closed_loop(http, cfg, wrong, run, plan)
    assert missed > 0.2
    (look,) = loop["looks"]
    assert look["plan"]["status"] == "solved" and look["plan"]["actions"], look["plan"]
    assert "execution" in look and loop["replans"] == 1
    assert loop["judgement"] == look["execution"]["judgement"]  # judged on the same world
    assert loop["success"] == loop["judgement"]["success"]


def test_looking_again_at_a_reached_goal_plans_nothing(http, http_plan) -> None:  # noqa: ANN001
    task, plan = http_plan
    cfg = TampConfig(task="close", seed=SEED, max_time=CFG.max_time, replans=2)
    with SceneRun(task) as run:
        first = run.execute(plan)
        loop = closed_loop(http, cfg, task, run, plan)
    assert first["judgement"]["success"]
    assert loop["replans"] == 0 and len(loop["looks"]) == 1  # one look: the goal holds
    assert loop["looks"][0]["plan"]["actions"] == [] and loop["success"]


def test_what_the_robot_is_told_after_executing() -> None:
    task = sample_task("stow-close", 4)
    poses = {n: np.asarray(d["pose"]) + 0.0 for n, d in task.known().items()}
    (goal_box,) = task.goal_stowed
    poses[goal_box][:3] += [0.0, 0.05, 0.0]
    again = observed_again(task, 0.3, poses, set(), 1)
    assert again is not None and again.goal_stowed == [goal_box]
    assert np.allclose(again.boxes[goal_box].pose, poses[goal_box])  # where it is now
    first = problem_of(task).clouds[0]
    assert again.clouds[0].shape[1] == 3 and not np.array_equal(again.clouds[0], first)
    assert observed_again(task, 0.3, poses, {goal_box}, 1).goal_stowed == []  # type: ignore[union-attr]
    no_door = replace(task, goal_door=None)
    assert observed_again(no_door, 0.3, poses, {goal_box}, 1) is None


def test_a_stow_counts_where_the_robot_sees_the_box_it_put() -> None:
    from planner_client.domains.microwave import MicrowavePlan

    target = np.array([0.1, 0.8, 0.55, 0.0, 0.0, 0.0, 1.0])
    plan = MicrowavePlan("solved", [], [], 1.0, {}, {}, stow_targets={"b": target})
    near = {"b": target + np.array([0.01, 0.0, 0.0, 0, 0, 0, 0])}
    away = {"b": target + np.array([0.0, -0.08, 0.0, 0, 0, 0, 0])}
    assert seen_stowed(plan, near) == {"b"} and seen_stowed(plan, away) == set()


def _execute_pick_place(task, t, box: str) -> np.ndarray:  # noqa: ANN001
    """Run a pick-and-place motion's segments under physics in the task's scene (the fingers
    close after the approach and open after the lowering); the box's pose at the end."""
    built = build_scene(task.scene, with_robot=True, rail_x=task.rail_x)
    try:
        ex = SceneExecutor(built)
        ex.settle(0.5)
        for name, path, _ in t.segments:
            ex.follow(path)
            if name == "approach":
                assert ex.grasp(box).success
            if name == "lower":
                ex.release()
        ex.settle(0.5)
        return ex.box_pose(box)
    finally:
        built.client.disconnect()


def test_the_pick_and_place_stream_moves_the_box_in_the_simulator(http) -> None:  # noqa: ANN001
    task = sample_task("close", SEED)
    with _streams(http, task) as (problem, streams, z0):
        box = problem.boxes["obstacle_0"]
        p1 = BoxPose(box.name, box.pose, "initial")
        poses = (p for p in streams.table_pose_gen(box) if p is not None)
        motion = None
        for _ in range(8):  # a few placements, a few grasps each
            (p2,) = next(poses)
            gen = streams.pick_place_gen(box, p1, p2, "mw", z0)
            motion = next((m for m in (next(gen) for _ in range(4)) if m is not None), None)
            if motion is not None:
                break
    assert motion is not None
    (t,) = motion
    end = _execute_pick_place(task, t, box.name)
    assert np.linalg.norm(end[:2] - p2.pose[:2]) < 0.02
    assert abs(end[2] - p2.pose[2]) < 0.01


# --- the commands: bad input is one clear line and a non-zero exit ---------------------------


def _cli(*args: str):  # noqa: ANN202
    from typer.testing import CliRunner

    from dimsam_cli.main import app

    return CliRunner().invoke(app, list(args))


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["plan", "--task", "open-fridge"], "unknown task 'open-fridge'"),
        (["plan", "--task", "close", "--asset", "/nonexistent/door.urdf"], "no URDF file"),
        (["plan", "--task", "close", "--sampling", "greedy"], "conditional or rejection"),
        (["plan", "--domain", "microwave"], "needs --task"),
        (["eval", "tamp", "--row", "Open c*"], "unknown rows ['Open c*']"),
    ],
)
def test_bad_input_is_named(args: list[str], says: str) -> None:
    res = _cli(*args)
    assert res.exit_code == 2 and says in res.output and "Traceback" not in res.output


def test_an_unreachable_service_is_named() -> None:
    from services.server import free_port

    res = _cli("plan", "--task", "close", "--service", f"http://127.0.0.1:{free_port()}")
    assert res.exit_code == 2 and "cannot use the service" in res.output


def test_a_stow_slides_the_box_into_the_cavity_in_the_simulator(http) -> None:  # noqa: ANN001
    """The stow streams (a cavity pose from the points, its pick, carry, slide in, lower and
    retreat) put the box inside the real object when executed under physics."""
    from sim.objects.urdf_asset import ArticulatedAsset
    from sim.tasks import box_inside, closed_bounds

    task = sample_task("stow-close", 4)
    with _streams(http, task, seed=4) as (problem, streams, z0):
        box = problem.boxes[problem.goal_stowed[0]]
        p1 = BoxPose(box.name, box.pose, "initial")
        poses = streams.stow_pose_gen(box, p1, "mw", z0)
        motion = None
        for _ in range(6):
            out = next(poses)
            if out is None:
                continue
            motion = next(streams.pick_place_gen(box, p1, out[0], "mw", z0), None)
            if motion is not None:
                break
    assert motion is not None, "no stow of the box was planned"
    (t,) = motion
    assert [s[0] for s in t.segments][3:6] == ["carry", "insert", "lower"]
    end = _execute_pick_place(task, t, box.name)
    bounds = closed_bounds(ArticulatedAsset.from_dict(dict(task.scene.asset)))
    assert box_inside(np.asarray(task.scene.object_pose), bounds, end, box.size)


def test_a_stow_pose_needs_the_way_in_clear_at_its_state(http) -> None:  # noqa: ANN001
    """Stow-Close-B seed 1 (door ajar at 0.67 rad, the box only passes a wide-open door):
    with the door as observed the stow-pose stream finds no cavity pose (the door blocks
    the way in, or the arm cannot reach in past it); at a state a DiffPush towards
    DoorOpen predicts, it does; at a predicted state read as fully closed it does not."""
    task = sample_task("stow-close-b", 1)
    with _streams(http, task, seed=1) as (problem, streams, z0):
        box = problem.boxes[problem.goal_stowed[0]]
        table = next(p for p in streams.table_pose_gen(box) if p is not None)[0]
        ajar = streams.stow_pose_gen(box, table, "mw", z0)
        assert [next(ajar) for _ in range(3)] == [None, None, None]
        pushes = streams.push_gen("fully_open")("mw", z0)
        opened = next(out for out in pushes if out is not None)[1]
        assert opened.predicted_angle > 1.4
        wide = streams.stow_pose_gen(box, table, "mw", opened)
        poses = [next(wide) for _ in range(3)]
        # a state the door test reads as fully closed admits none, whatever z_T decodes to
        shut = replace(opened, predicted_angle=0.05, surface=opened.surface)
        assert next(streams.stow_pose_gen(box, table, "mw", shut)) is None
    assert any(p is not None for p in poses)
    assert all(p[0].kind == "stow" for p in poses if p is not None)


def test_a_push_towards_a_door_predicate_the_state_holds_is_not_drawn(http) -> None:  # noqa: ANN001
    """A guided push towards DoorOpen from a state the door test reads open (or towards
    DoorClosed from one read closed) changes nothing a plan needs: the stream is exhausted
    before any sampling or arm planning. Towards the other predicate it samples."""
    task = sample_task("stow-close-b", 1)
    with _streams(http, task, seed=1) as (_problem, streams, z0):
        opened = LatentState(z0.z, predicted_angle=1.6, predicted_std=0.05, frame=z0.z)
        shut = LatentState(z0.z, predicted_angle=0.02, predicted_std=0.05, frame=z0.z)

        def first(goal: str, z: LatentState) -> list:  # the stream's first call, if any
            return list(itertools.islice(streams.push_gen(goal)("mw", z), 1))

        assert first("fully_open", opened) == [] and first("fully_closed", shut) == []
        assert len(first("fully_closed", opened)) == 1


def test_a_door_the_plan_closed_is_not_pushed_open_again(http) -> None:  # noqa: ANN001
    """The tool opens a handle-less door from inside the gap: from a state a push of the
    plan closed, no push is drawn (the outcome model predicts such doors open to 1.7-2.0
    rad, and executed the door stayed at 0.01 rad); from the observed ajar door it is."""
    task = sample_task("stow-close-b", 1)
    with _streams(http, task, seed=1) as (_problem, streams, z0):
        shut = LatentState(z0.z, predicted_angle=0.02, predicted_std=0.05, frame=z0.z)
        for goal in ("fully_open", None):
            assert list(itertools.islice(streams.push_gen(goal)("mw", shut), 1)) == []
        assert len(list(itertools.islice(streams.push_gen("fully_open")("mw", z0), 1))) == 1


def test_a_stow_slides_out_beside_a_door_standing_open(http) -> None:  # noqa: ANN001
    """Stow-Close seed 0 (the door observed open 1.30 rad): the hand sliding the box out of
    the cavity passes 2-3 cm off the door's panel; with the box and arm kept 3 cm off the
    object there, 1 in 6 stow-pose calls found a stow, with 2 cm (`SLIDE_CLEAR`) most do."""
    task = sample_task("stow-close", 0)
    with _streams(http, task, seed=0) as (problem, streams, z0):
        assert z0.observed
        box = problem.boxes[problem.goal_stowed[0]]
        p1 = BoxPose(box.name, box.pose, "initial")
        poses = streams.stow_pose_gen(box, p1, "mw", z0)
        found = [next(poses) for _ in range(4)]
    assert sum(p is not None for p in found) >= 3, found


def test_a_state_that_refused_the_arm_a_stow_thrice_gives_up_at_once(http, monkeypatch) -> None:  # noqa: ANN001
    """Stow-pose calls that reach the arm and find no stow cost seconds each (at a door
    ajar, every one of them): after STOW_BUDGET of them for a box at a state, the calls
    there, for any pick pose, answer None without trying the arm again."""
    task = sample_task("stow-close", 0)
    with _streams(http, task, seed=0) as (problem, streams, z0):
        box = problem.boxes[problem.goal_stowed[0]]
        tried: list[int] = []
        monkeypatch.setattr(streams, "_reachable_stow", lambda *a: tried.append(1))
        p1 = BoxPose(box.name, box.pose, "initial")
        gen = streams.stow_pose_gen(box, p1, "mw", z0)
        out = [next(gen) for _ in range(STOW_BUDGET + 2)]
        other = BoxPose(box.name, box.pose.copy(), "table")
        out.append(next(streams.stow_pose_gen(box, other, "mw", z0)))
    assert out == [None] * (STOW_BUDGET + 3)
    assert len(tried) == STOW_BUDGET


def test_the_empty_hand_leaves_the_cavity_straight_after_a_stow(http) -> None:  # noqa: ANN001
    """Stow-Close seed 0 (door observed open 1.30 rad): after the release the empty hand
    backs out to the pre-grasp and on, straight along the slide, out of the cavity; the
    motion back to rest starts there. Planned from the pre-grasp inside the cavity, every
    motion to rest of the first stow pose failed (a start within the margin of the cloud,
    or no path out in 4.5 s) and the planner's stows at the observed state with it."""
    task = sample_task("stow-close", 0)
    with _streams(http, task, seed=0) as (problem, streams, z0):
        box = problem.boxes[problem.goal_stowed[0]]
        p1 = BoxPose(box.name, box.pose, "initial")
        out = next(streams.stow_pose_gen(box, p1, "mw", z0))
        assert out is not None
        p2 = out[0]
        place = streams._conf(box, p2, p2.grasp, z0)
        assert place is not None and place.leave is not None
        plans = streams.pick_place_gen(box, p1, p2, "mw", z0)
        motions = [next(plans) for _ in range(3)]
    assert sum(m is not None for m in motions) >= 2, motions
    for m in filter(None, motions):
        seg = dict((name, path) for name, path, _ in m[0].segments)
        assert len(seg["retreat"]) == len(place.approach) + len(place.leave) - 1
        np.testing.assert_allclose(seg["to_rest"][0], place.leave[-1])


def test_an_opening_approach_leaves_a_door_ajar_where_it_is(http) -> None:  # noqa: ANN001
    """Stow-Close-B seed 1 (door ajar, 0.67 rad): the approach to an opening push ends in a
    straight insertion into the gap between door and body, planned around the partial
    cloud. Half the approaches drawn there moved the door 0.2-0.4 rad before the push began
    (the tool came 1.6-3.3 cm into the surface decoded from z0); the stream now rejects
    those (`APPROACH_SINK`), and the approaches it yields leave the door where it was."""
    task = sample_task("stow-close-b", 1)
    problem = problem_of(task)
    with planning_streams(problem, http, PlannerConfig(seed=1)) as streams:
        gen = streams.push_gen("fully_open")(problem.object_name, streams.z0)
        pushes = [out[0] for out in (next(gen) for _ in range(6)) if out is not None][:3]
    assert len(pushes) >= 2
    for tr in pushes:
        with SceneRun(task) as run:
            before = run.door_angle()
            run.ex.follow(tr.to_start)
            assert abs(run.door_angle() - before) < 0.05


def test_a_closing_push_from_a_door_the_plan_opened_closes_it(http) -> None:  # noqa: ANN001
    """Stow-Close-B seed 2: a closing push from the state an opening push predicts is drawn
    from the encoding of that state's points (the observation with the door turned). Its
    waypoints meet the door the arm opened, and executed after the opening push it closes
    it. Drawn from the push's sampled z_T instead, 8 of 8 such pushes at seeds 0-2 passed
    the door by and left it at 1.58-1.86 rad (measured)."""
    task = sample_task("stow-close-b", 2)
    problem = problem_of(task)
    with planning_streams(problem, http, PlannerConfig(seed=2)) as streams:
        opening = next(x for x in streams.push_gen("fully_open")("mw", streams.z0) if x)
        tr1, z2 = opening
        assert z2.encoded is not None
        reading = streams.reading_of(z2)
        np.testing.assert_array_equal(reading.z[0], z2.encoded)
        tr2, _z3 = next(x for x in streams.push_gen("fully_closed")("mw", z2) if x)
    with SceneRun(task) as run:
        for body in run.built.boxes.values():  # the pushes alone: the box is set aside
            run.built.client.resetBasePositionAndOrientation(body, [1.5, 1.5, 0.5], [0, 0, 0, 1])
        for tr in (tr1, tr2):
            for path, times in ((tr.to_start, None), (tr.path, tr.times), (tr.to_rest, None)):
                run.ex.follow(path, times, settle_s=0.0)
            run.ex.settle(0.3)
            if tr is tr1:
                assert run.door_angle() > 1.4
        assert run.door_angle() < 0.2, run.door_angle()


@contextmanager
def _true_microwave(task):  # noqa: ANN001, ANN202
    """The task's true scene: (its client, the microwave's body, a point probe); closed
    after."""
    import pybullet as pb

    built = build_scene(task.scene, with_robot=True, rail_x=task.rail_x)
    c = built.client
    try:
        mw = next(b for b, n in SceneExecutor(built).names.items() if n == "microwave")
        yield c, mw, c.createCollisionShape(pb.GEOM_SPHERE, radius=1e-4)
    finally:
        c.disconnect()


def _distances_to_object(task, angle: float, points: np.ndarray) -> np.ndarray:  # noqa: ANN001
    """Each point's distance (m) to the task's true microwave with its door at `angle`."""
    with _true_microwave(task) as (c, mw, probe):
        c.resetJointState(mw, 0, angle)
        out = []
        for x in points:
            hit = c.getClosestPoints(-1, mw, 0.5, collisionShapeA=probe,
                                     collisionShapePositionA=x.tolist())  # fmt: skip
            out.append(min([abs(h[8]) for h in hit] or [0.5]))
        return np.asarray(out)


def test_a_predicted_state_is_the_observed_body_with_the_door_turned(http) -> None:  # noqa: ANN001
    """Stow-Close-B seed 1: the points standing for the state an opening push predicts are
    the observation's, the door turned about the hinge frame read from z0 to the predicted
    angle. Against the true object with the door there they lie far nearer than the surface
    decoded from the push's z_T (median 0.4 cm against 3.3 cm, measured)."""
    task = sample_task("stow-close-b", 1)
    with _streams(http, task, seed=1) as (_problem, streams, _z0):
        assert streams.articulation is not None
        cands = streams.sampler.toward_goal([streams.reading0], "fully_open", [11])[0]
        i = int(cands.preferred(1)[0])
        mu = float(cands.predicted_angle[i])
        z = np.asarray(cands.z[i][-1])
        plane = cands.plane_of(i)
        state = LatentState(z, plane=plane, predicted_angle=mu, predicted_std=0.05)
        decoded = LatentState(z, plane=plane)
        streams.surfaces([state, decoded])
    assert mu > 1.4
    rng = np.random.default_rng(0)
    angle = min(mu, WIDEST)
    near = _distances_to_object(task, angle, rng.choice(state.surface, 300, replace=False))
    far = _distances_to_object(task, angle, rng.choice(decoded.surface, 300, replace=False))
    assert np.median(near) < 0.012
    assert np.median(near) < 0.5 * np.median(far)


def test_the_arm_rests_clear_of_a_door_opened_into_its_start(http) -> None:  # noqa: ANN001
    """Stow-Close-B seed 0: the door opened wide (1.65 rad) swings into the arm at its start
    (truth: 5 mm into it). At a predicted state with the door there, the arm rests on the
    rail position nearest the start that its turned observation leaves clear, and the true
    door clears the arm there; at the observed state it rests at the start. The turned
    state carries the encoding the learned checks ask about."""
    task = sample_task("stow-close-b", 0)
    with _streams(http, task, seed=0) as (problem, streams, z0):
        state = LatentState(z0.z, predicted_angle=WIDEST, predicted_std=0.05, frame=z0.z)
        streams.surfaces([state])
        rest = streams.rest(state)
        np.testing.assert_array_equal(streams.rest(z0), problem.home)
        assert state.encoded is not None and state.encoded.shape == z0.z.shape
    assert rest[0] != problem.home[0]
    np.testing.assert_array_equal(rest[1:], problem.home[1:])
    built = build_scene(task.scene, with_robot=True, rail_x=task.rail_x)
    try:
        c, robot = built.client, built.robot
        mw = next(b for b, n in SceneExecutor(built).names.items() if n == "microwave")
        c.resetJointState(mw, 0, WIDEST)

        def gap(q: np.ndarray) -> float:
            robot.set_config(float(q[0]), q[1:])  # type: ignore[union-attr]
            return min([h[8] for h in c.getClosestPoints(robot.body, mw, 0.3)] or [0.3])  # type: ignore[union-attr]

        assert gap(problem.home) < 0.0 < gap(rest)
    finally:
        c.disconnect()


def _door_surface(task, n: int = 4000, seed: int = 0) -> np.ndarray:  # noqa: ANN001
    """Points on the true door's surface (within 5 mm of it), at its initial angle."""
    with _true_microwave(task) as (c, mw, probe):
        lo, hi = (np.asarray(v) for v in c.getAABB(mw, 0))
        out = []
        for x in np.random.default_rng(seed).uniform(lo - 0.01, hi + 0.01, (n, 3)):
            hit = c.getClosestPoints(-1, mw, 0.005, collisionShapeA=probe, linkIndexB=0,
                                     collisionShapePositionA=x.tolist())  # fmt: skip
            if hit:
                out.append(x)
        return np.asarray(out)


def test_the_observed_doors_unseen_free_end_is_an_obstacle_at_z0(http) -> None:  # noqa: ANN001
    """Close seed 4 (door open 1.07 rad): the camera misses the door's free end, and a motion
    to pick the obstacle planned around the cloud and the decoded surface swept the hand into
    it. The door's panel (its extent placed by the hinge frame) is among what motions at z0
    avoid: the true door's surface lies near it where the cloud and the decoded surface
    leave it uncovered."""
    task = sample_task("close", 4)
    with _streams(http, task, seed=4) as (_problem, streams, z0):
        decoded = streams.object_points[len(streams.reading0.cloud) :]
        seen = np.concatenate([streams.reading0.cloud, decoded])
        avoided = np.concatenate(
            [streams.reading0.cloud, decoded, streams._z0_panel.surface]  # transit_obstacles
        )

    def uncovered(points: np.ndarray) -> float:  # the door's share 3 cm or more from them
        return float(np.mean([np.min(np.linalg.norm(points - x, axis=1)) > 0.03 for x in door]))

    door = _door_surface(task)
    assert len(door) > 200
    assert uncovered(avoided) < 0.03
    assert uncovered(seen) > 2 * uncovered(avoided) + 0.02


class _KillsItsReplica(SamplerClientBase):
    """A Zenoh client whose only replica is SIGKILLed (and started again in the background)
    just before the planner's `at`-th service call."""

    def __init__(self, inner: ZenohSamplerClient, cluster: LocalCluster, at: int) -> None:
        self.inner, self.cluster, self.at, self.calls = inner, cluster, at, 0
        self.restart: threading.Thread | None = None

    def call(self, op, request, response):  # type: ignore[no-untyped-def]
        self.calls += 1
        if self.calls == self.at:
            self.cluster.kill(0)
            self.restart = threading.Thread(target=self.cluster.restart_replica, args=(0,))
            self.restart.start()
        return self.inner.call(op, request, response)


def test_a_plan_finishes_while_its_only_replica_is_restarted() -> None:
    """Close (one push) over Zenoh against one replica process of the committed checkpoint,
    SIGKILLed and started again in the middle of the plan: the client waits for the new
    replica within its deadline and the plan is the one an undisturbed plan makes."""
    task = _close_without_obstacle()
    config = ClusterConfig(replicas=1, env={"DIMSAM_WARMUP_BATCH_SIZES": "1"})
    with LocalCluster(config) as cluster:
        with ZenohSamplerClient(cluster.endpoint, timeout=240) as zen:
            calm = plan_task(problem_of(task), zen, CFG)
            faulty = _KillsItsReplica(zen, cluster, at=3)
            plan = plan_task(problem_of(task), faulty, CFG)
            assert faulty.restart is not None
            faulty.restart.join(240)
    assert faulty.calls > 3, "the plan made no service call after the restart"
    assert calm.solved and plan.solved
    assert [a.name for a in plan.actions] == [a.name for a in calm.actions]
    push = [s.path for s in plan.steps if s.label == "push"][0]
    push_calm = [s.path for s in calm.steps if s.label == "push"][0]
    assert np.allclose(push, push_calm)  # seeded: the retried requests gave the same samples
