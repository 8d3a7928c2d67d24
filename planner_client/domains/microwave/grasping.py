"""Grasps as the domain uses them: a pre-grasp configuration with its straight approach and
the straight lift of the held box (`planner_client.motion.grasp` does the geometry)."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from typing import Any

import numpy as np
import pybullet as p

from planner_client.domains.microwave.learned_collision import (
    SURFACE_SLACK,
    link_frame,
    link_points,
)
from planner_client.domains.microwave.world import Conf, KnownBox, PlanningScene
from planner_client.motion import Attachment, CollisionChecker, preserved_configuration
from planner_client.motion.grasp import (
    Grasp,
    cartesian_path,
    grasp_configs,
    hand_pose,
    object_in_hand,
    pregrasp_pose,
    sample_grasps,
)
from sim.robot.panda import EE_LINK, HOME

LIFT = 0.04  # m the held box rises off its support before it is carried
# Into the cavity the box slides: raised this little off the cavity floor, it goes in and out
# straight along the grasp's approach, so only the slide, not the carrying motion, threads
# the opening (an RRT carry into the cavity rarely found a way past the front edges)
STOW_LIFT = 0.015
SLIDE = (0.14, 0.2, 0.26)  # m slid out of the cavity, tried in turn until the box is clear
# m the box and the arm keep off the object where the slide begins (a predicted state's
# decoded surface lies ~1 cm off the observed one). Not 3 cm: a hand sliding out beside a
# door open 1.3 rad stays 2-3 cm off its panel, and 32 of 33 slides failed there (Stow-Close
# seed 0); at 2 cm 6 of 6 stow-pose calls found a stow where 1 of 6 did
SLIDE_CLEAR = 0.02
MARGIN = 0.005  # m, the hand's clearance from what it does not grasp
STOW_YAW_SPREAD = 0.8  # rad either side of reaching straight in


def grasps(
    size: np.ndarray, rng: np.random.Generator, kinds: tuple[str, ...] = ("top", "side")
) -> Iterator[Grasp]:
    return sample_grasps(size, rng, kinds)


# Into a cavity the hand reaches sideways: from above, the forearm would have to pass
# through the object's top wall.
STOW_GRASPS = ("side",)
# IK restarts for a pose inside the cavity: few arm configurations keep the forearm off the
# object's front edges and door (3 in 16 poses found one with 60 restarts, in one scene)
STOW_RESTARTS = 60


REACH_CONE = np.radians(50.0)  # a side grasp reaches in within this of straight ahead (+y)


def reaches_ahead(g: Grasp, yaw: float) -> bool:
    """Whether side grasp `g` of a box at `yaw` comes in from the robot's side: its approach
    within REACH_CONE of +y (the way the arm faces the table). Top grasps always do."""
    if g.kind == "top":
        return True
    return _ahead_angle(g, yaw) < REACH_CONE


def _ahead_angle(g: Grasp, yaw: float) -> float:
    a = np.asarray(g.approach)
    c, s = np.cos(yaw), np.sin(yaw)
    world = np.array([c * a[0] - s * a[1], s * a[0] + c * a[1]])
    return float(np.arccos(np.clip(world[1] / (np.linalg.norm(world) + 1e-12), -1, 1)))


def facing_yaw(size: np.ndarray, yaw: float) -> float:
    """The yaw, of `yaw` and its quarter turns, at which a side grasp of a box of `size`
    comes in most nearly straight ahead (+y): where a box to be stowed is best put down, so
    the grasp that stows it reaches it (a long box closes only across its narrow side)."""
    rng = np.random.default_rng(0)
    faces = list(itertools.islice(sample_grasps(size, rng, ("side",)), 8))
    if not faces:
        return yaw
    turns = [yaw + k * np.pi / 2 for k in (0, 1, -1, 2)]
    return min(turns, key=lambda y: min(_ahead_angle(g, y) for g in faces) - 1e-6 * (y == yaw))


def stow_yaws(g: Grasp) -> tuple[float, float]:
    """The yaws (world) a box held with `g` may be stowed at: a side grasp reaches into the
    cavity away from the robot (+y)."""
    if g.kind == "top":
        return (-np.pi, np.pi)
    a = np.asarray(g.approach)
    yaw = np.pi / 2 - float(np.arctan2(a[1], a[0]))
    return (yaw - STOW_YAW_SPREAD, yaw + STOW_YAW_SPREAD)


def grasp_conf(
    scene: PlanningScene,
    b: KnownBox,
    pose7: np.ndarray,
    g: Grasp,
    rng: np.random.Generator,
    obstacles: list[int],
    restarts: int = 20,
) -> Conf | None:
    """The pre-grasp configuration of `g` on box `b` at `pose7`, with its approach and the
    lift from the grasp (None when IK or a straight segment fails)."""
    panda = scene.panda
    at_initial = np.allclose(pose7, b.pose)
    gc = grasp_configs(
        panda,
        pose7,
        b.size,
        g,
        rng,
        obstacles,
        MARGIN,
        box_body=scene.boxes[b.name] if at_initial else None,
        restarts=restarts,
    )
    if gc is None:
        return None
    pos, quat = gc.grasp_pose
    lift = cartesian_path(
        panda,
        gc.q_grasp,
        np.asarray(pos) + np.array([0.0, 0.0, LIFT]),
        quat,
        obstacles=[o for o in obstacles if o != scene.table],
        margin=0.0,
        attachment=attachment(scene, b, g),
        finger=gc.finger_closed,
    )
    if lift is None:
        return None
    return Conf(gc.q_pregrasp, approach=gc.approach, lift=lift, label=f"grasp {b.name}")


def slide_out(pose7: np.ndarray, g: Grasp) -> np.ndarray:
    """The unit vector (world) a box held with `g` at `pose7` slides out of the cavity
    along: back along the grasp's approach."""
    pre, _ = pregrasp_pose(pose7, g)
    at, _ = hand_pose(pose7, g)
    d = np.asarray(pre) - np.asarray(at)
    return d / np.linalg.norm(d)


