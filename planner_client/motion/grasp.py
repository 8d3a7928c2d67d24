"""Grasps of boxes of known size and pose for the Panda hand, and the checked configurations
that reach them: pre-grasp, a straight Cartesian approach, grasp; place and lift likewise.

Frames. A grasp is the pose of the grasp-target frame (`panda_grasptarget`, between the
fingertips) in the box frame (the box's centre, its axes along the box's edges). In that
frame, z points along the fingers (the way the hand moves onto the box), y is the closing
axis (the fingers move along +-y), x = y cross z is the free axis along which the fingers
can slide over the box's faces. A box's pose is 7 numbers: xyz of its centre (m) and its
quaternion xyzw, world frame.

Only the planner's knowledge is used: the box's size and pose. The hand's dimensions below
were measured from the collision meshes of pybullet_data's Panda.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from planner_client.motion.collision import (
    DOF,
    Attachment,
    CollisionChecker,
    _matrix_quat,
    _pose_matrix,
    preserved_configuration,
)
from planner_client.motion.ik import orientation_error, solve_ik
from planner_client.motion.planner import interpolate_path
from sim.robot.panda import EE_LINK, FINGER_JOINTS, Panda

__all__ = [
    "GRASP_KINDS",
    "HAND_MAX_OPENING",
    "MAX_GRASP_WIDTH",
    "WIDTH_MARGIN",
    "Grasp",
    "GraspConfs",
    "PlaceConfs",
    "cartesian_path",
    "grasp_configs",
    "hand_pose",
    "object_in_hand",
    "place_configs",
    "pregrasp_pose",
    "sample_grasps",
]

GRASP_KINDS = ("top", "side")
HAND_MAX_OPENING = 0.08  # m between the fingers, both at their 0.04 m limit
WIDTH_MARGIN = 0.01  # the approach opens this much wider than the box (5 mm a side)
MAX_GRASP_WIDTH = HAND_MAX_OPENING - WIDTH_MARGIN
# Hand geometry in the grasp-target frame (collision meshes, their 4 mm AABB padding removed).
FINGERTIP_AHEAD = 0.007  # the fingertips reach this far past the grasp target along z
PALM_BEHIND = 0.039  # the palm's face is this far behind the grasp target
FINGER_HALF_THICKNESS = 0.0105  # a finger's half extent along the free axis x
PALM_CLEARANCE = 0.01  # keep the palm this far off the face the hand comes through
DEFAULT_PREGRASP = 0.08  # m back along the approach


@dataclass(frozen=True)
class Grasp:
    """One way for the hand to hold a box.

    kind: "top" (fingers pointing down, box frame -z) or "side" (horizontal approach
        through one of the four side faces, fingers closing horizontally).
    position: grasp-target origin in the box frame (m).
    quaternion: grasp-target orientation in the box frame, xyzw.
    width: the box's extent between the fingers (m): the opening at contact.
    approach: unit vector, box frame: the hand's direction of motion onto the box (the
        grasp frame's z axis).
    pregrasp_offset: how far back along the approach the pre-grasp is (m).
    """

    kind: str
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    width: float
    approach: tuple[float, float, float]
    pregrasp_offset: float = DEFAULT_PREGRASP

    @property
    def matrix(self) -> np.ndarray:
        """4x4 pose of the grasp-target frame in the box frame."""
        return _pose_matrix(self.position, self.quaternion)

    @property
    def finger_open(self) -> float:
        """Opening per finger (m, joint value) for the approach: width + WIDTH_MARGIN."""
        return min(HAND_MAX_OPENING, self.width + WIDTH_MARGIN) / 2

    @property
    def finger_closed(self) -> float:
        """Opening per finger (m, joint value) at contact with the box: width / 2."""
        return self.width / 2


def _depth(position: np.ndarray, approach: np.ndarray, half_along: float | np.ndarray) -> float:
    return float(np.dot(position, approach) + np.max(half_along))


def _box_size(size: Sequence[float] | np.ndarray) -> np.ndarray:
    arr = np.asarray(size, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"size must be 3 positive extents (m), got {size!r}")
    return arr


def _box_pose(pose: Sequence[float] | np.ndarray) -> np.ndarray:
    arr = np.asarray(pose, dtype=np.float64)
    if arr.shape != (7,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"box pose must be 7 finite numbers (xyz, quat xyzw), got {pose!r}")
    if np.linalg.norm(arr[3:]) < 1e-9:
        raise ValueError("box pose quaternion has zero norm")
    return arr


def _frame(y: np.ndarray, z: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion of the frame with closing axis `y` and approach `z` (x = y cross z)."""
    return _matrix_quat(np.stack([np.cross(y, z), y, z], axis=1))


