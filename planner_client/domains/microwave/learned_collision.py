"""The learned PairwiseCollision as the planner uses it: the object at a latent state against
boxes, one batched service call per question.

Two kinds of question:
- Unsafe(o, z): the object at each sampled state z_t of a push, or at the state a box is
  placed in, against a known box.
- The arm against a predicted state: each link of the Panda (and the push tool, and a held
  box) approximated by its bounding box, at rows along a joint path, all against the state
  in one call. The paper approximates the links the same way. The model takes upright boxes
  (x, y, z, yaw, extents), so a link's box is the tightest upright box (over a few yaws)
  around points of its true surface, a held box its own extents and yaw.

A state drawn from the mirrored reading (`LatentState.plane`) is the mirror image of the
object: the boxes are reflected through the plane before the query, which is exact. A
state whose points are the observation with the door turned is asked about by their
encoding (`LatentState.encoded`), in the world's frame (decision 0030).

Broad phase: the model was trained on boxes near the object, and far from it its answers
mean nothing (boxes half a metre away came out at p ~ 1). So a box is asked about only when
it comes within `BROAD_PHASE` of the points standing for the object at that state (the
observed cloud, or the surface decoded from the latent); farther ones are clear. A push's
states are one question (`push_states_hit_box`): the door sweeps through the space between
them, so a box within `PUSH_BROAD_PHASE` of any of its states is asked about at all of them
(docs/decisions/0028-push-broad-phase-over-the-sweep.md).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pybullet as p

from planner_client.domains.microwave.world import KnownBox, LatentState
from shared_schemas.client import SamplerClientBase
from sim.robot.panda import ARM_JOINTS, Panda

# links far from the object (the rail and the base) never reach it; the rest are checked
CHECKED_LINKS = (
    "panda_link3",
    "panda_link4",
    "panda_link5",
    "panda_link6",
    "panda_link7",
    "panda_hand",
    "panda_leftfinger",
    "panda_rightfinger",
)
THRESHOLD = 0.5  # collision when the model's probability exceeds this
BROAD_PHASE = 0.06  # m: boxes farther than this from the state's points are clear
PUSH_BROAD_PHASE = 0.04  # m: boxes farther than this from every state of a push are clear
MAX_QUERIES = 4096  # the service's default limit of one collision request


def upright(pose7: np.ndarray) -> np.ndarray:
    """(x, y, z, yaw) of a box pose xyz + quat xyzw (assumed upright)."""
    x, y, z, w = pose7[3:]
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.array([pose7[0], pose7[1], pose7[2], yaw])


def reflect(poses: np.ndarray, plane: float | None) -> np.ndarray:
    """Box poses [B, 4] reflected through the plane x = `plane` (a box is symmetric under a
    half turn, so its yaw becomes -yaw)."""
    if plane is None:
        return poses
    out = np.array(poses, dtype=np.float64, copy=True)
    out[:, 0] = 2 * plane - out[:, 0]
    out[:, 3] = -out[:, 3]
    return out


def near(points: np.ndarray, pose: np.ndarray, size: np.ndarray, margin: float) -> bool:
    """Whether any of `points` [N, 3] lies inside the upright box (x, y, z, yaw; extents)
    grown by `margin`."""
    d = np.asarray(points, dtype=np.float64) - pose[:3]
    c, s = np.cos(pose[3]), np.sin(pose[3])
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], 1)
    return bool(np.any(np.all(np.abs(local) <= np.asarray(size) / 2 + margin, axis=1)))


def probabilities(
    client: SamplerClientBase,
    states: Sequence[LatentState],
    poses: np.ndarray,
    sizes: np.ndarray,
) -> np.ndarray:
    """P(collision) [B] of states[i] against box i (pose [B, 4] world, size [B, 3]); boxes
    outside the broad phase of a state with known points get 0 without a query."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4)
    sizes = np.asarray(sizes, dtype=np.float64).reshape(-1, 3)
    if len(states) != len(poses) or len(poses) != len(sizes):
        raise ValueError(f"{len(states)} states, {len(poses)} poses, {len(sizes)} sizes")
    out = np.zeros(len(poses))
    ask = [
        i
        for i, s in enumerate(states)
        if _points(s) is None or near(_points(s), poses[i], sizes[i], BROAD_PHASE)
    ]
    if ask:
        out[ask] = _query(client, [states[i] for i in ask], poses[ask], sizes[ask])
    return out


def _points(s: LatentState) -> np.ndarray | None:
    return s.extent if s.extent is not None else s.surface


def _asked(s: LatentState) -> tuple[np.ndarray, np.ndarray | None, float | None]:
    """(latent, the latent its door frame is read from (None: its own), mirror plane) a
    state is asked about by: a turned observation's encoding, in the world's frame; else
    its latent, a predicted state's frame read from the observed state it came from."""
    if s.encoded is not None:
        return s.encoded, None, None
    return s.z, s.frame, s.plane


