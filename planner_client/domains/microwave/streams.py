"""The microwave domain's streams: learned samplers and tests through the sampler service,
grasps, placements, IK and motions through the planner's own PyBullet client.

- diffpush-closed / diffpush-open (generators): classifier-guided DiffPush towards DoorClosed
  / DoorOpen (conditional sampling, the c* rows), `PushSampler.toward_goal`; each candidate
  is planned for the arm (IK of the tool tip along the waypoints) with its motions from the
  rest configuration to the push and back.
- diffpush-forward (generator): the forward sampler, `PushSampler.forward`; the door tests
  decide post hoc (rejection sampling).
- door-closed / door-open (tests): the served door classifiers on z (closed < 0.2 rad, open
  > 1.4 rad).
- sample-table-pose / sample-stow-pose (generators): table placements the arm reaches;
  cavity placements (with the grasp that reaches in) from the observed cloud and the
  decoded surface (`cavity.py`), for a pick at p1 with the object at state z, the way in
  clear at z.
- plan-pick-place / plan-stow (generators): a grasp, checked IK of its pre-grasp, straight
  approach and lift at both ends, and RRTConnect motions (rest -> pick, carrying, place ->
  rest) around the object at its state; to a table pose, or to a stow pose at its state.
- cfree-pose / cfree-traj (tests): true geometry against the other known boxes.
- cfree-push / cfree-place / cfree-stow (tests): Unsafe(o, z), the learned
  PairwiseCollision of the push's states / of the object at a state against a box (placed
  on the table, or stowed at its own state).

Every motion is planned around the object as the planner knows it at that state: the
observed cloud for the initial state; for a predicted state its points (the observation
with the door turned to the predicted angle, or the surface decoded from z_t) guide
RRTConnect and the learned PairwiseCollision on the links' boxes certifies the path
(`learned_collision.py`), asking about the encoding of a turned observation. Actions at a
state start and end at the arm's rest there (`MicrowaveStreams.rest`). Push candidates
come best first by the protocol's choice rule (`PushSampler`), `push_fallbacks` of them
per sampler call.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter, defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner_client.domains.microwave import grasping
from planner_client.domains.microwave.articulation import Articulation, articulate
from planner_client.domains.microwave.cavity import sample_stow_poses
from planner_client.domains.microwave.learned_collision import (
    CHECKED_LINKS,
    THRESHOLD,
    path_hits_state,
    push_states_hit_box,
    states_hit_box,
    upright,
)
from planner_client.domains.microwave.world import (
    BoxPose,
    KnownBox,
    LatentState,
    Motion,
    PlanningScene,
    PushTraj,
)
from planner_client.motion import (
    CollisionChecker,
    MotionConfig,
    interpolate_path,
    path_is_valid,
    plan_motion,
    preserved_configuration,
    solve_ik,
)
from planner_client.motion.push import AUTO_ORDER, PushMotionConfig, plan_arm_push
from planner_client.samplers import PushSampler, Reading
from planner_client.tamp import Stream, StreamInfo, stream
from sim.dataset.labels import FULLY_CLOSED_MAX, FULLY_OPEN_MIN
from sim.robot.panda import RAIL_JOINT
from sim.scene import TABLE_CENTER_XY, TABLE_SIZE, TABLE_TOP_Z

SURFACE_POINTS = 4096  # decoded points standing for a predicted state
SURFACE_SEED = 0xD5C0
ENCODE_POINTS = 2048  # points of a turned observation the encoder reads
ENCODE_SEED = 0xE4C0
TABLE_EDGE = 0.08  # m, table placements keep this far from the table's edge
OBJECT_CLEARANCE = 0.12  # m, table placements keep this far (xy) from the object's points
PUSH_SINK = 0.005  # m the arm behind the tool may come into a state's points in a push
GRASP_ROUND = 16  # grasps one stow-pose call looks through for one that reaches the box
STOW_TRIES = 6  # cavity poses with a clear way in one stow-pose call tests for the arm
# stow-pose calls for a box at one state that reach the arm and find no stow, before the
# calls there give up at once: at Stow-Close-B seed 1's door ajar each took 2-5 s (six
# stow configurations tried and failed), ten calls a run
STOW_BUDGET = 3
TABLE_TRIES = 4  # table poses one table-pose call tests for the arm
TABLE_GRASPS = 8  # grasps tested per table pose
# cavity fits in a row whose way in is blocked before a stow-pose call gives up: 14-24 of
# 40 fits pass at a predicted wide-open door, 0 of 40 at a door ajar (as decoded; through
# the observed cloud of Stow-Close-B seed 1's door ajar, 108 of 487 passed, and those calls
# failed later, at the arm's configurations, in 2-3 s each)
LANE_REJECTS = 30
TOWARD_ROBOT = np.array([0.0, -1.0])  # the robot faces the table along +y
RETREAT = (0.06, 0.1, 0.14)  # m the tool backs off the door after a push (tried in turn)
CONTACT_ROWS = 0.35  # joint-space distance from a push's contact the learned check skips
# m the approach to a push from the observed state may come into the surface decoded from
# it (its points lie ~1 cm off the true one): at Stow-Close-B seed 1 (door ajar) the four of
# eight opening approaches that moved the door before the push (0.2-0.4 rad) came 1.6-3.3
# cm into it, the four that left it within 0.03 rad at most 0.4 cm; the partial cloud alone
# (what the approach is planned around) cleared all eight by 2 cm or more
APPROACH_SINK = 0.01
APPROACH_STRIDE = 6  # rows of the approach's RRT part checked against it (its straight end: all)
# m the arm at rest keeps from the object at a predicted state; the carriage moves along the
# rail (RAIL_STEP at a time, nearest the start first) until it does: a door opened wide
# swings into the arm at its start at 2 of 8 Stow-Close-B tasks (seeds 0 and 7)
REST_CLEARANCE = 0.03
RAIL_STEP = 0.05


@dataclass(frozen=True)
class StreamConfig:
    """How the streams sample. `sampling`: "conditional" (classifier-guided pushes, the
    paper's c* rows) or "rejection" (forward pushes tested post hoc)."""

    sampling: str = "conditional"
    seed: int = 0
    motion_time_s: float = 1.5
    motion_tries: int = 3  # RRTConnect seeds per motion before the stream call fails
    motion_margin: float = 0.004  # m, arm clearance from the object's points and the boxes
    push_fallbacks: int = 4  # candidates of one sampler call planned for the arm
    check_step: float = 0.2  # joint-space distance between rows the learned check reads

    def __post_init__(self) -> None:
        if self.sampling not in ("conditional", "rejection"):
            raise ValueError(
                f"sampling must be 'conditional' or 'rejection', got {self.sampling!r}"
            )


def door_probability(mu: float, std: float, name: str) -> float:
    """P(door predicate `name` holds) for a door angle ~ N(mu, std^2)."""
    cdf = 0.5 * (1 + math.erf((FULLY_CLOSED_MAX - mu) / (std * math.sqrt(2))))
    if name == "fully_closed":
        return cdf
    if name == "fully_open":
        return 1 - 0.5 * (1 + math.erf((FULLY_OPEN_MIN - mu) / (std * math.sqrt(2))))
    raise ValueError(f"no door rule for {name!r}")


class MicrowaveStreams:
    """The streams of one problem, sharing the planner's scene and sampler client."""

    def __init__(
        self,
        scene: PlanningScene,
        sampler: PushSampler,
        initial: tuple[LatentState, Reading],
        cfg: StreamConfig,
    ) -> None:
        self.scene = scene
        self.sampler = sampler
        self.client = sampler.client
        self.cfg = cfg
        self.z0, self.reading0 = initial
        self.rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x57EA]))
        self._push_seed = itertools.count(1)
        self._orientation_wins: dict[str | None, Counter[str]] = defaultdict(Counter)
        self._motion_seed = itertools.count(1)
        # (box pose, grasp, state) -> the checked configuration found for it, or None
        # keyed by the pose and state objects (compared by identity) and the grasp's id, the
        # grasp held beside the configuration so its id stays its own
        self._confs: dict[tuple[Any, int, Any], tuple[Any, Any]] = {}
        self._rests: dict[LatentState, np.ndarray] = {}  # state -> the arm's rest there
        self._stow_misses: Counter[tuple[str, LatentState]] = Counter()  # (box, state)
        # the points the initial state shows or implies: where placements keep away from
        decoded = self.client.decode(self.z0.z[None], SURFACE_POINTS, seed=SURFACE_SEED)
        self.object_points = np.concatenate(
            [self.reading0.cloud, np.asarray(decoded.points, dtype=np.float64)[0]], 0
        )
        self.z0.extent = self.object_points
        self._z0_decoded = LatentState(
            self.z0.z, surface=self.object_points[len(self.reading0.cloud) :]
        )
        # a state a push predicts is the observed body with the door turned to the angle the
        # push-outcome model predicts (`articulation.py`), when the service reads the frame
        self.articulation: Articulation | None = None
        if self.reading0.frame is not None and self.reading0.angle is not None:
            self.articulation = articulate(
                self.object_points, self.reading0.frame, self.reading0.angle
            )
        # the observed door's free end, which the camera often misses, as a panel over the
        # door's extent: motions between configurations at z0 keep off it (at Close seed 4 a
        # motion to pick the obstacle swept the hand into the unseen free end). Push
        # approaches are not held to it: it cost Stow-Close-B seed 1 most of its ways into
        # the gap an opening starts in, round the door's free end
        self._z0_panel: LatentState | None = None
        if self.articulation is not None:
            panel = self.articulation.panel(self.articulation.angle)
            self._z0_panel = LatentState(self.z0.z, surface=panel)

    # --- latent states ----------------------------------------------------------------------

    def surface(self, state: LatentState) -> np.ndarray:
        """The world-frame points standing for the object at `state` (made once)."""
        self.surfaces([state])
        return state.surface  # type: ignore[return-value]

    def reading_of(self, state: LatentState) -> Reading:
        """A reading to sample from: the observation's own for the observed state; the
        turned observation with its encoding, in the world's frame, for a state made from
        it (drawn from the sampled z_T instead, 8 of 8 closing pushes from an opened door
        left it open: decision 0030); else the predicted latent with its decoded surface, in
        the latent's own (possibly mirrored) space."""
        if state is self.z0:
            return self.reading0
        if state.encoded is not None:  # the turned observation as the encoder reads it
            return Reading(clouds=(np.asarray(state.surface, dtype=np.float32),),
                           z=state.encoded[None])  # fmt: skip
        pts = np.array(self.surface(state), dtype=np.float32, copy=True)
        if state.plane is not None:
            pts[:, 0] = 2 * state.plane - pts[:, 0]
        return Reading(clouds=(pts,), z=state.z[None])

    def surfaces(self, states: list[LatentState]) -> None:
        """Make every state's points that are not known yet: a state a push's outcome is
        predicted for, the observed body with the door turned to the predicted angle (when
        the frame is read); any other, the surface decoded from its latent (one request)."""
        todo = [s for s in states if s.surface is None]
        turned = [
            s for s in todo
            if self.articulation is not None and not s.observed and s.predicted_angle is not None
        ]  # fmt: skip
        for s in turned:
            s.surface = self.articulation.at(s.predicted_angle)  # type: ignore[union-attr]
        if turned:  # the learned checks ask about their encoding, and pushes start from it
            self._encode_points(turned)
        todo = [s for s in todo if s.surface is None]
        if not todo:
            return
        d = self.client.decode(np.stack([s.z for s in todo]), SURFACE_POINTS, seed=SURFACE_SEED)
        for s, pts in zip(todo, np.asarray(d.points, dtype=np.float64), strict=True):
            if s.plane is not None:
                pts[:, 0] = 2 * s.plane - pts[:, 0]
            s.surface = pts

    def _encode_points(self, states: list[LatentState]) -> None:
        """Each state's `encoded`: the encoder's latent of ENCODE_POINTS of its surface (a
        fixed draw). A turned observation is the planner's best picture of a predicted
        state, and the collision model reads it better than the sampled z_T: on arm-link
        boxes near Stow-Close-B seeds 0-2's predicted wide-open doors, AUROC 0.85 against
        0.71 (decision 0030)."""
        rng = np.random.default_rng(ENCODE_SEED)
        clouds = []
        for s in states:
            pts = np.asarray(s.surface)
            pick = rng.choice(len(pts), ENCODE_POINTS, replace=len(pts) < ENCODE_POINTS)
            clouds.append(pts[pick])
        r = self.client.encode(np.stack(clouds).astype(np.float32))
        for s, z in zip(states, np.asarray(r.latents, dtype=np.float32), strict=True):
            s.encoded = z

    def push_states(self, tr: PushTraj) -> list[LatentState]:
        """The push's sampled states z_2..z_T with their decoded surfaces (made once)."""
        if tr.states is None:
            tr.states = self.predicted_states(tr.z, tr.plane, tr.frame)
        return tr.states

    def predicted_states(
        self, z: np.ndarray, plane: float | None, frame: np.ndarray | None
    ) -> list[LatentState]:
        """The states z_2..z_T of a sampled trajectory's latents `z` [T, d_z] (drawn in the
        space mirrored through `plane`, if any; the door frame read from `frame`), decoded."""
        states = [LatentState(np.asarray(zt), plane=plane, frame=frame) for zt in z[1:]]
        self.surfaces(states)
        return states

    def state_obstacles(self, state: LatentState, exclude: tuple[str, ...] = ()) -> list[int]:
        if state.surface is None:
            self.surface(state)
        return [*self.scene.static_obstacles(exclude), self.scene.state_obstacle(state)]

    def transit_obstacles(self, state: LatentState, exclude: tuple[str, ...] = ()) -> list[int]:
        """What arm motions between configurations avoid around `state`: its obstacles and,
        for the observed state, the surface decoded from its latent (a motion planned
        against the partial cloud alone swung the forearm into the object's unseen top) and
        the observed door's panel too."""
        out = self.state_obstacles(state, exclude)
        if state is self.z0:
            out.append(self.scene.state_obstacle(self._z0_decoded))
            if self._z0_panel is not None:
                out.append(self.scene.state_obstacle(self._z0_panel))
        return out

    def rest(self, state: LatentState) -> np.ndarray:
        """The arm's rest configuration with the object at `state`: where actions at that
        state start and end (a push starts at its first state's, ends at its last's). The
        observed state's is the robot's start; a predicted state's is the start's arm on
        the rail position nearest the start's at which the arm keeps REST_CLEARANCE from
        the object and the table and boxes (the start when none does)."""
        home = self.scene.problem.home
        if state is self.z0 or state.observed:
            return home
        if state not in self._rests:
            self._rests[state] = home
            panda = self.scene.panda
            lo, hi = panda.limits(RAIL_JOINT)
            rails = np.arange(lo, hi + 1e-9, RAIL_STEP)
            clear = CollisionChecker(panda, self.state_obstacles(state), REST_CLEARANCE)
            with preserved_configuration(panda):
                for x in [home[0], *sorted(rails, key=lambda v: (abs(v - home[0]), v))]:
                    q = np.array([x, *home[1:]])
                    if clear.is_valid(q):
                        self._rests[state] = q
                        break
        return self._rests[state]

    # --- pushes -------------------------------------------------------------------------------

    def push_gen(self, goal: str | None):  # type: ignore[no-untyped-def]
        """Generator function of a DiffPush stream towards `goal` (None: forward)."""

        def gen(o: str, z1: LatentState) -> Iterator[tuple[Any, ...] | None]:
            # a push guided towards a door predicate the state already holds changes nothing
            # the plan needs; its candidates cost arm planning (one at Stow-Close-B seed 1's
            # predicted wide-open door took 51 s of a 150 s budget)
            if goal is not None and self.door_test(goal)(o, z1):
                return  # exhausted: the planner drops the instance
            # the tool opens a door from inside the gap (or by a handle): a door the plan's
            # own push closed is not pushed again (a push that keeps it shut changes
            # nothing). The outcome model predicts 1.7-2.0 rad for opening pushes from such
            # states at Stow-Close-B seeds 0-2 (it never saw a handle-less door fail to open
            # from shut), and a plan that closed the door to move the box and reopened it
            # left the door at 0.01 rad (seed 1)
            if not z1.observed and self.door_test("fully_closed")(o, z1):
                return
            reading = self.reading_of(z1)
            while True:
                seed = self.cfg.seed * 100_003 + next(self._push_seed) * 7919
                if goal is None:
                    cands = self.sampler.forward([reading], [seed])[0]
                else:
                    cands = self.sampler.toward_goal([reading], goal, [seed])[0]
                found = False
                for i in cands.preferred(self.cfg.push_fallbacks):
                    if goal is not None and cands.p_goal is not None and cands.p_goal[i] < 0.5:
                        continue  # predicted to miss the goal it was drawn for
                    out = self._arm_push(z1, cands, int(i), goal)
                    if out is not None:
                        found = True
                        yield out
                if not found:
                    yield None

        return gen

    def _arm_push(self, z1: LatentState, cands: Any, i: int, goal: str | None):  # type: ignore[no-untyped-def]
        """Candidate i as the arm executes it: from rest to the push (an RRTConnect motion
        around z1, then a straight insertion of the tool), the push, a straight retreat from
        the door and a motion back to rest around z2; None when any part cannot be planned."""
        q = np.array(cands.q[i], dtype=np.float64, copy=True)
        # the reading's space: z1's own (mirrored for a state drawn from the mirrored
        # reading), or the world's (the observation; a turned observation's encoding)
        space = z1.plane if z1.encoded is None else None
        plane = cands.plane_of(i) if space is None else space
        if space is not None:  # sampled in the mirrored space of z1: back to the world
            q[:, 0] = 2 * space - q[:, 0]
        panda = self.scene.panda
        mu = None if cands.predicted_angle is None else float(cands.predicted_angle[i])
        sd = None if cands.predicted_std is None else float(cands.predicted_std[i])
        # the sample's z_1 is z1 as read in the candidate's branch (the mirrored reading's,
        # for a mirrored candidate): the observed state every state it leads to is located by
        own = z1.frame is None or z1.encoded is not None
        frame = np.asarray(cands.z[i][0]) if own else z1.frame
        z2 = LatentState(np.asarray(cands.z[i][-1]), plane=plane, predicted_angle=mu,
                         predicted_std=sd, frame=frame)  # fmt: skip
        with preserved_configuration(panda):
            # the first orientation (AUTO_ORDER) whose push keeps the arm behind the tool
            # off the object, with an approach from rest
            plan = plan_arm_push(
                panda,
                q,
                self.state_obstacles(z1),
                PushMotionConfig(
                    seed=self.cfg.seed,
                    approach_time_s=self.cfg.motion_time_s,
                    order=self._orientations(goal),
                ),  # fmt: skip
                start=self.rest(z1),
                accept=lambda rows: self._arm_clear(rows, z1, z2),
            )
        if not plan.ok:
            return None
        self._orientation_wins[goal][plan.orientation] += 1
        k = plan.push_start
        to_start, push, times = plan.path[: k + 1], plan.path[k:], plan.times[k:] - plan.times[k]
        if not z1.observed and self._learned_hits(to_start, z1, None, (False, True)):
            return None
        if z1 is self.z0 and self._approach_sinks(to_start, plan.straight_start):
            return None
        retreat = self._retreat(push[-1], q, z2)
        if retreat is None:
            return None
        back = self._rrt(retreat[-1], self.rest(z2), z2, None, contact=(True, False))
        if back is None:
            return None
        p_goal = None if cands.p_goal is None else float(cands.p_goal[i])
        to_rest = np.concatenate([retreat, back[1:]])
        tr = PushTraj(q, push, times, np.asarray(cands.z[i]), plane, goal, p_goal, mu,
                      to_start=to_start, to_rest=to_rest, frame=frame)  # fmt: skip
        return (tr, z2)

    def _orientations(self, goal: str | None) -> tuple[str, ...]:
        """AUTO_ORDER with the orientations that carried this goal's pushes so far first
        (most often first): a push towards one goal tends to want the same hand."""
        wins = self._orientation_wins[goal]
        return tuple(sorted(AUTO_ORDER, key=lambda o: -wins[o]))

    def _approach_sinks(self, to_start: np.ndarray, straight: int) -> bool:
        """Whether the approach to a push from the observed state comes more than
        APPROACH_SINK into the surface decoded from it: every row of its straight end (the
        insertion into the gap an opening starts in), every APPROACH_STRIDE-th before."""
        body = self.scene.state_obstacle(self._z0_decoded)
        rows = [*to_start[:straight:APPROACH_STRIDE], *to_start[straight:]]
        with preserved_configuration(self.scene.panda):
            return self._sinks(rows, body, APPROACH_SINK, [-1])

    def _sinks(self, rows: Any, body: int, depth: float, links: list[int]) -> bool:
        """Whether the arm at any of `rows` comes more than `depth` into `body`: each of
        `links` in turn (-1: the whole robot in one query). Leaves the arm at the last row
        read (the caller restores it)."""
        c, panda = self.scene.client, self.scene.panda
        for q in rows:
            panda.set_config(float(q[0]), q[1:])
            for link in links:
                kw = {} if link == -1 else {"linkIndexA": link}
                if any(pt[8] < -depth for pt in c.getClosestPoints(panda.body, body, 0.0, **kw)):
                    return True
        return False

    def _arm_clear(self, push: np.ndarray, z1: LatentState, z2: LatentState) -> bool:
        """The links behind the tool, along the first and the second half of the push, at
        least PUSH_SINK from sinking into the object at z1 and z2 (points of a decoded
        surface lie ~1 cm off the true one)."""
        panda = self.scene.panda
        links = [panda.link[n] for n in CHECKED_LINKS if n in panda.link]
        half = len(push) // 2
        for rows, state in ((push[:half], z1), (push[half:], z2)):
            if state.surface is None:
                self.surface(state)
            body = self.scene.state_obstacle(state)
            if self._sinks(rows[:: max(1, len(rows) // 6)], body, PUSH_SINK, links):
                return False
        return True

    def _retreat(
        self, q_end: np.ndarray, waypoints: np.ndarray, z2: LatentState
    ) -> np.ndarray | None:
        """A straight joint path from the push's end that backs the tool RETREAT m off the
        door, along the sample's own retreat (q_T - q_{T-1}) or towards the robot, to a
        configuration clear of the table, the boxes and the object at z2 (its first rows
        touch the door by design: the object is checked at its end, and on the motion after
        it)."""
        d = np.asarray(waypoints[-1] - waypoints[-2], dtype=np.float64)
        if np.linalg.norm(d) < 1e-3:
            d = np.array([0.0, -1.0, 0.0])
        d = d / np.linalg.norm(d)
        panda = self.scene.panda
        static = self.scene.static_obstacles()
        clear = CollisionChecker(panda, self.state_obstacles(z2), self.cfg.motion_margin)
        with preserved_configuration(panda):
            panda.set_config(float(q_end[0]), q_end[1:])
            pos, orn = panda.ee_pose()
            for dist in RETREAT:
                q_r = solve_ik(panda, pos + dist * d, orn, rng=self.rng, restarts=5,
                               obstacles=static, margin=self.cfg.motion_margin)  # fmt: skip
                if q_r is None or not clear.is_valid(q_r):
                    continue
                path = interpolate_path(np.stack([q_end, q_r]), 0.02)
                if path_is_valid(panda, path, static, margin=0.0):
                    return path
        return None

    def door_test(self, name: str):  # type: ignore[no-untyped-def]
        """DoorClosed / DoorOpen of a state. An observed state: the served classifier on
        its latent. A state a push predicts: the push-outcome model's probability that the
        push leaves the predicate true, when the service has one (a sampled z_T can claim a
        state its waypoints do not reach; the tables rank by this model for that reason),
        else the classifier on the sampled z_T."""

        def test(o: str, z: LatentState) -> bool:
            del o
            if not z.observed and z.predicted_angle is not None and z.predicted_std:
                return door_probability(z.predicted_angle, z.predicted_std, name) > 0.5
            p = self.client.classify(z.z[None], [name]).probabilities[name][0]
            return bool(p > 0.5)

        return test

    def cfree_push(self, tr: PushTraj, b2: KnownBox, p2: BoxPose) -> bool:
        """Every sampled state z_t of the push clear of box b2 at p2 (the learned
        PairwiseCollision, one call), and the arm's paths clear of it (true geometry)."""
        # z_1 is the state the push starts from, already clear where the plan reached it
        if np.any(push_states_hit_box(self.client, self.push_states(tr), b2, p2.pose)):
            return False
        return not any(self._path_hits_box(path, b2, p2, None) for path in tr.paths())

    def cfree_place(self, b: KnownBox, p: BoxPose, o: str, z: LatentState) -> bool:
        del o
        if p.kind == "initial":
            return True
        return not bool(states_hit_box(self.client, [z], b, p.pose)[0])

    # --- boxes ---------------------------------------------------------------------------------

    def table_pose_gen(self, b: KnownBox) -> Iterator[tuple[BoxPose] | None]:
        x0 = TABLE_CENTER_XY[0] - TABLE_SIZE[0] / 2 + TABLE_EDGE
        x1 = TABLE_CENTER_XY[0] + TABLE_SIZE[0] / 2 - TABLE_EDGE
        y0 = TABLE_CENTER_XY[1] - TABLE_SIZE[1] / 2 + TABLE_EDGE
        y1 = TABLE_CENTER_XY[1] + TABLE_SIZE[1] / 2 - TABLE_EDGE
        obj = self.object_points[:, :2]
        reach = OBJECT_CLEARANCE + float(np.linalg.norm(b.size[:2])) / 2
        yaw0 = float(upright(b.pose)[3])
        if b.name in self.scene.problem.goal_stowed:  # put down where its stow grasp reaches
            yaw0 = grasping.facing_yaw(b.size, yaw0)
        grasps = grasping.grasps(b.size, self.rng)
        yaw_now = float(upright(b.pose)[3])
        while True:
            out = None
            reached = 0
            for _ in range(200):
                xy = self.rng.uniform([x0, y0], [x1, y1])
                if np.min(np.linalg.norm(obj - xy, axis=1)) < reach:
                    continue
                # the box keeps about its yaw (a box to stow: the quarter turn of it its
                # stow grasp reaches best), so the grasps it was reachable with still are
                yaw = float(yaw0 + self.rng.uniform(-0.3, 0.3))
                z = TABLE_TOP_Z + b.size[2] / 2 + 1e-3
                pose = np.array([xy[0], xy[1], z, 0, 0, np.sin(yaw / 2), np.cos(yaw / 2)])
                p = BoxPose(b.name, pose, "table")
                # a placement the arm can put the box down at, with a grasp that reaches
                # it where it stands too: of 9 poses drawn on the table alone, the arm
                # placed the Stow-Close-B box at none (seed 1)
                ok = any(
                    grasping.reaches_ahead(g, yaw_now) and grasping.reaches_ahead(g, yaw)
                    and self._conf(b, p, g, None)
                    for g in itertools.islice(grasps, TABLE_GRASPS)
                )  # fmt: skip
                if ok:
                    out = (p,)
                    break
                reached += 1
                if reached >= TABLE_TRIES:
                    break
            yield out

    def stow_pose_gen(
        self, b: KnownBox, p1: BoxPose, o: str, z: LatentState
    ) -> Iterator[tuple[BoxPose] | None]:
        """Cavity placements for box b picked up at p1 with the object at state z, each with
        the grasp that reaches in (a side grasp faces into the cavity, away from the robot).
        The way in must be clear at z: a door standing in front of the cavity fails the call
        in a fraction of a second, before any IK, so the planner learns a stow there is out
        of reach and looks for a state that admits it (a push opening the door)."""
        # a predicted state the planner believes fully closed (the door test's reading of
        # it) admits no stow: a sampled z_T can decode to a door its push does not leave,
        # and a Stow-Close plan stowed behind a door its last push had closed
        shut = not z.observed and self.door_test("fully_closed")(o, z)
        grasps = grasping.grasps(b.size, self.rng, grasping.STOW_GRASPS)
        yaw0 = float(upright(p1.pose)[3])
        while True:
            if shut or self._stow_misses[(b.name, z)] >= STOW_BUDGET:
                yield None
                continue
            # side grasps that reach the box at p1 from the robot's side; every one of them
            # reaches into the cavity the same way (away from the robot), so the first
            # one's way in at z decides the call before any IK
            round_ = [g for g in itertools.islice(grasps, GRASP_ROUND)
                      if grasping.reaches_ahead(g, yaw0)]  # fmt: skip
            clear = None
            if round_:
                clear = self._cavity_poses(b, round_[0], z)
                first = next(clear)
            if clear is None or first is None:
                yield None  # the way in is blocked at z (or no grasp reaches the box)
                continue
            # the same grasp must pick the box up first: the first of the round that picks
            # it up around the object as observed
            g = next((g for g in round_ if self._conf(b, p1, g, self.z0)), None)
            if g is None:
                yield None
                continue
            if g is not round_[0]:  # its own yaws: the cavity poses drawn for it
                clear = self._cavity_poses(b, g, z)
            else:
                clear = itertools.chain([first], clear)
            out = self._reachable_stow(b, g, clear, z)
            if out is None:
                self._stow_misses[(b.name, z)] += 1
            yield out

    def _cavity_poses(self, b: KnownBox, g: Any, z: LatentState) -> Iterator[np.ndarray | None]:
        """Cavity poses of b (`cavity.sample_stow_poses`, nearest the front) at the yaws
        grasp g stows at, whose way in is clear at z."""
        return sample_stow_poses(
            self.object_points, b.size, self.rng, floor_min=TABLE_TOP_Z + 0.004,
            yaws=grasping.stow_yaws(g), toward=TOWARD_ROBOT, rejects=LANE_REJECTS,
            accept=lambda pose: self._lane_clear(b, pose, g, z),
        )  # fmt: skip

    def _lane_clear(self, b: KnownBox, pose: np.ndarray, g: Any, z: LatentState) -> bool:
        """`grasping.stow_lane_clear` against the object at state z (observed: its cloud;
        predicted: its decoded surface)."""
        kept, _ = self.scene.stow_points(z, pose, b.size, grasping.slide_out(pose, g))
        return grasping.stow_lane_clear(self.scene, kept, b, pose, g)

    def _reachable_stow(self, b, g, clear, z):  # type: ignore[no-untyped-def]
        """The first of a few cavity poses whose way in is clear at z (`clear`) that the arm
        can stow b at with grasp g around the object at z; None when none is found."""
        for pose in itertools.islice(clear, STOW_TRIES):
            if pose is None:
                break  # no fit passes: the way in is blocked everywhere
            p2 = BoxPose(b.name, pose, "stow", grasp=g)
            if self._conf(b, p2, g, z):
                return (p2,)
        return None

    def _conf(  # type: ignore[no-untyped-def]
        self, b: KnownBox, p: BoxPose, g: Any, z: LatentState | None, predicted: bool = False
    ):
        """The checked configuration of grasp g on box b at p around the object at z (None:
        past the table and the other boxes alone): a stow pose's `grasping.stow_conf`, else
        the pick (or table placing) `grasping.grasp_conf`. Made once per (p, g, z), so a
        configuration a stow pose was chosen for is the one its pick-and-place uses.
        `predicted`: a stow pose at a predicted z around z's own decoded surface."""
        if p.kind == "stow" and z is not None and not z.observed and not predicted:
            # the body stands where it was observed, only the door moves: a predicted state
            # takes the configuration found around the observed one where the observed door
            # leaves the way in clear (else past the table and boxes), and the learned check
            # certifies its slide against the state (`_pick_place`), as the paper checks
            # every predicted state
            if self._lane_clear(b, p.pose, g, self.z0):
                return self._conf(b, p, g, self.z0) or self._conf(b, p, g, None)
            # the observed door stands in the way: an arm clear of the state's own decoded
            # surface (one past the table alone put the forearm into the open door, and the
            # carry to it never planned)
            return self._conf(b, p, g, z, predicted=True)
        key = (p, id(g), z)
        if key not in self._confs:
            with preserved_configuration(self.scene.panda):
                if p.kind == "stow":
                    restarts = grasping.STOW_RESTARTS if z is not None else 20
                    conf = self._stow_conf(b, p.pose, g, z, restarts)
                else:
                    obstacles = (
                        self.scene.static_obstacles(exclude=(b.name,))
                        if z is None
                        else self.state_obstacles(z, exclude=(b.name,))
                    )
                    conf = grasping.grasp_conf(self.scene, b, p.pose, g, self.rng, obstacles)
            self._confs[key] = (g, conf)
        return self._confs[key][1]

    def _stow_conf(self, b, pose, g, z, restarts):  # type: ignore[no-untyped-def]
        """`grasping.stow_conf` of b at pose with grasp g around the object at z (None:
        past the table and the other boxes alone)."""
        static = self.scene.static_obstacles(exclude=(b.name,))
        if z is None:
            inside = outside = static
        else:
            lane = self.scene.stow_obstacles(z, pose, b.size, grasping.slide_out(pose, g))
            inside = [*static, *lane]
            outside = self.transit_obstacles(z, exclude=(b.name,))
        return grasping.stow_conf(self.scene, b, pose, g, self.rng, inside, outside, restarts)

    def cfree_pose(self, b: KnownBox, p: BoxPose, b2: KnownBox, p2: BoxPose) -> bool:
        """Box b at p and another box b2 at p2 apart (true geometry)."""
        c = self.scene.client
        a, d = self.scene.box_probe(b.size), self.scene.box_probe(b2.size, second=True)
        c.resetBasePositionAndOrientation(a, p.pose[:3].tolist(), p.pose[3:].tolist())
        c.resetBasePositionAndOrientation(d, p2.pose[:3].tolist(), p2.pose[3:].tolist())
        return not c.getClosestPoints(a, d, 0.005)

    def pick_place_gen(  # type: ignore[no-untyped-def]
        self, b: KnownBox, p1: BoxPose, p2: BoxPose, o: str, z: LatentState
    ):
        """Pick b at p1 and place it at p2 with the object at z: each call tries one grasp
        (the stow pose's own, or a fresh one) end to end."""
        del o
        grasps = grasping.grasps(b.size, self.rng)
        rest = self.rest(z)
        yaw1, yaw2 = float(upright(p1.pose)[3]), float(upright(p2.pose)[3])
        while True:
            if p2.grasp is not None:
                g = p2.grasp
            else:  # a call plans the next grasp that reaches both ends from the robot's side
                g = next((g for g in itertools.islice(grasps, GRASP_ROUND)
                          if grasping.reaches_ahead(g, yaw1)
                          and grasping.reaches_ahead(g, yaw2)), None)  # fmt: skip
            if g is None:
                yield None
                continue
            if not (grasping.reaches_ahead(g, yaw1) and grasping.reaches_ahead(g, yaw2)):
                return  # the stow pose's one grasp does not reach the box at p1
            if p2.grasp is not None and not (self._conf(b, p1, g, z) and self._conf(b, p2, g, z)):
                return  # the stow pose's one grasp picks or places nowhere around z
            yield self._pick_place(b, p1, p2, g, z, rest)

    def _pick_place(self, b, p1, p2, g, z, rest):  # type: ignore[no-untyped-def]
        # both ends' configurations clear the object as it stands at z (a stow pose's too:
        # the arm reaches in past the door as the state has it)
        stow = p2.kind == "stow"
        pick = self._conf(b, p1, g, z)
        if pick is None:
            return None
        place = self._conf(b, p2, g, z)
        if place is None:
            return None
        held = grasping.attachment(self.scene, b, g)
        to_pick = self._rrt(rest, pick.q, z, None)
        if to_pick is None:
            return None
        # a stowed box is carried to where it slides in (the slide's outer end)
        carry_end = place.slide[-1] if stow else place.lift[-1]
        carry = self._rrt(pick.lift[-1], carry_end, z, held, exclude=(b.name,))
        if carry is None:
            return None
        insert = place.slide[::-1] if stow else None
        lower, retreat = place.lift[::-1], place.approach[::-1]
        if stow and place.leave is not None:  # the empty hand leaves the cavity straight
            retreat = np.concatenate([retreat, place.leave[1:]])
        if (
            stow
            and not z.observed
            and self._segments_hit(z, [(insert, held), (lower, held), (retreat, None)])
        ):
            return None
        to_rest = self._rrt(retreat[-1], rest, z, None)
        if to_rest is None:
            return None
        segments = [
            ("to_pick", to_pick, None),
            ("approach", pick.approach, None),
            ("lift", pick.lift, b.name),
            ("carry", carry, b.name),
            ("insert", insert, b.name),
            ("lower", lower, b.name),
            ("retreat", retreat, None),
            ("to_rest", to_rest, None),
        ]
        segments = [seg for seg in segments if seg[1] is not None]  # a table place slides not
        return (Motion(carry, held=(b.name, g), segments=segments),)

    # --- motions ------------------------------------------------------------------------------

    def _rrt(self, qa, qb, z, att, exclude=(), contact=(False, False)):  # type: ignore[no-untyped-def]
        """A collision-free path qa -> qb around the object at z (and the table and boxes),
        certified against a predicted z by the learned check, or None. `contact`: whether
        the path starts / ends where a push touches the object (those rows are not read by
        the learned check)."""
        obstacles = self.transit_obstacles(z, exclude=exclude)
        for _ in range(self.cfg.motion_tries):
            cfg = MotionConfig(
                time_limit_s=self.cfg.motion_time_s,
                seed=self.cfg.seed * 1000 + next(self._motion_seed),
                margin=self.cfg.motion_margin,
            )
            with preserved_configuration(self.scene.panda):
                kw = grasping.attach_kw(att)
                plan = plan_motion(self.scene.panda, qa, qb, obstacles, cfg, **kw)
                if plan.solved and (
                    z.observed or not self._learned_hits(plan.path, z, att, contact)
                ):
                    return plan.path
                if not plan.solved and plan.reason and "invalid" in plan.reason:
                    return None  # an end in collision: another seed will not help
        return None

    def _learned_hits(self, path, z, att, contact) -> bool:  # type: ignore[no-untyped-def]
        """The learned check of a path against a predicted state, leaving out the rows next
        to a push's start or end (where the tool meets the door on purpose)."""
        keep = np.ones(len(path), dtype=bool)
        for touches, end in zip(contact, (0, -1), strict=True):
            if touches:
                keep &= np.linalg.norm(path - path[end], axis=1) > CONTACT_ROWS
        if not np.any(keep):
            return False
        held = grasping.held_box(att)
        return path_hits_state(
            self.client, self.scene.panda, path[keep], z, self.cfg.check_step, held
        )

    def _segments_hit(self, z: LatentState, segments) -> bool:  # type: ignore[no-untyped-def]
        """Does the learned check put the straight segments at the placing end (sliding in
        and lowering with the box, retreating without) into the predicted object at z?
        (Their geometry against its points is checked where they are made.)"""
        with preserved_configuration(self.scene.panda):
            for path, att in segments:
                if path is None:
                    continue
                rows = path[:-1] if att is not None else path[1:]
                if len(rows) and path_hits_state(
                    self.client, self.scene.panda, rows, z, 0.05, grasping.held_box(att)
                ):
                    return True
        return False

    def cfree_traj(self, t: Motion, b: KnownBox, b2: KnownBox, p2: BoxPose) -> bool:
        """The motion carrying b (every segment, with the box) clear of box b2 at p2."""
        del b  # in the domain only: a motion is tested against the boxes it does not carry
        for _, path, held_name in t.segments or [("path", t.path, None)]:
            att = None
            if held_name is not None and t.held is not None:
                box = self.scene.problem.boxes[held_name]
                att = grasping.attachment(self.scene, box, t.held[1])
            if self._path_hits_box(path, b2, p2, att):
                return False
        return True

    def _path_hits_box(self, path: np.ndarray, b2: KnownBox, p2: BoxPose, att: Any) -> bool:
        """Does the arm (with the box `att` holds) along `path` touch box b2 at p2?"""
        if path is None or not len(path):
            return False
        probe = self.scene.box_probe(b2.size)
        self.scene.client.resetBasePositionAndOrientation(
            probe, p2.pose[:3].tolist(), p2.pose[3:].tolist()
        )
        rows = path[:: max(1, len(path) // 40)]
        with preserved_configuration(self.scene.panda):
            return not path_is_valid(
                self.scene.panda, rows, [probe], margin=0.0, **grasping.attach_kw(att)
            )

    # --- the stream list ------------------------------------------------------------------------

    def streams(self) -> list[Stream]:
        cheap = StreamInfo(p_success=0.95, overhead=0.05, eager=True)
        learned_test = StreamInfo(p_success=0.8, overhead=0.3)
        # a door test is one classifier call on an observed state, arithmetic on a
        # predicted one: decided as soon as a state is real, so no plan relies on a door
        # predicate its state is known not to hold
        door_test = StreamInfo(p_success=0.5, overhead=0.05, eager=True)
        push_specs = (
            [("diffpush-closed", "fully_closed"), ("diffpush-open", "fully_open")]
            if self.cfg.sampling == "conditional"
            else [("diffpush-forward", None)]
        )
        out = [
            stream(
                name,
                ["?o", "?z1"],
                ["(articulated ?o)", "(latent ?o ?z1)"],
                ["?tr", "?z2"],
                ["(latent ?o ?z2)", "(pushtraj ?tr)", "(diffpush ?o ?z1 ?tr ?z2)"],
                self.push_gen(goal),
                info=StreamInfo(p_success=0.5, overhead=2.0),
            )
            for name, goal in push_specs
        ]
        out += [
            stream(
                "door-closed",
                ["?o", "?z"],
                ["(latent ?o ?z)"],
                [],
                ["(doorclosed ?o ?z)"],
                self.door_test("fully_closed"),
                kind="test",
                info=door_test,
            ),
            stream(
                "door-open",
                ["?o", "?z"],
                ["(latent ?o ?z)"],
                [],
                ["(dooropen ?o ?z)"],
                self.door_test("fully_open"),
                kind="test",
                info=door_test,
            ),
            stream(
                "sample-table-pose",
                ["?b"],
                ["(box ?b)"],
                ["?p"],
                ["(pose ?b ?p)", "(tablepose ?b ?p)", "(pickable ?b ?p)"],
                self.table_pose_gen,
                info=StreamInfo(p_success=0.9, overhead=0.1),
            ),
            stream(
                "sample-stow-pose",
                ["?b", "?p1", "?o", "?z"],
                ["(pickable ?b ?p1)", "(latent ?o ?z)"],
                ["?p"],
                [
                    "(pose ?b ?p)",
                    "(stowpose ?b ?p)",
                    "(stowat ?b ?p ?o ?z)",
                    "(stowfor ?b ?p1 ?p ?o ?z)",
                ],
                self.stow_pose_gen,
                info=StreamInfo(p_success=0.7, overhead=0.3),
            ),
            # picking and placing on the table, and stowing at a pose sampled for the same
            # pick and state (the way in clear there): one generator, two domains
            stream(
                "plan-pick-place",
                ["?b", "?p1", "?p2", "?o", "?z"],
                ["(pickable ?b ?p1)", "(tablepose ?b ?p2)", "(latent ?o ?z)"],
                ["?t"],
                ["(traj ?t)", "(carries ?t ?b)", "(pickplace ?b ?p1 ?p2 ?t ?o ?z)"],
                self.pick_place_gen,
                info=StreamInfo(p_success=0.5, overhead=2.0),
            ),
            stream(
                "plan-stow",
                ["?b", "?p1", "?p2", "?o", "?z"],
                ["(stowfor ?b ?p1 ?p2 ?o ?z)"],
                ["?t"],
                ["(traj ?t)", "(carries ?t ?b)", "(pickplace ?b ?p1 ?p2 ?t ?o ?z)"],
                self.pick_place_gen,
                info=StreamInfo(p_success=0.5, overhead=2.0),
            ),
            stream(
                "cfree-pose",
                ["?b", "?p", "?b2", "?p2"],
                ["(pose ?b ?p)", "(other ?b ?b2)", "(pose ?b2 ?p2)"],
                [],
                ["(cfreepose ?b ?p ?b2 ?p2)"],
                self.cfree_pose,
                kind="test",
                info=cheap,
            ),
            stream(
                "cfree-traj",
                ["?t", "?b", "?b2", "?p2"],
                ["(carries ?t ?b)", "(other ?b ?b2)", "(pose ?b2 ?p2)"],
                [],
                ["(cfreetraj ?t ?b2 ?p2)"],
                self.cfree_traj,
                kind="test",
                info=cheap,
            ),
            stream(
                "cfree-push",
                ["?tr", "?b2", "?p2"],
                ["(pushtraj ?tr)", "(pose ?b2 ?p2)"],
                [],
                ["(cfreepush ?tr ?b2 ?p2)"],
                self.cfree_push,
                kind="test",
                info=learned_test,
            ),
            # the object at z clear of a box placed there: a table pose at any state, a stow
            # pose at the state it was sampled for
            stream(
                "cfree-place",
                ["?b", "?p", "?o", "?z"],
                ["(tablepose ?b ?p)", "(latent ?o ?z)"],
                [],
                ["(cfreeplace ?b ?p ?o ?z)"],
                self.cfree_place,
                kind="test",
                info=learned_test,
            ),
            stream(
                "cfree-stow",
                ["?b", "?p", "?o", "?z"],
                ["(stowat ?b ?p ?o ?z)"],
                [],
                ["(cfreeplace ?b ?p ?o ?z)"],
                self.cfree_place,
                kind="test",
                info=learned_test,
            ),
        ]
        return out


__all__ = ["THRESHOLD", "MicrowaveStreams", "StreamConfig", "upright"]
