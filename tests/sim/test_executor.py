"""The Panda executing pick-and-place in a built task scene under physics: a real pick
(approach, close, lift 10 cm) and place (carry, lower, release), closing on nothing, the
scene's movable boxes and its spec's JSON round trip.

The plans come from planner_client.motion in a second copy of the scene (the planner's
world), as a TAMP planner would make them; only the executor's copy is ever stepped."""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterator

import numpy as np
import pytest

from planner_client.motion import (
    MAX_GRASP_WIDTH,
    MotionConfig,
    cartesian_path,
    grasp_configs,
    place_configs,
    plan_motion,
    sample_grasps,
)
from sim.objects.assets import get_assets
from sim.robot.executor import SceneExecutor
from sim.robot.panda import HOME, RAIL_JOINT
from sim.scene import TABLE_TOP_Z, BuiltScene, SceneBox, SceneSpec, build_scene, nominal_yaw
from sim.world import get_world, yaw_quat

SIZE = (0.04, 0.05, 0.06)
BOX_XY = (0.45, 0.55)


def _spec() -> SceneSpec:
    asset = get_assets("train", 2)[1]
    la = get_world().load(asset)
    pose = (0.0, 0.92, TABLE_TOP_Z - la.bottom_local_z, *yaw_quat(nominal_yaw(la)))
    box = SceneBox(
        "object_0", SIZE, (*BOX_XY, TABLE_TOP_Z + SIZE[2] / 2, *yaw_quat(0.3)), (0.2, 0.4, 0.85, 1)
    )
    obstacle_pose = (-0.45, 0.6, TABLE_TOP_Z + 0.06, 0.0, 0.0, 0.0, 1.0)
    obstacle = SceneBox("obstacle_0", (0.06, 0.06, 0.12), obstacle_pose)
    return SceneSpec(
        asset=asset.to_dict(),
        object_pose=tuple(float(v) for v in pose),
        door_angle=0.4,
        obstacles=[obstacle],
        objects=[box],
    )


@pytest.fixture
def scenes() -> Iterator[tuple[BuiltScene, BuiltScene]]:
    """(the planner's copy, the executed copy) of one scene."""
    spec = _spec()
    plan, run = build_scene(spec, with_robot=True), build_scene(spec, with_robot=True)
    try:
        yield plan, run
    finally:
        plan.client.disconnect()
        run.client.disconnect()


def _obstacles(scene: BuiltScene, *, with_box: bool = True) -> list[int]:
    out = [scene.table, scene.microwave, scene.boxes["obstacle_0"]]
    return out + [scene.boxes["object_0"]] if with_box else out


def test_pick_lift_place_release_under_physics(scenes: tuple[BuiltScene, BuiltScene]) -> None:
    planner, run = scenes
    ex = SceneExecutor(run)
    ex.settle(0.2)  # the boxes come to rest on the table
    robot, box = planner.robot, planner.boxes["object_0"]
    assert robot is not None
    start = ex.box_pose("object_0")
    assert ex.on_table("object_0") and not ex.fallen("object_0")
    rng = np.random.default_rng(0)
    gc = None
    for g in itertools.islice(sample_grasps(SIZE, rng, kinds=("top",)), 8):
        gc = grasp_configs(robot, start, SIZE, g, rng, _obstacles(planner), 0.01, box_body=box)
        if gc is not None:
            break
    assert gc is not None
    # pick: free motion to the pre-grasp, straight approach, close, lift 10 cm
    to_pre = plan_motion(robot, ex.commanded, gc.q_pregrasp, _obstacles(planner), MotionConfig())
    assert to_pre.solved, to_pre.reason
    r = ex.follow(to_pre.path)
    assert r.touched == {} and r.max_tracking_error < 0.05
    r = ex.follow(gc.approach)
    assert r.touched == {}  # the open fingers straddle the box
    grip = ex.grasp("object_0", width=gc.grasp.width)
    assert grip.success and grip.left_contact and grip.right_contact, grip.reason
    assert grip.constraint is not None and ex.held == "object_0"
    assert grip.width_error is not None and abs(grip.width_error) < 0.005
    att = gc.attachment(size=SIZE)
    up = gc.grasp_pose[0] + [0.0, 0.0, 0.1]
    lift = cartesian_path(
        robot, gc.q_grasp, up, gc.grasp_pose[1], obstacles=_obstacles(planner, with_box=False),
        margin=0.01, attachment=att, exempt=[planner.table], exempt_distance=0.02,
        exempt_near="start",
    )  # fmt: skip
    assert lift is not None
    r = ex.follow(lift)
    lifted = ex.box_pose("object_0")
    assert lifted[2] - start[2] == pytest.approx(0.1, abs=0.01)
    assert set(r.touched["panda_leftfinger"]) == {"object_0"}
    assert set(r.touched["panda_rightfinger"]) == {"object_0"}
    assert r.unexpected == {}
    # place: carry with the box attached, lower straight down, release, retreat
    target = start.copy()
    target[0] -= 0.2
    target[2] += 0.005  # released 5 mm above the table, it drops onto it
    others = _obstacles(planner, with_box=False)
    pc = place_configs(robot, target, gc.grasp, att, rng, others, 0.01, support=planner.table)
    assert pc is not None
    carry = plan_motion(robot, ex.commanded, pc.q_preplace, others, attachment=att)
    assert carry.solved, carry.reason
    r = ex.follow(carry.path)
    assert r.held_touched == [] and r.unexpected == {}
    ex.follow(pc.approach)
    rel = ex.release()
    assert rel.box == "object_0" and rel.settled and ex.held is None
    assert rel.pose is not None
    assert np.linalg.norm(rel.pose[:2] - target[:2]) < 0.015
    assert rel.pose[2] == pytest.approx(TABLE_TOP_Z + SIZE[2] / 2, abs=0.005)
    assert ex.on_table("object_0")
    retreat = cartesian_path(
        robot, pc.q_place, pc.preplace_pose[0], pc.preplace_pose[1], obstacles=others,
        margin=0.01, exempt=[box], exempt_distance=0.05, exempt_near="start", finger=0.04,
    )  # fmt: skip
    assert retreat is not None
    ex.follow(retreat)
    ex.settle(0.3)
    assert np.linalg.norm(ex.box_pose("object_0")[:2] - target[:2]) < 0.015


