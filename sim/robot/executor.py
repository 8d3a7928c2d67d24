"""Execute pick-and-place plans with the Panda in a built task scene, under physics.

The ground-truth side of planning: `SceneExecutor` drives the Panda of a
`sim.scene.build_scene(spec, with_robot=True)` scene in the scene's own client. Joint paths
[n, 8] = [rail, panda_joint1..7] are tracked by position motors at the Panda's rated
efforts (`sim.push.arm.path_times` sets the timing); the fingers keep whatever command they
last got (open, or squeezing a box); the door stays passive with the friction motor that
build_scene gave it.

Grasping is physical up to the moment both fingers touch the box: the fingers close with
the Panda hand's continuous force (20 N per finger) until they stall, and only if BOTH
fingers then touch the box is it attached to the hand by a fixed constraint (the fingers
keep squeezing). From then on the constraint, not friction, holds the box: a simplification
of a real grasp, which could slip. `release()` removes the constraint and opens the fingers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from sim.objects.urdf_asset import ArticulatedAsset
from sim.push.arm import ArmExecConfig, check_times, path_times
from sim.robot.panda import ARM_JOINTS, FINGER_JOINTS, RAIL_JOINT, Panda
from sim.scene import TABLE_CENTER_XY, TABLE_SIZE, BuiltScene
from sim.world import TIME_STEP

__all__ = [
    "FINGER_OPEN",
    "FollowResult",
    "GraspResult",
    "ReleaseResult",
    "SceneExecutor",
]

CONFIG_JOINTS = (RAIL_JOINT, *ARM_JOINTS)
FINGER_OPEN = 0.04  # m per finger, the Panda hand's limit
HOLDING_LINKS = frozenset({"panda_hand", "panda_leftfinger", "panda_rightfinger"})
HOLD_MAX_FORCE = 200.0  # N, the fixed constraint's limit (the box weighs ~2-5 N)
STALL_SPEED = 2e-3  # m/s: a finger slower than this has stopped
STALL_STEPS = 12  # ... for this many steps in a row
START_TOLERANCE = 0.05  # rad / m: a path must start this close to the commanded config
ON_TABLE_TOLERANCE = 0.015  # m: a box whose lowest corner is this close to the top rests on it


@dataclass
class FollowResult:
    """Outcome of tracking a joint path.

    max_tracking_error: max |commanded - actual| over the 8 joints and all steps (rad / m).
    final_tracking_error: the same at the last step.
    touched: robot link name -> sorted scene names ("microwave", "table", box names) it was
        in contact with at any step.
    held_touched: scene names the held box touched (the robot excluded); [] when none held.
    door_trace: [S] door angle (rad) after every physics step.
    sim_steps: physics steps taken.
    """

    max_tracking_error: float
    final_tracking_error: float
    touched: dict[str, list[str]]
    held_touched: list[str]
    door_trace: np.ndarray = field(repr=False)
    sim_steps: int

    @property
    def unexpected(self) -> dict[str, list[str]]:
        """Contacts of links other than the hand and fingers (the arm brushing something)."""
        return {k: v for k, v in self.touched.items() if k not in HOLDING_LINKS}


@dataclass
class GraspResult:
    """Outcome of `SceneExecutor.grasp`.

    success: both fingers touch the box and it is attached by a fixed constraint.
    left_contact / right_contact: which fingers touch the box after closing.
    opening: distance between the fingers after closing (m, sum of the finger joints).
    width_error: opening minus the expected width (m), when a width was given.
    constraint: PyBullet constraint id holding the box, None when nothing was attached.
    reason: why it failed (None on success).
    """

    box: str
    success: bool
    left_contact: bool
    right_contact: bool
    opening: float
    width_error: float | None
    constraint: int | None
    sim_steps: int
    reason: str | None = None


@dataclass
class ReleaseResult:
    """Outcome of `SceneExecutor.release`: the box let go, its pose after settling."""

    box: str | None
    pose: np.ndarray | None
    settled: bool
    sim_steps: int


class SceneExecutor:
    """Runs the Panda of a built scene under physics: follow paths, grasp, release.

    `scene` must come from `build_scene(spec, with_robot=True)`; the executor uses its
    client, its bodies and names. At construction the motors start holding the robot's
    current configuration and finger opening.
    """

    def __init__(self, scene: BuiltScene, cfg: ArmExecConfig | None = None) -> None:
        if not isinstance(scene.robot, Panda):
            raise ValueError("scene has no Panda: build it with build_scene(spec, with_robot=True)")
        self.scene = scene
        self.cfg = cfg or ArmExecConfig()
        self.client = scene.client
        self.robot: Panda = scene.robot
        self.client.setTimeStep(TIME_STEP)
        c, body = self.client, self.robot.body
        self._joints = [self.robot.joint[n] for n in CONFIG_JOINTS]
        self._fingers = [self.robot.joint[n] for n in FINGER_JOINTS]
        self._left = self.robot.link["panda_leftfinger"]
        self._right = self.robot.link["panda_rightfinger"]
        self._hand = self.robot.link["panda_hand"]
        self._link_names = {v: k for k, v in self.robot.link.items()}
        # the rated efforts of [rail, arm] from the URDF (87 / 12 Nm, rail 500 N)
        self._efforts = [
            self.cfg.force_scale * float(c.getJointInfo(body, j)[10]) for j in self._joints
        ]
        self.names: dict[int, str] = {scene.microwave: "microwave", scene.table: "table"}
        self.names.update({b: n for n, b in scene.boxes.items()})
        self._asset = ArticulatedAsset.from_dict(dict(scene.spec.asset))
        self._door = next(
            i
            for i in range(c.getNumJoints(scene.microwave))
            if c.getJointInfo(scene.microwave, i)[1].decode() == self._asset.door_joint
        )
        self._q_cmd = self.config()
        self._finger_cmd = float(np.mean([s[0] for s in c.getJointStates(body, self._fingers)]))
        self._held: str | None = None
        self._constraint: int | None = None
        self._command(self._q_cmd)

    # -- state ------------------------------------------------------------------------------
    def config(self) -> np.ndarray:
        """The robot's actual [rail, 7 arm joints]."""
        states = self.client.getJointStates(self.robot.body, self._joints)
        return np.array([s[0] for s in states], dtype=np.float64)

    @property
    def commanded(self) -> np.ndarray:
        """The configuration the motors hold now (plan the next path from here)."""
        return self._q_cmd.copy()

    @property
    def held(self) -> str | None:
        """Name of the box attached to the hand, or None."""
        return self._held

    def fingers(self) -> tuple[float, float]:
        """The two finger joints (m)."""
        states = self.client.getJointStates(self.robot.body, self._fingers)
        return float(states[0][0]), float(states[1][0])

    def door_angle(self) -> float:
        """The door's opening angle (rad, 0 closed)."""
        q = self.client.getJointState(self.scene.microwave, self._door)[0]
        return float(self._asset.angle_from_joint(q))

    def box_pose(self, name: str) -> np.ndarray:
        """7-vector: centre xyz (m) + quaternion xyzw, world frame."""
        pos, orn = self.client.getBasePositionAndOrientation(self._box(name))
        return np.array([*pos, *orn], dtype=np.float64)

    def fallen(self, name: str) -> bool:
        """The box's centre is below the table top or outside the table's footprint."""
        x, y, z = self.box_pose(name)[:3]
        top = self.scene.spec.table_top_z
        inside = (
            abs(x - TABLE_CENTER_XY[0]) <= TABLE_SIZE[0] / 2
            and abs(y - TABLE_CENTER_XY[1]) <= TABLE_SIZE[1] / 2
        )
        return bool(z < top or not inside)

    def on_table(self, name: str) -> bool:
        """The box rests on the table top: not fallen, lowest point at the top (1.5 cm),
        not held."""
        if self.fallen(name) or self._held == name:
            return False
        lo, _ = self.client.getAABB(self._box(name))
        return bool(abs(lo[2] - self.scene.spec.table_top_z) <= ON_TABLE_TOLERANCE)

    # -- motion ---------------------------------------------------------------------------
    def follow(
        self, path: np.ndarray, times: np.ndarray | None = None, settle_s: float = 0.1
    ) -> FollowResult:
        """Track `path` [n, 8] (from the commanded configuration, within 0.05 rad / m of
        it) linearly in joint space between rows; `times` [n] (s, strictly increasing) says
        when each row is reached, by default `sim.push.arm.path_times` at the speed caps.
        Then hold the last row for `settle_s`. The fingers keep their command."""
        t_path = path_times(path, self.cfg)  # also validates the path's shape and values
        q_path = np.asarray(path, dtype=np.float64)
        if times is not None:
            t_path = check_times(times, len(q_path))
        lo, hi = zip(*(self.robot.limits(n) for n in CONFIG_JOINTS), strict=True)
        bad = np.flatnonzero(np.any((q_path < np.array(lo) - 1e-9) | (q_path > hi), axis=0))
        if len(bad):
            raise ValueError(f"path leaves the joint limits of {[CONFIG_JOINTS[i] for i in bad]}")
        gap = float(np.max(np.abs(q_path[0] - self._q_cmd)))
        if gap > START_TOLERANCE:
            raise ValueError(
                f"path starts {gap:.3f} rad / m from the commanded configuration; plan from "
                "SceneExecutor.commanded"
            )
        if not (np.isfinite(settle_s) and settle_s >= 0):
            raise ValueError(f"settle_s must be >= 0, got {settle_s!r}")
        n_steps = max(1, int(np.ceil((t_path[-1] - t_path[0]) / TIME_STEP)))
        t_cmd = np.minimum(t_path[0] + TIME_STEP * np.arange(1, n_steps + 1), t_path[-1])
        q_cmds = np.stack([np.interp(t_cmd, t_path, q_path[:, j]) for j in range(8)], axis=1)
        rec = _Recorder(self)
        prev = self._q_cmd
        for q in q_cmds:
            self._command(q, (q - prev) / TIME_STEP)
            rec.step(q)
            prev = q
        self._command(q_path[-1])
        for _ in range(int(round(settle_s / TIME_STEP))):
            rec.step(q_path[-1])
        return rec.result()

    def settle(self, seconds: float) -> FollowResult:
        """Step physics for `seconds` with every motor holding its command."""
        if not (np.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"seconds must be >= 0, got {seconds!r}")
        rec = _Recorder(self)
        self._command(self._q_cmd)
        for _ in range(int(round(seconds / TIME_STEP))):
            rec.step(self._q_cmd)
        return rec.result()

    # -- the hand -------------------------------------------------------------------------
    def grasp(
        self, box_name: str, width: float | None = None, timeout_s: float = 1.5
    ) -> GraspResult:
        """Close the fingers on `box_name` with the hand's force (`cfg.finger_force`, 20 N
        per finger) until they stall; attach the box to the hand with a fixed constraint
        only if BOTH fingers then touch it, and keep the fingers squeezing. Otherwise
        nothing is attached (the fingers stay closed; `open_fingers` opens them).
        `width` (m), the expected opening at contact, is only compared with the measured
        one (`width_error`)."""
        box = self._box(box_name)
        if self._held is not None:
            raise RuntimeError(f"already holding {self._held!r}; release() it first")
        self._finger_cmd = 0.0
        self._command(self._q_cmd)
        steps, still = 0, 0
        for _ in range(int(round(timeout_s / TIME_STEP))):
            self.client.stepSimulation()
            steps += 1
            v = [s[1] for s in self.client.getJointStates(self.robot.body, self._fingers)]
            still = still + 1 if max(abs(x) for x in v) < STALL_SPEED else 0
            if steps > 20 and still >= STALL_STEPS:
                break
        c, rb = self.client, self.robot.body
        left = bool(c.getContactPoints(rb, box, self._left, -1))
        right = bool(c.getContactPoints(rb, box, self._right, -1))
        opening = float(sum(self.fingers()))
        werr = None if width is None else opening - float(width)
        if not (left and right):
            which = "neither finger" if not (left or right) else "only one finger"
            return GraspResult(
                box_name, False, left, right, opening, werr, None, steps, f"{which} touches it"
            )
        hand = c.getLinkState(rb, self._hand)
        bpos, born = c.getBasePositionAndOrientation(box)
        # constraint frames are relative to the link's centre of mass (getLinkState[0:2])
        inv_pos, inv_orn = c.invertTransform(hand[0], hand[1])
        rel_pos, rel_orn = c.multiplyTransforms(inv_pos, inv_orn, bpos, born)
        cid = c.createConstraint(
            rb, self._hand, box, -1, p.JOINT_FIXED, [0, 0, 0], rel_pos, [0, 0, 0], rel_orn
        )
        c.changeConstraint(cid, maxForce=HOLD_MAX_FORCE)
        self._constraint, self._held = int(cid), box_name
        return GraspResult(box_name, True, left, right, opening, werr, int(cid), steps)

    def release(self, settle_s: float = 1.0) -> ReleaseResult:
        """Remove the constraint (if any), open the fingers, and step until the fingers are
        open and the box has come to rest (at most `settle_s` after the fingers opened)."""
        name = self._held
        if self._constraint is not None:
            self.client.removeConstraint(self._constraint)
        self._constraint, self._held = None, None
        steps = self.open_fingers()
        settled = name is None
        if name is not None:
            box, still = self._box(name), 0
            for _ in range(int(round(settle_s / TIME_STEP))):
                self.client.stepSimulation()
                steps += 1
                lin, ang = self.client.getBaseVelocity(box)
                moving = np.linalg.norm(lin) > 5e-3 or np.linalg.norm(ang) > 5e-2
                still = 0 if moving else still + 1
                if still >= 24:
                    settled = True
                    break
        pose = None if name is None else self.box_pose(name)
        return ReleaseResult(name, pose, settled, steps)

    def open_fingers(self, timeout_s: float = 1.0) -> int:
        """Open the fingers to 0.04 m each; returns the physics steps taken."""
        self._finger_cmd = FINGER_OPEN
        self._command(self._q_cmd)
        steps = 0
        for _ in range(int(round(timeout_s / TIME_STEP))):
            self.client.stepSimulation()
            steps += 1
            if min(self.fingers()) > FINGER_OPEN - 0.002:
                break
        return steps

    # -- helpers ----------------------------------------------------------------------------
    def _box(self, name: str) -> int:
        if name not in self.scene.boxes:
            raise KeyError(f"no box named {name!r}; boxes: {sorted(self.scene.boxes)}")
        return self.scene.boxes[name]

    def _command(self, q: np.ndarray, vel: np.ndarray | None = None) -> None:
        """Position motors on [rail, arm] towards `q` (feed-forward `vel`), the fingers
        towards their command at the hand's force."""
        c, cfg, n = self.client, self.cfg, len(self._joints)
        self._q_cmd = np.asarray(q, dtype=np.float64).copy()
        c.setJointMotorControlArray(
            self.robot.body,
            self._joints,
            p.POSITION_CONTROL,
            targetPositions=[float(v) for v in q],
            targetVelocities=[0.0] * n if vel is None else [float(v) for v in vel],
            forces=self._efforts,
            positionGains=[cfg.position_gain] * n,
            velocityGains=[cfg.velocity_gain] * n,
        )
        c.setJointMotorControlArray(
            self.robot.body,
            self._fingers,
            p.POSITION_CONTROL,
            targetPositions=[self._finger_cmd] * 2,
            forces=[cfg.finger_force] * 2,
        )