def _candidates(size: np.ndarray, kinds: Sequence[str]) -> list[tuple[str, int, int, int, int]]:
    """Discrete grasp choices (kind, closing axis, its sign, face axis, face sign)."""
    out: list[tuple[str, int, int, int, int]] = []
    if "top" in kinds:
        for a in (0, 1):
            if size[a] <= MAX_GRASP_WIDTH:
                out += [("top", a, s, 2, 1) for s in (1, -1)]
    if "side" in kinds:
        for face in (0, 1):
            close = 1 - face
            if size[close] <= MAX_GRASP_WIDTH:
                out += [("side", close, s, face, n) for n in (1, -1) for s in (1, -1)]
    return out


def _top_grasp(
    size: np.ndarray, close: int, sign: int, rng: np.random.Generator, offset: float
) -> Grasp | None:
    h = size[2]
    free = 1 - close
    # the palm stays PALM_CLEARANCE above the top, the fingertips 1.2 cm above the bottom
    # (the table's margin), and the pads cover at least a few millimetres of the box
    d_hi = min(PALM_BEHIND - PALM_CLEARANCE, h - FINGERTIP_AHEAD - 0.012)
    if d_hi < 0.004:
        return None
    d_lo = min(0.012, d_hi)
    depth = float(rng.uniform(d_lo, d_hi))
    slide = max(0.0, min(0.01, size[free] / 2 - FINGER_HALF_THICKNESS - 0.003))
    pos = np.zeros(3)
    pos[free] = rng.uniform(-slide, slide)
    pos[2] = h / 2 - depth
    y = np.zeros(3)
    y[close] = sign
    z = np.array([0.0, 0.0, -1.0])
    return Grasp("top", _tuple3(pos), _frame(y, z), float(size[close]), _tuple3(z), offset)


def _side_grasp(
    size: np.ndarray,
    close: int,
    sign: int,
    face: int,
    normal: int,
    rng: np.random.Generator,
    offset: float,
) -> Grasp | None:
    h = size[2]
    along = size[face]
    depth = float(np.clip(0.5 * along, 0.008, PALM_BEHIND - PALM_CLEARANCE))
    depth = min(depth, along - 0.002)
    # as high as the fingers fit below the top: the palm, 3.2 cm either side of the grasp
    # axis vertically, then clears the table for boxes from about 6 cm tall
    top = h / 2 - FINGER_HALF_THICKNESS - 0.002
    low = max(-h / 2 + FINGER_HALF_THICKNESS, top - 0.008)
    if top < low:
        return None
    pos = np.zeros(3)
    pos[2] = rng.uniform(low, top)
    pos[face] = normal * (along / 2 - depth)
    y = np.zeros(3)
    y[close] = sign
    z = np.zeros(3)
    z[face] = -normal  # into the face whose outward normal is normal * e_face
    return Grasp("side", _tuple3(pos), _frame(y, z), float(size[close]), _tuple3(z), offset)


