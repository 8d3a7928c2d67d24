"""What the planner knows of a microwave task, and the values its streams exchange.

The planner is told the table, the boxes' sizes and poses and the robot's start; it sees the
articulated object only through the observation's point clouds. Its PyBullet client
(`PlanningScene`) therefore holds the table, the Panda and the boxes, never the microwave:
the object's initial state enters as the observed cloud (`cloud_obstacle`), a predicted
state as the complete surface the decoder reconstructs from its latent.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet as p

from planner_client.motion.cloud_obstacle import RADIUS_M, cloud_obstacle
from sim.client import direct_client
from sim.robot.panda import HOME, Panda
from sim.scene import RAIL_Y, TABLE_CENTER_XY, TABLE_SIZE, TABLE_TOP_Z


@dataclass(frozen=True)
class KnownBox:
    """A rigid box the planner knows exactly: full extents (m), centre pose xyz + quat xyzw."""

    name: str
    size: np.ndarray
    pose: np.ndarray

    @classmethod
    def from_dict(cls, name: str, d: dict[str, Any]) -> KnownBox:
        size = np.asarray(d.get("size"), dtype=np.float64)
        pose = np.asarray(d.get("pose"), dtype=np.float64)
        if size.shape != (3,) or not np.all(size > 0):
            raise ValueError(f"boxes.{name}.size must be 3 positive extents, got {d.get('size')}")
        if pose.shape != (7,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"boxes.{name}.pose must be xyz + quat xyzw, got {d.get('pose')}")
        return cls(name, size, pose)


@dataclass
class MicrowaveProblem:
    """One task as the planner receives it. `clouds`: the observation's views [N, 3] (world
    frame); `goal_door`: "closed", "open" or None; `goal_stowed`: boxes to end in the cavity."""

    clouds: list[np.ndarray]
    boxes: dict[str, KnownBox]
    rail_x: float
    goal_door: str | None = "closed"
    goal_stowed: list[str] = field(default_factory=list)
    object_name: str = "microwave"

    def __post_init__(self) -> None:
        if not self.clouds:
            raise ValueError("clouds: the planner needs at least one observation of the object")
        for i, c in enumerate(self.clouds):
            c = np.asarray(c)
            if c.ndim != 2 or c.shape[1] != 3 or len(c) < 16 or not np.all(np.isfinite(c)):
                raise ValueError(f"clouds[{i}] must be [N >= 16, 3] finite points")
        if self.goal_door not in ("closed", "open", None):
            raise ValueError(f"goal_door must be 'closed', 'open' or None, got {self.goal_door!r}")
        unknown = [b for b in self.goal_stowed if b not in self.boxes]
        if unknown:
            raise ValueError(
                f"goal_stowed names unknown boxes {unknown}; boxes: {list(self.boxes)}"
            )
        if not (self.goal_door or self.goal_stowed):
            raise ValueError("the problem has no goal (goal_door None and no goal_stowed)")

    @property
    def home(self) -> np.ndarray:
        return np.array([self.rail_x, *HOME])


# --- stream values: compared by identity, so equal numbers from two calls stay two objects ---


@dataclass(eq=False)
class LatentState:
    """A latent state of the articulated object: observed (the encoder's reading of the
    cloud) or predicted (a DiffPush sample's z_t). `plane`: the mirror plane when z is the
    mirror-image object's (a sample drawn from the mirrored reading), else None. `surface`:
    the world-frame cloud the planner keeps the arm off (observed: the cloud; predicted: the
    decoded complete surface, filled in on first use). `frame`: the latent the learned
    check reads the door frame from (a predicted state's: the observed state it was
    predicted from, in its branch, since the hinge does not move; None: z itself).
    `encoded`: the encoder's latent of `surface`, for a predicted state whose surface is the
    observation with the door turned: the learned collision checks ask about it (in the
    world's frame, its own door frame) instead of z, and pushes from the state start from
    it."""

    z: np.ndarray
    plane: float | None = None
    observed: bool = False
    surface: np.ndarray | None = None
    predicted_angle: float | None = None
    predicted_std: float | None = None
    extent: np.ndarray | None = None  # points bounding the object (default: the surface)
    frame: np.ndarray | None = None
    encoded: np.ndarray | None = None

    def __repr__(self) -> str:
        kind = "observed" if self.observed else "predicted"
        ang = "" if self.predicted_angle is None else f" ~{self.predicted_angle:.2f} rad"
        return f"LatentState({kind}{ang})"


@dataclass(eq=False)
class BoxPose:
    """A box's centre pose (xyz + quat xyzw); a stow pose carries the grasp that reaches
    it."""

    box: str
    pose: np.ndarray
    kind: str  # "initial", "table" or "stow"
    grasp: Any = None

    def __repr__(self) -> str:
        return f"BoxPose({self.box} {self.kind} {np.round(self.pose[:3], 3).tolist()})"


@dataclass(eq=False)
class Conf:
    """An arm configuration [rail, 7 joints]. A pre-grasp configuration also carries its
    straight approach to the grasp (`approach` [n, 8], first row = q)."""

    q: np.ndarray
    approach: np.ndarray | None = None  # [n, 8] pre-grasp -> grasp
    lift: np.ndarray | None = None  # [n, 8] grasp -> lifted (the box held clear of its support)
    slide: np.ndarray | None = None  # [n, 8] lifted in the cavity -> slid out (a stow pose's)
    # [n, 8] pre-grasp -> out of the cavity, the empty hand after the release (a stow pose's)
    leave: np.ndarray | None = None
    label: str = ""

    def __repr__(self) -> str:
        return f"Conf({self.label or 'q'})"


@dataclass(eq=False)
class Motion:
    """A joint path [n, 8]; `held` = (box, grasp) while carrying. A carrying motion is the
    whole pick and place: `segments` [(name, path, held box or None)] in execution order
    (approach, lift, carry, lower, retreat); the fingers close after "approach" and open
    after "lower"."""

    path: np.ndarray
    held: tuple[str, Any] | None = None
    segments: list[tuple[str, np.ndarray, str | None]] | None = None

    def __repr__(self) -> str:
        return f"Motion({len(self.path)} rows{', holding ' + self.held[0] if self.held else ''})"


@dataclass(eq=False)
class PushTraj:
    """A sampled push: tool waypoints q [T, 3], the joint path executing it, and the sampled
    latent states z_1..z_T (all in one branch: `plane` as in LatentState)."""

    waypoints: np.ndarray
    path: np.ndarray
    times: np.ndarray
    z: np.ndarray
    plane: float | None
    goal: str | None
    p_goal: float | None
    predicted_angle: float | None
    to_start: np.ndarray | None = None  # [n, 8] rest -> the push's first configuration
    to_rest: np.ndarray | None = None  # [n, 8] the push's last configuration -> rest
    states: list[LatentState] | None = None  # z_2..z_T as states (decoded when first needed)
    frame: np.ndarray | None = None  # the states' `frame` (LatentState)

    def paths(self) -> list[np.ndarray]:
        """Every joint path of the push in execution order."""
        return [p for p in (self.to_start, self.path, self.to_rest) if p is not None]

    def __repr__(self) -> str:
        tgt = "" if self.predicted_angle is None else f" to ~{self.predicted_angle:.2f} rad"
        return f"PushTraj({self.goal or 'forward'}{tgt})"


# --- the planner's PyBullet client ---------------------------------------------------------

DECODED_RADIUS = 0.008  # m, voxel radius of a decoded surface's obstacle (observed: 0.015)
# the cavity floor in a stowed box's lane (PlanningScene.stow_obstacles)
FLOOR_BAND = 0.006  # m above the floor: points this low in the lane are the floor
LANE_HALF_WIDTH = 0.12  # m either side of the box: the hand's half width and a margin
LANE_LENGTH = 0.3  # m beyond the box, out of the cavity
SLAB = 0.02  # m, the floor slab's thickness
STOW_CACHE = 48  # lanes kept built
STRAY_NEIGHBOURS = 4  # a decoded point with fewer neighbours within 2 cm is dropped


def without_strays(points: np.ndarray, radius: float = 0.02) -> np.ndarray:
    """`points` less those with fewer than STRAY_NEIGHBOURS others within `radius`."""
    pts = np.asarray(points, dtype=np.float64)
    # sorted along x, a block of points meets only the points within `radius` of its x span
    # (all pairs at once took 0.7 s a decoded surface, a sixth of a stow search's streams)
    order = np.argsort(pts[:, 0], kind="stable")
    srt = pts[order]
    x = srt[:, 0]
    counts = np.zeros(len(srt), dtype=np.int64)
    for a in range(0, len(srt), 256):
        blk = srt[a : a + 256]
        lo, hi = np.searchsorted(x, [blk[0, 0] - radius, blk[-1, 0] + radius], side="left")
        d2 = ((blk[:, None] - srt[None, lo:hi]) ** 2).sum(-1)
        counts[a : a + 256] = (d2 < radius**2).sum(1) - 1
    keep = np.zeros(len(pts), dtype=bool)
    keep[order] = counts >= STRAY_NEIGHBOURS
    return pts[keep]


class PlanningScene:
    """Table, Panda (at its start) and the known boxes at their initial poses, in a DIRECT
    client of the planner's own; the object's states enter as cloud obstacles."""

    def __init__(self, problem: MicrowaveProblem) -> None:
        self.problem = problem
        self.client = direct_client()
        c = self.client
        he = [TABLE_SIZE[0] / 2, TABLE_SIZE[1] / 2, TABLE_TOP_Z / 2]
        self.table = c.createMultiBody(
            0,
            c.createCollisionShape(p.GEOM_BOX, halfExtents=he),
            basePosition=[TABLE_CENTER_XY[0], TABLE_CENTER_XY[1], TABLE_TOP_Z / 2],
        )
        self.boxes: dict[str, int] = {}
        for name, b in problem.boxes.items():
            col = c.createCollisionShape(p.GEOM_BOX, halfExtents=(b.size / 2).tolist())
            self.boxes[name] = c.createMultiBody(
                0, col, basePosition=b.pose[:3].tolist(), baseOrientation=b.pose[3:].tolist()
            )
        self.panda = Panda(c, base_y=RAIL_Y)
        self.panda.set_config(problem.rail_x, HOME, 0.04)
        # keyed by the states themselves (compared by identity): a key holds its state, so
        # a state dropped by a stream cannot leave its id to a new one
        self._surfaces: dict[LatentState, int] = {}  # state -> cloud obstacle body
        self._kept: dict[LatentState, np.ndarray] = {}  # state -> decoded points kept
        self._stow: dict[tuple[Any, ...], list[int]] = {}  # (state, pose, size) -> bodies
        self._probe: dict[tuple[float, ...], int] = {}

    def state_obstacle(self, state: LatentState) -> int:
        """The body standing for the object at `state` (built once per state): the observed
        cloud as it is; a decoded surface without its stray points and with thinner voxels,
        since its points lie ~1-2 cm off the true surface (median 11 mm, measured) and the
        learned check certifies what the motion planner accepts near it."""
        key = state
        if key not in self._surfaces:
            pts = self.obstacle_points(state)
            radius = RADIUS_M if state.observed else DECODED_RADIUS
            self._surfaces[key] = cloud_obstacle(self.client, pts, radius=radius)
        return self._surfaces[key]

    def obstacle_points(self, state: LatentState) -> np.ndarray:
        """The points the obstacle of `state` is made of: the observed cloud as it is, a
        decoded surface without its stray points (computed once)."""
        if state.surface is None:
            raise ValueError("the state's surface is not decoded yet")
        if state.observed:
            return np.asarray(state.surface, dtype=np.float64)
        key = state
        if key not in self._kept:
            self._kept[key] = without_strays(np.asarray(state.surface))
        return self._kept[key]

    def stow_obstacles(
        self, state: LatentState, pose7: np.ndarray, size: np.ndarray, out: np.ndarray
    ) -> list[int]:
        """The object at `state` as a box stowed at `pose7` meets it: its points less the
        cavity floor in the box's lane (the floor's voxels stand up to a voxel radius above
        it, where the box rests), with that floor as a flat slab at its height instead. The
        lane runs under the box and `out` (unit xy, the way the box slides out) past the
        box's own depth, as wide as the hand. Built once per (state, pose)."""
        key = (state, np.asarray(pose7).tobytes(), np.asarray(size).tobytes())
        if key in self._stow:
            return self._stow[key]
        kept, floor_pts = self.stow_points(state, pose7, size, out)
        floor = float(pose7[2] - size[2] / 2 - 1e-3)  # as cavity.fit_at rests the box
        u = np.array([out[0], out[1]]) / np.linalg.norm(out[:2])
        v = np.array([-u[1], u[0]])
        bodies = []
        if len(kept):
            radius = RADIUS_M if state.observed else DECODED_RADIUS
            bodies.append(cloud_obstacle(self.client, kept, radius=radius))
        if len(floor_pts):
            d = floor_pts[:, :2] - pose7[:2]
            a, c = d @ u, d @ v
            centre = pose7[:2] + u * (a.max() + a.min()) / 2 + v * (c.max() + c.min()) / 2
            half = [(a.max() - a.min()) / 2, (c.max() - c.min()) / 2, SLAB / 2]
            yaw = float(np.arctan2(u[1], u[0]))
            col = self.client.createCollisionShape(p.GEOM_BOX, halfExtents=half)
            slab = self.client.createMultiBody(
                0, col, basePosition=[*centre.tolist(), floor - SLAB / 2],
                baseOrientation=[0, 0, np.sin(yaw / 2), np.cos(yaw / 2)],
            )  # fmt: skip
            self.client.setCollisionFilterGroupMask(slab, -1, 0, 0)
            bodies.append(slab)
        if len(self._stow) >= STOW_CACHE:  # the oldest lane's bodies go
            for b in self._stow.pop(next(iter(self._stow))):
                self.client.removeBody(b)
        self._stow[key] = bodies
        return bodies

    def stow_points(
        self, state: LatentState, pose7: np.ndarray, size: np.ndarray, out: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The points of `state` split for a box stowed at `pose7` sliding out along `out`:
        (the rest, the cavity floor in the box's lane). See `stow_obstacles`."""
        pts = self.obstacle_points(state)
        floor = float(pose7[2] - size[2] / 2 - 1e-3)  # as cavity.fit_at rests the box
        u = np.array([out[0], out[1]]) / np.linalg.norm(out[:2])
        v = np.array([-u[1], u[0]])
        d = pts[:, :2] - pose7[:2]
        along, across = d @ u, d @ v
        reach = float(np.linalg.norm(size[:2])) / 2
        lane = (
            (pts[:, 2] < floor + FLOOR_BAND)
            & (np.abs(across) < reach + LANE_HALF_WIDTH)
            & (along > -reach - 0.02)
            & (along < reach + LANE_LENGTH)
        )
        return pts[~lane], pts[lane]

    def static_obstacles(self, exclude: tuple[str, ...] = ()) -> list[int]:
        """The table and the boxes at their initial poses (but `exclude`)."""
        return [self.table] + [b for n, b in self.boxes.items() if n not in exclude]

    def box_probe(self, size: np.ndarray, second: bool = False) -> int:
        """A collision-only body of a box size, moved about for true-geometry queries
        (`second`: another one, for two boxes of one size)."""
        key = (*np.round(np.asarray(size), 5).tolist(), float(second))
        if key not in self._probe:
            col = self.client.createCollisionShape(
                p.GEOM_BOX, halfExtents=(np.asarray(size) / 2).tolist()
            )
            body = self.client.createMultiBody(0, col, basePosition=[0, 0, -10])
            self.client.setCollisionFilterGroupMask(body, -1, 0, 0)
            self._probe[key] = body
        return self._probe[key]

    def close(self) -> None:
        try:
            self.client.disconnect()
        except Exception:  # noqa: BLE001 - already gone
            pass