class _Recorder:
    """Steps physics and collects what `FollowResult` reports."""

    def __init__(self, ex: SceneExecutor) -> None:
        self.ex = ex
        self.touched: dict[str, set[str]] = {}
        self.held_touched: set[str] = set()
        self.door: list[float] = []
        self.max_err = 0.0
        self.last_err = 0.0
        self.steps = 0

    def step(self, q_cmd: np.ndarray) -> None:
        ex, c = self.ex, self.ex.client
        c.stepSimulation()
        self.steps += 1
        rb = ex.robot.body
        for pt in c.getContactPoints(rb):
            other = pt[2]
            if other != rb and other in ex.names:
                link = ex._link_names.get(pt[3], str(pt[3]))
                self.touched.setdefault(link, set()).add(ex.names[other])
        if ex.held is not None:
            held = ex.scene.boxes[ex.held]
            for pt in c.getContactPoints(held):
                if pt[2] != rb and pt[2] in ex.names:
                    self.held_touched.add(ex.names[pt[2]])
        self.last_err = float(np.max(np.abs(ex.config() - q_cmd)))
        self.max_err = max(self.max_err, self.last_err)
        self.door.append(ex.door_angle())

    def result(self) -> FollowResult:
        return FollowResult(
            max_tracking_error=self.max_err,
            final_tracking_error=self.last_err,
            touched={k: sorted(v) for k, v in sorted(self.touched.items())},
            held_touched=sorted(self.held_touched),
            door_trace=np.asarray(self.door, dtype=np.float64),
            sim_steps=self.steps,
        )