def _query(
    client: SamplerClientBase, states: Sequence[LatentState], poses: np.ndarray, sizes: np.ndarray
) -> np.ndarray:
    asked = [_asked(s) for s in states]
    z = np.stack([a[0] for a in asked])
    frame = None  # None: each latent's own door frame
    if any(a[1] is not None for a in asked):
        frame = np.stack([zi if a[1] is None else a[1] for a, zi in zip(asked, z, strict=True)])
    pose_q = np.concatenate([reflect(poses[i : i + 1], a[2]) for i, a in enumerate(asked)], axis=0)
    out = []
    for a in range(0, len(z), MAX_QUERIES):
        r = client.collision(
            z[a : a + MAX_QUERIES], pose_q[a : a + MAX_QUERIES], sizes[a : a + MAX_QUERIES],
            frame_latents=None if frame is None else frame[a : a + MAX_QUERIES],
        )  # fmt: skip
        out.append(np.asarray(r.probability, dtype=np.float64))
    return np.concatenate(out)


def states_hit_box(
    client: SamplerClientBase, states: Sequence[LatentState], box: KnownBox, pose7: np.ndarray
) -> np.ndarray:
    """Per state: does the object at that state collide with `box` placed at `pose7`?"""
    n = len(states)
    pr = probabilities(
        client, states, np.repeat(upright(pose7)[None], n, 0), np.repeat(box.size[None], n, 0)
    )
    return pr > THRESHOLD


def push_states_hit_box(
    client: SamplerClientBase, states: Sequence[LatentState], box: KnownBox, pose7: np.ndarray
) -> np.ndarray:
    """Per state of a push: does the object at that state collide with `box` placed at
    `pose7`? The push is one question: asked at every state (one query) once any state's
    points come within PUSH_BROAD_PHASE of the box, else clear. A state's decoded surface
    can lie centimetres off the door its latent means, and the door sweeps between states:
    a per-state 6 cm phase cleared 18 % of the guided closing pushes through Close's
    obstacle at states the model flagged."""
    u = upright(pose7)
    n = len(states)
    pts = [_points(s) for s in states]
    if all(p is not None and not near(p, u, box.size, PUSH_BROAD_PHASE) for p in pts):
        return np.zeros(n, dtype=bool)
    pr = _query(client, states, np.repeat(u[None], n, 0), np.repeat(box.size[None], n, 0))
    return pr > THRESHOLD


YAWS = np.linspace(0.0, np.pi / 2, 10, endpoint=False)  # yaws an upright link box tries


def link_frame(c, body: int, link: int) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    """World position and rotation matrix of a link's frame."""
    st = c.getLinkState(body, link, computeForwardKinematics=True)
    return np.asarray(st[4]), np.reshape(p.getMatrixFromQuaternion(st[5]), (3, 3))


SUPPORT_DIRECTIONS = 96  # directions a link's support points are the extremes along
SURFACE_SLACK = 0.004  # m added to each side of a box bounding a link's surface points
_CONFIGS = 8  # arm configurations the links are sampled in
_PROBES = 300  # points projected onto each link per configuration
_LINK_POINTS: dict[str, np.ndarray] = {}  # link name -> points in its frame (one robot model)


