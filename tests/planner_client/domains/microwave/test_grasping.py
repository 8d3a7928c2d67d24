"""The stow's cheap way-in test against points, before any IK."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from planner_client.domains.microwave import grasping
from planner_client.domains.microwave.world import KnownBox, MicrowaveProblem, PlanningScene
from planner_client.motion.grasp import hand_pose, pregrasp_pose

SIZE = np.array([0.04, 0.04, 0.08])
POSE = np.array([0.0, 0.75, 0.5, 0.0, 0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def scene():  # noqa: ANN201
    cloud = np.random.default_rng(0).uniform([-0.2, 0.7, 0.45], [0.2, 1.0, 0.7], (64, 3))
    box = KnownBox("object_0", SIZE, np.array([0.3, 0.5, 0.5, 0, 0, 0, 1.0]))
    sc = PlanningScene(MicrowaveProblem([cloud], {"object_0": box}, rail_x=0.0))
    yield sc
    sc.close()


def _side_grasp():  # noqa: ANN202
    grasps = grasping.grasps(SIZE, np.random.default_rng(1), grasping.STOW_GRASPS)
    return next(g for g in itertools.islice(grasps, 16) if grasping.reaches_ahead(g, 0.0))


def test_the_way_in_is_clear_of_points_beside_it_and_blocked_by_points_on_it(scene) -> None:  # noqa: ANN001
    box = scene.problem.boxes["object_0"]
    g = _side_grasp()
    pre, _ = pregrasp_pose(POSE, g)
    at, _ = hand_pose(POSE, g)
    far = np.array([[0.5, 0.2, 0.9], [-0.5, 1.2, 0.2]])
    assert grasping.stow_lane_clear(scene, far, box, POSE, g)
    # one point where the hand passes on its approach, and one where the box slides out
    mid_approach = ((pre + at) / 2)[None]
    assert not grasping.stow_lane_clear(scene, np.concatenate([far, mid_approach]), box, POSE, g)
    out = grasping.slide_out(POSE, g)
    slid_box = (POSE[:3] + 0.07 * out + [0, 0, grasping.STOW_LIFT])[None]
    assert not grasping.stow_lane_clear(scene, np.concatenate([far, slid_box]), box, POSE, g)


def test_hand_boxes_hold_the_hand_where_the_robot_puts_it(scene) -> None:  # noqa: ANN001
    """In some configuration, each hand link's surface points, taken to the world by the
    link's pose and into the grasp target's frame, lie inside that link's hand box."""
    from planner_client.domains.microwave.learned_collision import link_frame, link_points
    from planner_client.motion import preserved_configuration
    from sim.robot.panda import EE_LINK, HOME

    panda = scene.panda
    boxes = grasping.hand_boxes(panda, 0.03)
    pts = link_points(panda, grasping.HAND_LINKS)
    with preserved_configuration(panda):
        panda.set_config(0.1, np.asarray(HOME) + 0.2, 0.03)
        t0, r0 = link_frame(panda.client, panda.body, panda.link[EE_LINK])
        for name, (centre, half, rot) in zip(grasping.HAND_LINKS, boxes, strict=True):
            t, r = link_frame(panda.client, panda.body, panda.link[name])
            local = ((t + pts[name] @ r.T - t0) @ r0 - centre) @ rot
            assert np.all(np.abs(local) <= half + 1e-6), name
            assert np.all(half < 0.15), name  # a link's own box, not the whole hand's