def test_closing_on_nothing_attaches_nothing(scenes: tuple[BuiltScene, BuiltScene]) -> None:
    _, run = scenes
    ex = SceneExecutor(run)
    before = ex.box_pose("object_0")
    res = ex.grasp("object_0")
    assert not res.success and res.constraint is None and ex.held is None
    assert not res.left_contact and not res.right_contact
    assert res.reason == "neither finger touches it"
    assert res.opening < 0.005  # the fingers closed all the way
    assert run.client.getNumConstraints() == 0
    rel = ex.release()
    assert rel.box is None and min(ex.fingers()) > 0.035
    np.testing.assert_allclose(ex.box_pose("object_0")[:3], before[:3], atol=1e-3)


def test_executor_state_and_checks(scenes: tuple[BuiltScene, BuiltScene]) -> None:
    _, run = scenes
    ex = SceneExecutor(run)
    assert ex.door_angle() == pytest.approx(0.4, abs=1e-6)
    np.testing.assert_allclose(ex.config(), [0.0, *HOME], atol=1e-9)
    assert ex.fingers() == pytest.approx((0.04, 0.04))
    r = ex.settle(0.25)
    assert r.sim_steps == 60 and len(r.door_trace) == 60
    assert abs(r.door_trace[-1] - 0.4) < 0.01  # the friction motor holds the passive door
    far = np.tile(ex.commanded + 0.2, (2, 1))
    with pytest.raises(ValueError, match="commanded configuration"):
        ex.follow(far)
    with pytest.raises(ValueError, match="path must have shape"):
        ex.follow(np.zeros((3, 7)))
    with pytest.raises(KeyError, match="no box named"):
        ex.box_pose("nothing")
    c, box = run.client, run.boxes["object_0"]
    c.resetBasePositionAndOrientation(box, [0.45, 0.3, 0.2], [0, 0, 0, 1])  # off the table
    assert ex.fallen("object_0") and not ex.on_table("object_0")


def test_scene_boxes_are_movable_and_the_spec_round_trips() -> None:
    spec = _spec()
    assert spec.box("object_0").mass == 0.2 and spec.box("obstacle_0").mass == 0.5
    d = json.loads(json.dumps(spec.to_dict()))
    assert SceneSpec.from_dict(d) == spec
    for b in d["objects"] + d["obstacles"]:  # a spec written before mass / friction existed
        del b["mass"], b["friction"]
    assert SceneSpec.from_dict(d) == spec
    built = build_scene(spec, with_robot=True, rail_x=0.3)
    try:
        c = built.client
        for name, mass in (("object_0", 0.2), ("obstacle_0", 0.5)):
            info = c.getDynamicsInfo(built.boxes[name], -1)
            assert info[0] == pytest.approx(mass) and info[1] == pytest.approx(0.8)
        assert built.robot is not None
        assert built.robot.get_joint(RAIL_JOINT) == pytest.approx(0.3)
        with pytest.raises(ValueError, match="mass"):
            SceneBox("b", (0.1, 0.1, 0.1), (0, 0, 0, 0, 0, 0, 1), mass=-1.0)
        assert built.robot.get_joint("panda_finger_joint1") == pytest.approx(0.04)  # open
    finally:
        built.client.disconnect()