def stow_conf(
    scene: PlanningScene,
    b: KnownBox,
    pose7: np.ndarray,
    g: Grasp,
    rng: np.random.Generator,
    obstacles: list[int],
    outside: list[int],
    restarts: int = 20,
) -> Conf | None:
    """How box `b` held with side grasp `g` is stowed at `pose7` inside the cavity: the
    pre-grasp with its approach (the empty hand backs out along it after the release), the
    lift of STOW_LIFT off the floor, and the slide (`Conf.slide`, from inside the cavity out
    along the approach until the box and arm are SLIDE_CLEAR off `outside`, the obstacles the
    carrying motion avoids); its last row is where that motion ends. `obstacles`: what the
    hand and box meet in the cavity (`PlanningScene.stow_obstacles` and the rest). None
    when any part fails."""
    panda = scene.panda
    gc = grasp_configs(panda, pose7, b.size, g, rng, obstacles, MARGIN, restarts=restarts)
    if gc is None:
        return None
    att = attachment(scene, b, g)
    pos, quat = gc.grasp_pose
    up = np.asarray(pos) + np.array([0.0, 0.0, STOW_LIFT])
    lift = cartesian_path(panda, gc.q_grasp, up, quat, obstacles=obstacles, margin=0.0,
                          attachment=att, finger=gc.finger_closed)  # fmt: skip
    if lift is None:
        return None
    out = slide_out(pose7, g)
    slide = _slide_out(panda, lift[-1], up, quat, out, obstacles, outside, att, gc.finger_closed)
    if slide is None:
        return None
    # the empty hand's way out after the release: from the pre-grasp straight out the same
    # way, as the box came in; None leaves the motion to rest to start at the pre-grasp.
    # At Stow-Close seed 0 every motion to rest planned from the pre-grasp inside the cavity
    # failed (a start within the margin of the cloud, or no path out in 4.5 s)
    pre = gc.pregrasp_pose[0]
    leave = _slide_out(panda, gc.q_pregrasp, pre, quat, out, obstacles, outside, None,
                       g.finger_open)  # fmt: skip
    return Conf(gc.q_pregrasp, approach=gc.approach, lift=lift, slide=slide, leave=leave,
                label=f"stow {b.name}")  # fmt: skip


