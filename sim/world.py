"""One reusable PyBullet DIRECT world per process, holding loaded articulated assets.

Every evaluation path (execute, observe, labels, collection) goes through `get_world()`, so
a URDF is parsed and loaded once per process and later calls only reset poses and joints.
Object poses are always the pose of the URDF *base link frame* (xyz + quaternion xyzw); the
world converts to PyBullet's base inertial frame internally.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from sim.client import direct_client
from sim.objects.geometry import parse_link_geometry, sample_links
from sim.objects.urdf_asset import ArticulatedAsset, descendants, parse_joints

TIME_STEP = 1.0 / 240.0
POOL_POINTS = 16384  # surface samples kept per asset; full clouds subsample from these
PARK_OFFSET = 1000.0  # unused bodies wait far away so they never interact


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    return np.asarray(p.getMatrixFromQuaternion([float(v) for v in q])).reshape(3, 3)


def pose_to_matrix(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = quat_to_matrix(quat)
    t[:3, 3] = pos
    return t


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])


def check_pose(object_pose: np.ndarray) -> np.ndarray:
    pose = np.asarray(object_pose, dtype=np.float64).reshape(-1)
    if pose.shape != (7,) or not np.all(np.isfinite(pose)):
        raise ValueError(
            f"object_pose must be 7 finite numbers (xyz + quat xyzw), got {object_pose!r}"
        )
    n = np.linalg.norm(pose[3:])
    if n < 1e-6:
        raise ValueError("object_pose quaternion has zero norm")
    pose[3:] /= n
    return pose


@dataclass
class LoadedAsset:
    """An asset's body in a world, with everything needed to drive and sample it."""

    asset: ArticulatedAsset
    body: int
    door_index: int  # pybullet joint index of the door joint (== door link index)
    door_links: list[int]  # door link and everything rigidly below it
    link_index: dict[str, int]  # URDF link name -> pybullet link index (base = -1)
    inertial_pos: np.ndarray
    inertial_orn: np.ndarray
    pool: dict[int, np.ndarray] = field(default_factory=dict)  # link index -> points (link frame)
    door_points_local: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    # Door model (door link frame): hinge point, opening axis, radial / opening directions,
    # and door points in (r, v, h) = (from hinge, along opening motion, along axis).
    hinge_point_local: np.ndarray = field(default_factory=lambda: np.zeros(3))
    hinge_axis_local: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    e_r_local: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    e_v_local: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    door_rvh: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    front_local: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    center_local: np.ndarray = field(default_factory=lambda: np.zeros(3))
    bottom_local_z: float = 0.0  # lowest surface point of the closed object, base frame z
    park_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))


# Every body in the client is simulated at every step, parked or not: with all 240 training
# assets loaded a step cost 1.5 ms and a push 1.2 s, against 32 ms with 10 loaded. So at most
# this many asset bodies stay in the client (least recently used ones are removed; their
# geometry and door model stay cached and the body is reloaded on the next use).
MAX_RESIDENT_BODIES = 8