def _sphere(n: int, rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def link_points(panda: Panda, names: Sequence[str]) -> dict[str, np.ndarray]:
    """Points on each link's collision surface, in its own frame, made once per process:
    points spread over and beyond the link's bounds, in a few configurations, projected
    onto its shape (its nearest surface point to each); of them, the extremes along
    SUPPORT_DIRECTIONS directions are kept. A box bounding them is the link's own extent at
    any pose (the turned local box of a rolled link was up to 40 % larger: the wrist's, 19
    cm tall with the hand level, stood on a cavity's floor and reached its ceiling). The
    robot's joints are set; the caller restores them."""
    todo = [n for n in names if n not in _LINK_POINTS]
    if todo:
        c = panda.client
        rng = np.random.default_rng(0)
        lim = np.array([panda.limits(j) for j in ARM_JOINTS])
        probe = c.createCollisionShape(p.GEOM_SPHERE, radius=1e-4)
        hits: dict[str, list[np.ndarray]] = {n: [] for n in todo}
        for _ in range(_CONFIGS):
            panda.set_config(0.0, rng.uniform(lim[:, 0], lim[:, 1]), 0.04)
            for n in todo:
                link = panda.link[n]
                lo, hi = (np.asarray(v) for v in c.getAABB(panda.body, link))
                t, rot = link_frame(c, panda.body, link)
                for pos in (lo + hi) / 2 + rng.uniform(-0.8, 0.8, (_PROBES, 3)) * (hi - lo + 0.02):
                    for pt in c.getClosestPoints(-1, panda.body, 1.0, collisionShapeA=probe,
                                                 collisionShapePositionA=pos.tolist(),
                                                 linkIndexB=link):  # fmt: skip
                        hits[n].append((np.asarray(pt[6]) - t) @ rot)
        dirs = _sphere(SUPPORT_DIRECTIONS, np.random.default_rng(1))
        for n, pts in hits.items():
            if len(pts) < 8:
                raise RuntimeError(f"link {n!r}: no surface points ({len(pts)})")
            a = np.asarray(pts)
            _LINK_POINTS[n] = a[np.unique(np.argmax(a @ dirs.T, axis=0))]
    return {n: _LINK_POINTS[n] for n in names}


def upright_box(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The smallest-footprint upright box (x, y, z, yaw; extents) over YAWS around the
    points `corners` [n, 3]: a link lying diagonally is far tighter in its own yaw than in
    the world-aligned box."""
    best = None
    for yaw in YAWS:
        cy, sy = np.cos(yaw), np.sin(yaw)
        u = corners[:, 0] * cy + corners[:, 1] * sy
        v = -corners[:, 0] * sy + corners[:, 1] * cy
        area = (u.max() - u.min()) * (v.max() - v.min())
        if best is None or area < best[0]:
            best = (area, yaw, u, v)
    _, yaw, u, v = best  # type: ignore[misc]
    cu, cv = (u.max() + u.min()) / 2, (v.max() + v.min()) / 2
    cy, sy = np.cos(yaw), np.sin(yaw)
    z = corners[:, 2]
    pose = np.array([cu * cy - cv * sy, cu * sy + cv * cy, (z.max() + z.min()) / 2, yaw])
    size = np.array([u.max() - u.min(), v.max() - v.min(), z.max() - z.min()])
    return pose, np.maximum(size, 1e-3)


def arm_boxes(
    panda: Panda,
    path: np.ndarray,
    rows: Sequence[int],
    held: tuple[np.ndarray, np.ndarray, str] | None = None,
    links: Sequence[str] = CHECKED_LINKS,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes of the arm's links at path[rows]: (poses [B, 4], sizes [B, 3], row of each
    box). Each link's surface points (`link_points`), turned with the link and bounded by
    the tightest upright box (`upright_box`), SURFACE_SLACK added on every side. `held` =
    (size, its pose as a 4x4 in the frame of link `name`, name) adds the carried box.
    The robot's joints are set; the caller restores them."""
    c = panda.client
    names = [n for n in links if n in panda.link]
    for extra in ("push_tool", "push_tool_tip"):
        if extra in panda.link and extra not in names:
            names.append(extra)
    local = link_points(panda, names)
    poses, sizes, which = [], [], []
    for r in rows:
        q = path[r]
        panda.set_config(float(q[0]), q[1:])
        for n in names:
            t, rot = link_frame(c, panda.body, panda.link[n])
            pose, size = upright_box(t + local[n] @ rot.T)
            poses.append(pose)
            sizes.append(size + 2 * SURFACE_SLACK)
            which.append(r)
        if held is not None:
            size, t_hand_box, frame = held
            t_world, rot = link_frame(c, panda.body, panda.link[frame])
            t_world_hand = np.eye(4)
            t_world_hand[:3, :3] = rot
            t_world_hand[:3, 3] = t_world
            t = t_world_hand @ t_hand_box
            yaw = float(np.arctan2(t[1, 0], t[0, 0]))
            poses.append(np.array([*t[:3, 3], yaw]))
            sizes.append(np.asarray(size))
            which.append(r)
    return np.asarray(poses), np.asarray(sizes), np.asarray(which)


def path_hits_state(
    client: SamplerClientBase,
    panda: Panda,
    path: np.ndarray,
    state: LatentState,
    step: float = 0.15,
    held: tuple[np.ndarray, np.ndarray, str] | None = None,
    skip_end: int = 0,
) -> bool:
    """Does the arm along `path` [n, 8] (rows about `step` apart in joint space; the last
    `skip_end` rows, where a push's contact begins, are left out) collide with the object at
    `state`? One service call."""
    n = len(path) - skip_end
    if n <= 0:
        return False
    rows = _rows(path[:n], step)
    poses, sizes, _ = arm_boxes(panda, path, rows, held)
    pr = probabilities(client, [state] * len(poses), poses, sizes)
    return bool(np.any(pr > THRESHOLD))


def _rows(path: np.ndarray, step: float) -> list[int]:
    """Row indices about `step` apart (joint-space arc length), both ends included."""
    d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    marks = np.arange(0.0, d[-1] + 1e-9, step)
    rows = sorted(set(np.searchsorted(d, marks).tolist()) | {0, len(path) - 1})
    return [min(r, len(path) - 1) for r in rows]