def _slide_out(  # type: ignore[no-untyped-def]
    panda, q: np.ndarray, pos: np.ndarray, quat, out: np.ndarray, obstacles: list[int],
    outside: list[int], att: Attachment | None, finger: float,
) -> np.ndarray | None:  # fmt: skip
    """A straight path of the hand (holding `att`) from q at `pos` along `out`, the first
    SLIDE distance that ends SLIDE_CLEAR off `outside`; None when none does."""
    clear = CollisionChecker(panda, outside, SLIDE_CLEAR, attachment=att)
    for dist in SLIDE:
        path = cartesian_path(panda, q, pos + dist * out, quat, obstacles=obstacles,
                              margin=0.0, attachment=att, finger=finger)  # fmt: skip
        if path is not None and clear.is_valid(path[-1]):
            return path
    return None


# The links rigid with the hand (and the push tool on it): where the hand goes, they go
HAND_LINKS = ("panda_link7", "panda_hand", "panda_leftfinger", "panda_rightfinger",
              "push_tool", "push_tool_tip")  # fmt: skip
HAND_STEPS = 6  # hand poses read along each straight segment of a stow


def hand_boxes(panda: Any, finger: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The hand's links as boxes in the grasp-target frame with the fingers at `finger`:
    (centre, half extents, rotation) each, bounding each link's surface points
    (`learned_collision.link_points`); made once per opening."""
    cache = panda.__dict__.setdefault("_hand_boxes", {})
    key = round(float(finger), 4)
    if key not in cache:
        with preserved_configuration(panda):
            pts = link_points(panda, HAND_LINKS)
            panda.set_config(0.0, HOME, finger)
            t0, r0 = link_frame(panda.client, panda.body, panda.link[EE_LINK])
            out = []
            for n in HAND_LINKS:
                t, r = link_frame(panda.client, panda.body, panda.link[n])
                local = (t + pts[n] @ r.T - t0) @ r0  # the link's points, grasp frame
                lo, hi = local.min(0), local.max(0)
                out.append(((lo + hi) / 2, (hi - lo) / 2 + SURFACE_SLACK, np.eye(3)))
        cache[key] = out
    return cache[key]


def stow_lane_clear(
    scene: PlanningScene, points: np.ndarray, b: KnownBox, pose7: np.ndarray, g: Grasp
) -> bool:
    """A cheap test, before any IK, of a stow of b at `pose7` with side grasp g against the
    object's `points` (its cavity floor left out): no point inside the hand's link boxes
    along the approach from the pre-grasp, nor inside the hand or the box as they slide
    the first SLIDE out. A door standing in front of the pose fails it in microseconds,
    where checked IK with restarts takes seconds to fail."""
    hand = hand_boxes(scene.panda, g.finger_open)
    pre, quat = pregrasp_pose(pose7, g)
    at, _ = hand_pose(pose7, g)
    rot = _rotation(quat)
    out = slide_out(pose7, g)
    up = np.array([0.0, 0.0, STOW_LIFT])
    box_rot = _rotation(pose7[3:])
    half_box = np.asarray(b.size) / 2
    for s in np.linspace(0.0, 1.0, HAND_STEPS):
        hand_at = at + s * (pre - at)
        slid = at + up + s * SLIDE[0] * out
        for centre, half, r in hand:
            for origin in (hand_at, slid):
                if _any_inside(points, origin + rot @ centre, rot @ r, half):
                    return False
        if _any_inside(points, pose7[:3] + up + s * SLIDE[0] * out, box_rot, half_box):
            return False
    return True


def _rotation(quat: np.ndarray) -> np.ndarray:
    return np.reshape(p.getMatrixFromQuaternion([float(v) for v in quat]), (3, 3))


def _any_inside(points: np.ndarray, centre: np.ndarray, rot: np.ndarray, half: np.ndarray) -> bool:
    near = points[np.all(np.abs(points - centre) <= np.linalg.norm(half), axis=1)]
    if not len(near):
        return False
    local = (near - centre) @ rot
    return bool(np.any(np.all(np.abs(local) < half, axis=1)))


def attachment(scene: PlanningScene, b: KnownBox, g: Grasp) -> Attachment:
    del scene
    return Attachment(
        in_hand=object_in_hand(g), size=tuple(float(v) for v in b.size), finger=g.finger_closed
    )


def attach_kw(att: Attachment | None) -> dict[str, Any]:
    return {} if att is None else {"attachment": att}


def held_box(att: Attachment | None) -> tuple[np.ndarray, np.ndarray, str] | None:
    """(size, pose in the grasp-target frame, that link's name) for the learned check."""
    if att is None or att.size is None:
        return None
    return np.asarray(att.size), np.asarray(att.in_hand), EE_LINK