class World:
    """A PyBullet DIRECT client plus cached assets; not thread-safe (one per process)."""

    def __init__(self, max_resident: int = MAX_RESIDENT_BODIES) -> None:
        self.client = direct_client()
        self.client.setTimeStep(TIME_STEP)
        self.client.setGravity(0, 0, -9.81)
        self.loaded: dict[str, LoadedAsset] = {}
        # keys whose body is in the client, least recently used first
        self.resident: list[str] = []
        self.max_resident = max(2, max_resident)  # the active body and the one being used
        self.active: str | None = None
        self._gripper = None

    # -- assets -------------------------------------------------------------------------
    def _load_body(self, asset: ArticulatedAsset, park: np.ndarray) -> int:
        return self.client.loadURDF(asset.urdf_path, park.tolist(), useFixedBase=True)

    def _configure_body(self, la: LoadedAsset) -> None:
        c = self.client
        c.changeDynamics(
            la.body, la.door_index, jointDamping=la.asset.door_damping, linearDamping=0.0
        )
        for link in la.door_links:
            c.changeDynamics(la.body, link, lateralFriction=0.4)

    def _touch(self, key: str) -> None:
        """Mark `key`'s body as just used, making it resident and evicting the LRU others."""
        if key in self.resident:
            self.resident.remove(key)
        else:
            la = self.loaded[key]
            la.body = self._load_body(la.asset, la.park_pos)
            self._configure_body(la)
        self.resident.append(key)
        self._evict(keep=key)

    def _evict(self, keep: str) -> None:
        while len(self.resident) > self.max_resident:
            old = next(k for k in self.resident if k not in (self.active, keep))
            self.resident.remove(old)
            self.client.removeBody(self.loaded[old].body)
            self.loaded[old].body = -1

    def load(self, asset: ArticulatedAsset) -> LoadedAsset:
        key = asset.asset_id + "|" + asset.urdf_path
        if key in self.loaded:
            self._touch(key)
            return self.loaded[key]
        c = self.client
        park = np.array([PARK_OFFSET + 5.0 * len(self.loaded), PARK_OFFSET, 0.0])
        body = self._load_body(asset, park)
        link_index = {c.getBodyInfo(body)[0].decode(): -1}
        door_index = -1
        for i in range(c.getNumJoints(body)):
            info = c.getJointInfo(body, i)
            link_index[info[12].decode()] = i
            if info[1].decode() == asset.door_joint:
                door_index = i
        if door_index < 0:
            raise ValueError(f"door joint {asset.door_joint!r} not found in {asset.urdf_path}")
        joints = parse_joints(asset.urdf_path)
        door_names = descendants(joints, asset.door_link)
        door_links = [link_index[n] for n in door_names if n in link_index]
        dyn = c.getDynamicsInfo(body, -1)
        la = LoadedAsset(
            asset=asset,
            body=body,
            door_index=door_index,
            door_links=door_links,
            link_index=link_index,
            inertial_pos=np.asarray(dyn[3]),
            inertial_orn=np.asarray(dyn[4]),
            park_pos=park,
        )
        self._configure_body(la)
        # Surface pool: deterministic per asset so full clouds do not depend on load order.
        seed = int(hashlib.sha1(asset.asset_id.encode()).hexdigest()[:15], 16)
        rng = np.random.default_rng(seed)
        geoms = parse_link_geometry(asset.urdf_path)
        samples = sample_links(geoms, POOL_POINTS, rng)
        la.pool = {link_index[k]: v for k, v in samples.items() if k in link_index and len(v)}
        self._init_door_model(la)
        self.loaded[key] = la
        self.resident.append(key)
        self._evict(keep=key)
        return la

    def _init_door_model(self, la: LoadedAsset) -> None:
        """Door geometry in the door link frame, found numerically (no URDF conventions).

        The hinge axis is measured from how the door link rotates when the door angle grows,
        so the axis already points the "opening" way whatever the joint's sign convention.
        """
        self.set_pose(la, np.concatenate([la.park_pos, [0, 0, 0, 1]]))
        self.set_angle(la, 0.0)
        t0 = self.link_frame(la, la.door_index)
        base0 = self.link_frame(la, -1)
        delta = 0.1
        self.set_angle(la, delta)
        t1 = self.link_frame(la, la.door_index)
        self.set_angle(la, 0.0)
        r_rel = t1[:3, :3] @ t0[:3, :3].T
        w = np.array(
            [r_rel[2, 1] - r_rel[1, 2], r_rel[0, 2] - r_rel[2, 0], r_rel[1, 0] - r_rel[0, 1]]
        )
        if np.linalg.norm(w) < 1e-6:
            raise ValueError(f"door joint {la.asset.door_joint!r} does not rotate its link")
        axis_w = w / np.linalg.norm(w)
        # Hinge point c: o1 = R (o0 - c) + c  =>  (I - R) c = o1 - R o0 (least squares).
        rhs = t1[:3, 3] - r_rel @ t0[:3, 3]
        c = np.linalg.lstsq(np.eye(3) - r_rel, rhs, rcond=None)[0]
        c = c + ((t0[:3, 3] - c) @ axis_w) * axis_w  # the point on the axis nearest the link origin
        inv = np.linalg.inv(t0)
        pts = []
        for link in la.door_links:
            if link in la.pool:
                tw = self.link_frame(la, link)
                pw = la.pool[link] @ tw[:3, :3].T + tw[:3, 3]
                pts.append(pw @ inv[:3, :3].T + inv[:3, 3])
        if not pts:
            raise ValueError(
                f"door link {la.asset.door_link!r} of {la.asset.urdf_path} has no geometry"
            )
        door_l = np.concatenate(pts)
        a_l = t0[:3, :3].T @ axis_w
        c_l = inv[:3, :3] @ c + inv[:3, 3]
        rel = door_l - c_l
        # e_r: the door's long in-plane direction (PCA perpendicular to the axis), pointing
        # from the hinge towards the free edge; the door's thin direction is then e_v.
        flat = rel - np.outer(rel @ a_l, a_l)
        _, _, vt = np.linalg.svd(flat - flat.mean(axis=0), full_matrices=False)
        e_r = vt[0] - (vt[0] @ a_l) * a_l
        e_r /= max(np.linalg.norm(e_r), 1e-9)
        if flat.mean(axis=0) @ e_r < 0:
            e_r = -e_r
        e_v = np.cross(a_l, e_r)  # direction a door point moves as the door opens
        la.hinge_point_local = c_l
        la.hinge_axis_local = a_l
        la.e_r_local = e_r
        la.e_v_local = e_v
        la.door_points_local = door_l
        la.door_rvh = np.stack([rel @ e_r, rel @ e_v, rel @ a_l], axis=1)
        # Front normal and centre of the closed object, in the base link frame.
        la.front_local = base0[:3, :3].T @ (t0[:3, :3] @ e_v)
        allw = [
            v @ self.link_frame(la, k)[:3, :3].T + self.link_frame(la, k)[:3, 3]
            for k, v in la.pool.items()
        ]
        allw_arr = np.concatenate(allw)
        ctr = (allw_arr.min(axis=0) + allw_arr.max(axis=0)) / 2
        la.center_local = base0[:3, :3].T @ (ctr - base0[:3, 3])
        la.bottom_local_z = float(((allw_arr - base0[:3, 3]) @ base0[:3, :3])[:, 2].min())

    def activate(
        self, asset: ArticulatedAsset, object_pose: np.ndarray, angle: float
    ) -> LoadedAsset:
        """Load (once), move every other asset away, pose this one and set its door angle."""
        la = self.load(asset)
        key = asset.asset_id + "|" + asset.urdf_path
        if self.active is not None and self.active != key:
            other = self.loaded[self.active]
            self.set_pose(other, np.concatenate([other.park_pos, [0, 0, 0, 1]]))
        self.active = key
        self.set_pose(la, check_pose(object_pose))
        self.set_angle(la, angle)
        return la

    def set_pose(self, la: LoadedAsset, pose: np.ndarray) -> None:
        """Place the URDF base link frame at `pose` (xyz + quat xyzw)."""
        pos, orn = self.client.multiplyTransforms(
            pose[:3].tolist(), pose[3:].tolist(), la.inertial_pos.tolist(), la.inertial_orn.tolist()
        )
        self.client.resetBasePositionAndOrientation(la.body, pos, orn)

    def set_angle(self, la: LoadedAsset, angle: float, friction: bool = True) -> None:
        q = la.asset.joint_from_angle(float(angle))
        self.client.resetJointState(la.body, la.door_index, q, 0.0)
        # A velocity motor with small force is the door's joint friction; the default
        # motor would lock the passive door in place.
        force = la.asset.door_friction if friction else 0.0
        self.client.setJointMotorControl2(
            la.body, la.door_index, p.VELOCITY_CONTROL, targetVelocity=0.0, force=force
        )

    def get_angle(self, la: LoadedAsset) -> float:
        return la.asset.angle_from_joint(self.client.getJointState(la.body, la.door_index)[0])

    def get_velocity(self, la: LoadedAsset) -> float:
        return la.asset.sign * self.client.getJointState(la.body, la.door_index)[1]

    def link_frame(self, la: LoadedAsset, link: int) -> np.ndarray:
        """4x4 world transform of a link's URDF frame."""
        c = self.client
        if link == -1:
            pos, orn = c.getBasePositionAndOrientation(la.body)
            inv_pos, inv_orn = c.invertTransform(la.inertial_pos.tolist(), la.inertial_orn.tolist())
            pos, orn = c.multiplyTransforms(pos, orn, inv_pos, inv_orn)
        else:
            st = c.getLinkState(la.body, link, computeForwardKinematics=True)
            pos, orn = st[4], st[5]
        return pose_to_matrix(np.asarray(pos), np.asarray(orn))

    def surface_points(self, la: LoadedAsset, door_only: bool = False) -> np.ndarray:
        """Every world-frame surface sample (float64) at the current door angle."""
        pts = []
        for link, local in la.pool.items():
            if door_only and link not in la.door_links:
                continue
            t = self.link_frame(la, link)
            pts.append(local @ t[:3, :3].T + t[:3, 3])
        return np.concatenate(pts)

    def full_cloud(
        self,
        la: LoadedAsset,
        n: int,
        rng: np.random.Generator,
        door_only: bool = False,
        surface: np.ndarray | None = None,
    ) -> np.ndarray:
        """`n` world-frame points on the complete surface at the current door angle
        (`surface`: this angle's whole-object `surface_points`, when the caller has them
        already; not with `door_only`, whose points are the door's alone)."""
        if door_only and surface is not None:
            raise ValueError("full_cloud: pass surface or door_only, not both")
        allp = self.surface_points(la, door_only) if surface is None else surface
        idx = rng.choice(len(allp), size=n, replace=len(allp) < n)
        return allp[idx].astype(np.float32)

    def object_aabb(self, la: LoadedAsset) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for link in range(-1, self.client.getNumJoints(la.body)):
            a, b = self.client.getAABB(la.body, link)
            lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        return lo, hi

    def base_frame(self, la: LoadedAsset) -> np.ndarray:
        return self.link_frame(la, -1)

    def center_and_front(self, la: LoadedAsset) -> tuple[np.ndarray, np.ndarray]:
        """World-frame centre of the closed object and its outward front normal."""
        t = self.base_frame(la)
        return t[:3, :3] @ la.center_local + t[:3, 3], t[:3, :3] @ la.front_local

    def door_basis(self, la: LoadedAsset) -> tuple[np.ndarray, np.ndarray]:
        """(origin, 3x3 columns e_r, e_v, axis) of the door's (r, v, h) frame in the world."""
        t = self.link_frame(la, la.door_index)
        rot = t[:3, :3]
        origin = rot @ la.hinge_point_local + t[:3, 3]
        basis = np.stack(
            [rot @ la.e_r_local, rot @ la.e_v_local, rot @ la.hinge_axis_local], axis=1
        )
        return origin, basis

    # -- gripper ------------------------------------------------------------------------
    @property
    def gripper(self):  # type: ignore[no-untyped-def]
        from sim.robot.gripper import DisembodiedGripper

        if self._gripper is None:
            self._gripper = DisembodiedGripper(self.client)
        return self._gripper

    def reset_gripper(self) -> None:
        """Fresh tool body and constraint, so no solver warm-start survives between pushes
        (results then depend only on the inputs, not on what ran before in this process)."""
        if self._gripper is not None:
            self.client.removeConstraint(self._gripper.cid)
            self.client.removeBody(self._gripper.body)
            self._gripper = None


_WORLD: World | None = None
_WORLD_PID: int | None = None


def get_world() -> World:
    """The process-wide world (a fresh one after fork, since clients do not survive fork)."""
    global _WORLD, _WORLD_PID
    if _WORLD is None or _WORLD_PID != os.getpid():
        _WORLD = World()
        _WORLD_PID = os.getpid()
    return _WORLD