def _seeded_box_scene(seed: int) -> tuple[SceneSpec, tuple[float, float, float]]:
    """The default scene with the object replaced by a random 3-8 cm box at a random yaw,
    beside the microwave and within the arm's reach."""
    rng = np.random.default_rng(seed)
    spec = _spec()
    size = tuple(float(v) for v in rng.uniform([0.03, 0.03, 0.04], [0.08, 0.08, 0.1]))
    x = float(rng.choice([-1, 1]) * rng.uniform(0.35, 0.6))
    pose = (x, float(rng.uniform(0.52, 0.6)), TABLE_TOP_Z + size[2] / 2)
    quat = tuple(float(v) for v in yaw_quat(float(rng.uniform(-3, 3))))
    spec.objects = [SceneBox("object_0", size, pose + quat)]  # type: ignore[arg-type]
    spec.obstacles = []
    return spec, size  # type: ignore[return-value]


@pytest.mark.slow
def test_pick_and_place_success_over_seeded_boxes() -> None:
    """20 seeded boxes, top and side grasps: every box that fits the hand is picked (both
    fingers, lifted 10 cm) and placed 15 cm along the table (released within 1.5 cm of the
    target, resting on the table), one miss of each allowed."""
    picked = placed = fit = 0
    for seed in range(20):
        spec, size = _seeded_box_scene(seed)
        if min(size[:2]) > MAX_GRASP_WIDTH:  # wider than the hand opens, either way
            assert next(sample_grasps(size, np.random.default_rng(seed)), None) is None
            continue
        fit += 1
        planner, run = build_scene(spec, with_robot=True), build_scene(spec, with_robot=True)
        try:
            ok_pick, ok_place = _pick_and_place(planner, run, size, seed)
        finally:
            planner.client.disconnect()
            run.client.disconnect()
        picked += ok_pick
        placed += ok_place
    assert picked >= fit - 1 and placed >= fit - 2, (fit, picked, placed)


def _pick_and_place(
    planner: BuiltScene, run: BuiltScene, size: tuple[float, float, float], seed: int
) -> tuple[bool, bool]:
    ex = SceneExecutor(run)
    ex.settle(0.2)
    robot, box = planner.robot, planner.boxes["object_0"]
    assert robot is not None
    rng = np.random.default_rng(seed)
    start = ex.box_pose("object_0")
    others = [planner.table, planner.microwave]
    gc = None
    for g in itertools.islice(sample_grasps(size, rng), 12):
        gc = grasp_configs(robot, start, size, g, rng, [*others, box], 0.01, box_body=box)
        if gc is not None:
            break
    if gc is None:
        return False, False
    cfg = MotionConfig(seed=seed)
    to_pre = plan_motion(robot, ex.commanded, gc.q_pregrasp, [*others, box], cfg)
    if not to_pre.solved:
        return False, False
    ex.follow(to_pre.path)
    ex.follow(gc.approach)
    att = gc.attachment(size=size)
    lift = cartesian_path(
        robot, gc.q_grasp, gc.grasp_pose[0] + [0, 0, 0.1], gc.grasp_pose[1], obstacles=others,
        margin=0.01, attachment=att, exempt=[planner.table], exempt_distance=0.02,
        exempt_near="start",
    )  # fmt: skip
    if not ex.grasp("object_0", width=gc.grasp.width).success or lift is None:
        return False, False
    ex.follow(lift)
    if ex.box_pose("object_0")[2] - start[2] < 0.09:
        return False, False
    target = start.copy()
    target[0] += -0.15 if start[0] > 0 else 0.15
    target[2] += 0.005
    pc = place_configs(robot, target, gc.grasp, att, rng, others, 0.01, support=planner.table)
    if pc is None:
        return True, False
    carry = plan_motion(robot, ex.commanded, pc.q_preplace, others, attachment=att)
    if not carry.solved:
        return True, False
    ex.follow(carry.path)
    ex.follow(pc.approach)
    rel = ex.release()
    assert rel.pose is not None
    near = float(np.linalg.norm(rel.pose[:2] - pc.box_pose[:2])) < 0.015
    return True, bool(near and ex.on_table("object_0"))