def _tuple3(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def sample_grasps(
    size: Sequence[float] | np.ndarray,
    rng: np.random.Generator,
    kinds: Sequence[str] = GRASP_KINDS,
    pregrasp_offset: float = DEFAULT_PREGRASP,
) -> Iterator[Grasp]:
    """An endless, seeded stream of grasps of a box with full extents `size` (m, box frame).

    Top grasps close across a horizontal side no wider than MAX_GRASP_WIDTH (either side
    when both fit), each in both half turns about the vertical; side grasps come through
    one of the four side faces and close across the other horizontal side. Each round
    visits every discrete choice once, in an order drawn from `rng`, with fresh random
    offsets along the free axis (top: +-1 cm along the box, side: up to 8 mm in height) and
    in depth. The stream is empty when no choice fits (a box wider than the hand opens);
    take what you need with `itertools.islice`. The box frame's z axis is taken as up: a
    "top" grasp comes down along box -z.
    """
    sz = _box_size(size)
    bad = [k for k in kinds if k not in GRASP_KINDS]
    if bad or not kinds:
        raise ValueError(f"kinds must be a non-empty subset of {GRASP_KINDS}, got {kinds!r}")
    if not (math.isfinite(pregrasp_offset) and pregrasp_offset >= 0):
        raise ValueError(f"pregrasp_offset must be a finite number >= 0, got {pregrasp_offset}")
    choices = _candidates(sz, kinds)
    while choices:
        produced = 0
        for i in rng.permutation(len(choices)):
            kind, close, sign, face, normal = choices[int(i)]
            if kind == "top":
                g = _top_grasp(sz, close, sign, rng, pregrasp_offset)
            else:
                g = _side_grasp(sz, close, sign, face, normal, rng, pregrasp_offset)
            if g is not None:
                produced += 1
                yield g
        if produced == 0:
            return  # every choice fits the width but not the height: nothing to offer


def hand_pose(
    box_pose7: Sequence[float] | np.ndarray, grasp: Grasp
) -> tuple[np.ndarray, np.ndarray]:
    """World pose (position m, quaternion xyzw) of the grasp target holding the box at
    `box_pose7` with `grasp`."""
    b = _box_pose(box_pose7)
    t = _pose_matrix(b[:3], b[3:]) @ grasp.matrix
    return t[:3, 3].copy(), np.asarray(_matrix_quat(t[:3, :3]))


def pregrasp_pose(
    box_pose7: Sequence[float] | np.ndarray, grasp: Grasp
) -> tuple[np.ndarray, np.ndarray]:
    """World pose of the grasp target `grasp.pregrasp_offset` back along the approach."""
    b = _box_pose(box_pose7)
    pos, quat = hand_pose(b, grasp)
    rot = _pose_matrix(b[:3], b[3:])[:3, :3]
    return pos - grasp.pregrasp_offset * (rot @ np.asarray(grasp.approach)), quat


def object_in_hand(grasp: Grasp) -> np.ndarray:
    """4x4 pose of the box (its centre frame) in the grasp-target frame while held."""
    return np.linalg.inv(grasp.matrix)


@dataclass
class GraspConfs:
    """Checked configurations for one grasp of one box; configurations are [rail, 7 arm
    joints], to be executed with the fingers open at `finger_open` per finger.

    q_pregrasp: the grasp target at `pregrasp_pose`, `margin` clear of every obstacle and
        of the box.
    q_grasp: the grasp target at `hand_pose` (fingers around the box, not touching it).
    approach: [n, 8] joint path from q_pregrasp to q_grasp whose grasp target stays within
        `max_deviation` of the straight line between the two poses (forward kinematics
        checked every 0.01 rad / m); rows are collision-free, the box only contact-only in
        the last `exempt_distance` of the line.
    finger_open / finger_closed: per-finger joint values (m) for the approach / at contact.
    """

    grasp: Grasp
    q_pregrasp: np.ndarray
    q_grasp: np.ndarray
    approach: np.ndarray
    finger_open: float
    finger_closed: float
    pregrasp_pose: tuple[np.ndarray, np.ndarray]
    grasp_pose: tuple[np.ndarray, np.ndarray]

    def attachment(
        self, size: Sequence[float] | None = None, body: int | None = None
    ) -> Attachment:
        """The box held with this grasp, for `plan_motion(..., attachment=...)`: give the
        box's `size` (a collision box is made) or the `body` that models it."""
        return Attachment(
            in_hand=object_in_hand(self.grasp),
            size=None if size is None else tuple(float(v) for v in size),  # type: ignore[arg-type]
            body=body,
            finger=self.finger_closed,
        )


@dataclass
class PlaceConfs:
    """Checked configurations to put a held box down at a target pose.

    q_preplace: the grasp target `offset` along `retreat` (world) from the place pose, the
        arm and the held box `margin` clear of every obstacle and the support.
    q_place: the held box at `box_pose`.
    approach: [n, 8] straight Cartesian path from q_preplace to q_place (as in
        `GraspConfs.approach`); the support is contact-only in its last `exempt_distance`.
    """

    q_preplace: np.ndarray
    q_place: np.ndarray
    approach: np.ndarray
    preplace_pose: tuple[np.ndarray, np.ndarray]
    place_pose: tuple[np.ndarray, np.ndarray]
    box_pose: np.ndarray  # 7, world: where the box goes (the target, or it turned half a turn)


def _ee_pose(panda: Panda) -> tuple[np.ndarray, np.ndarray]:
    st = panda.client.getLinkState(panda.body, panda.link[EE_LINK], computeForwardKinematics=True)
    return np.asarray(st[4]), np.asarray(st[5])


def _segment_distance(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    den = float(np.dot(ab, ab))
    t = 0.0 if den == 0 else float(np.clip(np.dot(x - a, ab) / den, 0.0, 1.0))
    return float(np.linalg.norm(x - (a + t * ab)))


def _set_fingers(panda: Panda, opening: float | None) -> None:
    if opening is not None:
        for n in FINGER_JOINTS:
            panda.client.resetJointState(panda.body, panda.joint[n], float(opening))


def cartesian_path(
    panda: Panda,
    q_start: Sequence[float] | np.ndarray,
    pos: Sequence[float] | np.ndarray,
    orn: Sequence[float] | np.ndarray,
    *,
    obstacles: Iterable[int] = (),
    margin: float = 0.0,
    attachment: Attachment | None = None,
    exempt: Iterable[int] = (),
    exempt_distance: float = 0.0,
    exempt_near: Literal["start", "end"] = "end",
    finger: float | None = None,
    step: float = 0.01,
    max_deviation: float = 0.005,
    orn_tol: float = 0.05,
    resolution: float = 0.01,
    max_joint_step: float = 0.3,
) -> np.ndarray | None:
    """A joint path [n, 8] from `q_start` that moves the grasp target in a straight line to
    `pos` at the fixed orientation `orn` (xyzw), or None.

    IK is chained every `step` metres along the line, each solve starting from the last
    answer, so the path stays on one branch; the joint path is then interpolated at
    `resolution` and every row is checked: forward kinematics within `max_deviation` (m) of
    the line and `orn_tol` (rad) of `orn`, no self-collision, `margin` clear of `obstacles`
    (and, with `attachment`, the held object too). The `exempt` bodies get the margin too,
    except within `exempt_distance` (m, along the line) of its start or end
    (`exempt_near`), where they may be touched but not penetrated (more than 1 mm): the box
    the fingers close around, the table a held box is put on or lifted off. `finger`, when
    given, is the opening per finger held during the checks (else the attachment's, else
    the fingers stay as they are). The robot's configuration is restored.
    """
    if not (step > 0 and max_deviation > 0 and resolution > 0 and exempt_distance >= 0):
        raise ValueError("step, max_deviation and resolution must be > 0, exempt_distance >= 0")
    if exempt_near not in ("start", "end"):
        raise ValueError(f"exempt_near must be 'start' or 'end', got {exempt_near!r}")
    q0 = np.asarray(q_start, dtype=np.float64)
    if q0.shape != (DOF,) or not np.all(np.isfinite(q0)):
        raise ValueError(f"q_start must be {DOF} finite numbers, got {q_start!r}")
    goal = np.asarray(pos, dtype=np.float64)
    quat = np.asarray(orn, dtype=np.float64)
    quat = quat / np.linalg.norm(quat)
    ex = tuple(int(e) for e in exempt)
    obs = tuple(int(o) for o in obstacles if int(o) not in ex)
    full = CollisionChecker(panda, (*obs, *ex), margin, attachment)
    near = CollisionChecker(panda, obs, margin, attachment, contact_only=ex)
    no_draws = np.random.default_rng(0)  # restarts=1: solve_ik never draws from it
    try:
        with preserved_configuration(panda):
            _set_fingers(panda, finger)
            full.set(q0)
            start, start_orn = _ee_pose(panda)
            if orientation_error(start_orn, quat) > orn_tol:
                return None  # the line keeps one orientation, and q_start is not at it
            n = max(1, math.ceil(float(np.linalg.norm(goal - start)) / step))
            qs = [q0]
            for i in range(1, n + 1):
                target = start + (goal - start) * (i / n)
                full.set(qs[-1])
                q = solve_ik(
                    panda, target, quat, rng=no_draws, restarts=1, pos_tol=0.002, orn_tol=orn_tol
                )
                if q is None or float(np.max(np.abs(q - qs[-1]))) > max_joint_step:
                    return None
                qs.append(q)
            path = interpolate_path(np.stack(qs), resolution)
            for q in path:
                full.set(q)
                x, o = _ee_pose(panda)
                if _segment_distance(x, start, goal) > max_deviation:
                    return None
                if orientation_error(o, quat) > orn_tol:
                    return None
                ref = start if exempt_near == "start" else goal
                close = float(np.linalg.norm(x - ref)) <= exempt_distance
                if not (near if close else full).is_valid(q):
                    return None
            return path
    finally:
        full.close()
        near.close()


def grasp_configs(
    panda: Panda,
    box_pose7: Sequence[float] | np.ndarray,
    size: Sequence[float] | np.ndarray,
    grasp: Grasp,
    rng: np.random.Generator,
    obstacles: Iterable[int] = (),
    margin: float = 0.01,
    *,
    box_body: int | None = None,
    restarts: int = 20,
    exempt_distance: float | None = None,
    max_deviation: float = 0.005,
) -> GraspConfs | None:
    """Pre-grasp, approach and grasp configurations for `grasp` of the box at `box_pose7`
    (full extents `size`), or None.

    The pre-grasp comes from checked IK (`restarts` attempts drawn from `rng`), `margin`
    clear of `obstacles` and the box; the approach is a `cartesian_path` from it to the
    grasp pose, so the grasp is seeded from the pre-grasp and close to it. `box_body`, the
    box's body id in the robot's client (listed in `obstacles` or not), is checked with the
    margin except within `exempt_distance` of the grasp pose (by default: how deep the
    fingers go past the face, + 7 mm fingertips + margin + 1 cm), where it may be touched
    but not penetrated. The fingers are held open at `grasp.finger_open` during the checks;
    the robot's configuration is restored.
    """
    b = _box_pose(box_pose7)
    sz = _box_size(size)
    if grasp.width > MAX_GRASP_WIDTH + 1e-9:
        return None
    obs = tuple(int(o) for o in obstacles)
    box_ids = () if box_body is None else (int(box_body),)
    others = tuple(o for o in obs if o not in box_ids)
    pre_pos, quat = pregrasp_pose(b, grasp)
    g_pos, _ = hand_pose(b, grasp)
    if exempt_distance is None:
        half_along = 0.5 * float(np.abs(np.asarray(grasp.approach)) @ sz)
        depth = _depth(np.asarray(grasp.position), np.asarray(grasp.approach), half_along)
        exempt_distance = max(0.0, depth) + FINGERTIP_AHEAD + margin + 0.01
    with preserved_configuration(panda):
        _set_fingers(panda, grasp.finger_open)
        q_pre = solve_ik(
            panda,
            pre_pos,
            quat,
            rng=rng,
            restarts=restarts,
            obstacles=(*others, *box_ids),
            margin=margin,
        )
        if q_pre is None:
            return None
        path = cartesian_path(
            panda,
            q_pre,
            g_pos,
            quat,
            obstacles=others,
            margin=margin,
            exempt=box_ids,
            exempt_distance=exempt_distance,
            exempt_near="end",
            finger=grasp.finger_open,
            max_deviation=max_deviation,
        )
    if path is None:
        return None
    return GraspConfs(
        grasp=grasp,
        q_pregrasp=q_pre,
        q_grasp=path[-1].copy(),
        approach=path,
        finger_open=grasp.finger_open,
        finger_closed=grasp.finger_closed,
        pregrasp_pose=(pre_pos, quat),
        grasp_pose=(g_pos, quat),
    )


def place_configs(
    panda: Panda,
    box_pose7: Sequence[float] | np.ndarray,
    grasp: Grasp,
    attachment: Attachment,
    rng: np.random.Generator,
    obstacles: Iterable[int] = (),
    margin: float = 0.01,
    *,
    support: int | None = None,
    retreat: Sequence[float] = (0.0, 0.0, 1.0),
    offset: float = 0.1,
    restarts: int = 20,
    tries: int = 5,
    exempt_distance: float | None = None,
    max_deviation: float = 0.005,
    flip: bool = True,
) -> PlaceConfs | None:
    """Configurations to put the box held with `grasp` (`attachment`) down at `box_pose7`,
    coming in along -`retreat` (world, default straight down) from `offset` metres away,
    or None.

    The pre-place comes from checked IK (up to `tries` answers of `restarts` attempts each,
    until one where the held box too keeps `margin` from `obstacles` and `support`); the
    approach is a `cartesian_path` on which `support` (the table, the microwave) is
    contact-only within `exempt_distance` of the place pose (default margin + 1 cm). Put
    the box a few millimetres above its support: it drops onto it on release. With `flip`,
    the target turned half a turn about the box's z axis (the same space filled) is tried
    when the target itself fails; `PlaceConfs.box_pose` says which one was used.
    """
    b = _box_pose(box_pose7)
    r = np.asarray(retreat, dtype=np.float64)
    if r.shape != (3,) or not np.all(np.isfinite(r)) or np.linalg.norm(r) < 1e-9:
        raise ValueError(f"retreat must be a non-zero 3-vector, got {retreat!r}")
    r = r / np.linalg.norm(r)
    sup = () if support is None else (int(support),)
    obs = tuple(int(o) for o in obstacles if int(o) not in sup)
    if exempt_distance is None:
        exempt_distance = margin + 0.01
    targets = [b]
    if flip:
        # a box turned half a turn about its own z axis fills the same space, with the hand
        # (and the push tool on its side) the other way round
        t = _pose_matrix(b[:3], b[3:]) @ np.diag([-1.0, -1.0, 1.0, 1.0])
        targets.append(np.r_[b[:3], _matrix_quat(t[:3, :3])])
    for target in targets:
        found = _place_at(
            panda, target, grasp, attachment, rng, obs, sup, margin, r, offset, restarts, tries,
            exempt_distance, max_deviation,
        )  # fmt: skip
        if found is not None:
            return found
    return None


def _place_at(
    panda: Panda,
    b: np.ndarray,
    grasp: Grasp,
    attachment: Attachment,
    rng: np.random.Generator,
    obs: tuple[int, ...],
    sup: tuple[int, ...],
    margin: float,
    r: np.ndarray,
    offset: float,
    restarts: int,
    tries: int,
    exempt_distance: float,
    max_deviation: float,
) -> PlaceConfs | None:
    g_pos, quat = hand_pose(b, grasp)
    pre_pos = g_pos + offset * r
    with preserved_configuration(panda):
        _set_fingers(panda, attachment.finger)
        with CollisionChecker(panda, (*obs, *sup), margin, attachment) as checker:
            q_pre = None
            for _ in range(tries):
                q = solve_ik(
                    panda,
                    pre_pos,
                    quat,
                    rng=rng,
                    restarts=restarts,
                    obstacles=(*obs, *sup),
                    margin=margin,
                )
                if q is not None and checker.is_valid(q):
                    q_pre = q
                    break
        if q_pre is None:
            return None
        path = cartesian_path(
            panda,
            q_pre,
            g_pos,
            quat,
            obstacles=obs,
            margin=margin,
            attachment=attachment,
            exempt=sup,
            exempt_distance=exempt_distance,
            exempt_near="end",
            max_deviation=max_deviation,
        )
    if path is None:
        return None
    return PlaceConfs(
        q_preplace=q_pre,
        q_place=path[-1].copy(),
        approach=path,
        preplace_pose=(pre_pos, quat),
        place_pose=(g_pos, quat),
        box_pose=b.copy(),
    )
