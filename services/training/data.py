"""Dataset reading (the agreed npz shard format) and a synthetic generator for tests.

Layout: ``DIR/<split>/shard_*.npz`` (clouds [M,T,N,3], full_clouds [M,T,K,3], angles [M,T],
q [M,T,3], object_pose [M,7], asset_index [M], traj_seed [M], direction [M]),
``DIR/<split>/collision_*.npz`` (clouds [M,N,3], angles [M], object_pose [M,7],
obstacle_pos [M,3] in the microwave base frame, obstacle_yaw [M], obstacle_size [M,3], label [M])
and ``DIR/<split>/manifest.json``. Poses are (x, y, z, qx, qy, qz, qw) (PyBullet order).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TRAJ_KEYS = (
    "clouds",
    "full_clouds",
    "angles",
    "q",
    "object_pose",
    "asset_index",
    "traj_seed",
    "direction",
)
COLL_KEYS = (
    "clouds",
    "angles",
    "object_pose",
    "obstacle_pos",
    "obstacle_yaw",
    "obstacle_size",
    "label",
)


@dataclass
class TrajectoryData:
    clouds: np.ndarray
    full_clouds: np.ndarray
    angles: np.ndarray
    q: np.ndarray
    object_pose: np.ndarray
    asset_index: np.ndarray
    traj_seed: np.ndarray
    direction: np.ndarray
    # closed-door hinge frame labels (dataset format v2; None for older data)
    hinge_origin: np.ndarray | None = None
    hinge_basis: np.ndarray | None = None
    # door angle after executing q_1..q_{T-1} (angles[:, -1] also includes the retreat q_T)
    final_angle: np.ndarray | None = None
    # the collection slot of each trajectory (what collision labels at its states name)
    slot: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.clouds.shape[0])

    @property
    def has_frames(self) -> bool:
        return self.hinge_origin is not None and self.hinge_basis is not None


@dataclass
class CollisionData:
    clouds: np.ndarray
    angles: np.ndarray
    object_pose: np.ndarray
    obstacle_pos: np.ndarray  # world frame (converted on load)
    obstacle_yaw: np.ndarray  # world frame
    obstacle_size: np.ndarray
    label: np.ndarray
    # obstacle kind per sample (index into sim.dataset.labels.COLLISION_KINDS; 0, the
    # door-sweep boxes, for data collected before the kinds) and the closed door's hinge
    # frame (None for such data)
    kind: np.ndarray | None = None
    hinge_origin: np.ndarray | None = None
    hinge_basis: np.ndarray | None = None
    # labels made at a trajectory's state (`dimsam collect --collision-at-states`): its slot
    # and 0-based step; None for labels of their own scenes
    traj_slot: np.ndarray | None = None
    traj_step: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.clouds.shape[0])

    @property
    def has_frames(self) -> bool:
        return self.hinge_origin is not None and self.hinge_basis is not None


# the obstacle kinds of the collision labels, as sim.dataset.labels.COLLISION_KINDS names
# them (services never import sim)
COLLISION_KINDS = ("door_sweep", "around", "cavity", "reach")
COLL_EXTRA_KEYS = ("obstacle_kind", "hinge_origin", "hinge_basis")
COLL_STATE_KEYS = ("traj_slot", "traj_step")


def _concat(files: list[Path], keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    parts: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    for f in files:
        with np.load(f, allow_pickle=False) as z:
            for k in keys:
                parts[k].append(z[k])
    return {k: np.concatenate(v) for k, v in parts.items()}


def load_trajectories(root: str | Path, split: str) -> TrajectoryData:
    d = Path(root) / split
    files = sorted(d.glob("shard_*.npz"))
    if not files:
        raise FileNotFoundError(f"no shard_*.npz under {d}")
    a = _concat(files, TRAJ_KEYS)
    frames: dict[str, np.ndarray | None] = {"hinge_origin": None, "hinge_basis": None}
    try:
        f = _concat(files, tuple(frames))
        frames = {k: v.astype(np.float32) for k, v in f.items()}
    except KeyError:  # format v1: no hinge labels
        pass
    try:
        final = _concat(files, ("final_angle",))["final_angle"].astype(np.float32)
    except KeyError:
        final = None
    try:
        slot = _concat(files, ("slot",))["slot"].astype(np.int64)
    except KeyError:
        slot = None
    return TrajectoryData(
        **frames,
        final_angle=final,
        slot=slot,
        clouds=a["clouds"].astype(np.float32),
        full_clouds=a["full_clouds"].astype(np.float32),
        angles=a["angles"].astype(np.float32),
        q=a["q"].astype(np.float32),
        object_pose=a["object_pose"].astype(np.float32),
        asset_index=a["asset_index"].astype(np.int64),
        traj_seed=a["traj_seed"].astype(np.int64),
        direction=a["direction"].astype(np.int64),
    )


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(x, y, z, w) quaternions [..., 4] -> rotation matrices [..., 3, 3]."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def yaw_of(q: np.ndarray) -> np.ndarray:
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def load_collision(root: str | Path, split: str) -> CollisionData | None:
    d = Path(root) / split
    files = sorted(d.glob("collision_*.npz"))
    if not files:
        return None
    a = _concat(files, COLL_KEYS)
    # labels at trajectory states: -1 where a file's labels have scenes of their own
    with_extra, any_state = True, False
    slots, steps = [], []
    for f in files:
        with np.load(f, allow_pickle=False) as z:
            with_extra = with_extra and all(k in z.files for k in COLL_EXTRA_KEYS)
            n = len(z["label"])
            if all(k in z.files for k in COLL_STATE_KEYS):
                any_state = any_state or n > 0
                slots.append(z["traj_slot"].astype(np.int64))
                steps.append(z["traj_step"].astype(np.int64))
            else:
                slots.append(np.full(n, -1, np.int64))
                steps.append(np.full(n, -1, np.int64))
    extra = _concat(files, COLL_EXTRA_KEYS) if with_extra else {}
    pose = a["object_pose"].astype(np.float64)
    rot = quat_to_matrix(pose[:, 3:])
    pos_w = pose[:, :3] + np.einsum("mij,mj->mi", rot, a["obstacle_pos"].astype(np.float64))
    yaw_w = a["obstacle_yaw"].astype(np.float64) + yaw_of(pose[:, 3:])
    return CollisionData(
        clouds=a["clouds"].astype(np.float32),
        angles=a["angles"].astype(np.float32),
        object_pose=a["object_pose"].astype(np.float32),
        obstacle_pos=pos_w.astype(np.float32),
        obstacle_yaw=yaw_w.astype(np.float32),
        obstacle_size=a["obstacle_size"].astype(np.float32),
        label=a["label"].astype(np.float32),
        kind=extra["obstacle_kind"].astype(np.int64)
        if extra
        else np.zeros(len(a["label"]), np.int64),
        hinge_origin=extra["hinge_origin"].astype(np.float32) if extra else None,
        hinge_basis=extra["hinge_basis"].astype(np.float32) if extra else None,
        traj_slot=np.concatenate(slots) if any_state else None,
        traj_step=np.concatenate(steps) if any_state else None,
    )


def data_manifest_sha256(root: str | Path, split: str = "train") -> str:
    """sha256 of the split's manifest.json, or of its shard files when there is none."""
    d = Path(root) / split
    m = d / "manifest.json"
    h = hashlib.sha256()
    if m.exists():
        h.update(m.read_bytes())
    else:
        for f in sorted(d.glob("*.npz")):
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()


# --- synthetic data (tests / CI) ---------------------------------------------------------------


def _door_points(
    theta: float, width: float, height: float, rng: np.random.Generator, n: int
) -> np.ndarray:
    """Door panel on a hinge at (x=0, y=0) opening towards -y/+x, in the hinge frame."""
    u = rng.uniform(0, width, n)
    h = rng.uniform(0, height, n)
    return np.stack([u * np.sin(theta), u * np.cos(theta), h], -1)


def synthetic_state(theta: float, rng: np.random.Generator, n: int, pose: np.ndarray) -> np.ndarray:
    """A box microwave body + hinged door, world frame [n, 3] (uniform on the surfaces)."""
    depth, width, height = 0.35, 0.5, 0.3
    nb = n // 2
    face = rng.integers(0, 5, nb)
    p = rng.uniform(-0.5, 0.5, (nb, 3)) * [depth, width, height]
    axis = np.array([2, 2, 1, 1, 0])[face]
    sign = np.array([0.5, -0.5, 0.5, -0.5, -0.5])[face]
    p[np.arange(nb), axis] = sign * np.array([depth, width, height])[axis]
    p[:, 2] += height / 2
    door = _door_points(theta, width, height, rng, n - nb)
    door = door + [depth / 2, -width / 2, 0.0]
    pts = np.concatenate([p, door])
    rot = quat_to_matrix(pose[3:])
    return pts @ rot.T + pose[:3]


def write_synthetic_dataset(
    root: str | Path,
    split: str,
    n_traj: int,
    seed: int = 0,
    horizon: int = 8,
    n_points: int = 256,
    k_full: int = 256,
    n_collision: int = 64,
) -> Path:
    """Small tensors in the agreed format; door angles evolve under pushes at q_t."""
    rng = np.random.default_rng(seed)
    d = Path(root) / split
    d.mkdir(parents=True, exist_ok=True)
    M, T = n_traj, horizon
    clouds = np.zeros((M, T, n_points, 3), np.float32)
    full = np.zeros((M, T, k_full, 3), np.float32)
    angles = np.zeros((M, T), np.float32)
    q = np.zeros((M, T, 3), np.float32)
    poses = np.zeros((M, 7), np.float32)
    direction = np.zeros(M, np.int8)
    h_origin = np.zeros((M, 3), np.float32)
    h_basis = np.zeros((M, 3, 3), np.float32)
    for m in range(M):
        yaw = rng.uniform(-0.3, 0.3)
        pose = np.array(
            [
                0.7 + rng.uniform(-0.05, 0.05),
                rng.uniform(-0.1, 0.1),
                0.0,
                0,
                0,
                np.sin(yaw / 2),
                np.cos(yaw / 2),
            ]
        )
        poses[m] = pose
        direction[m] = 1 if rng.random() < 0.5 else -1
        th0 = rng.uniform(0.0, 1.5)
        steps = np.abs(rng.normal(0.1, 0.05, T - 1)) * direction[m]
        th = np.clip(th0 + np.concatenate([[0.0], np.cumsum(steps)]), 0.0, 1.57)
        angles[m] = th
        rot = quat_to_matrix(pose[3:])
        # the door below is hinged at (depth/2, -width/2, 0): e_r = +y, e_v = +x, axis -z
        h_origin[m] = rot @ np.array([0.175, -0.25, 0.0]) + pose[:3]
        h_basis[m] = rot @ np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]).T
        for t in range(T):
            full[m, t] = synthetic_state(th[t], rng, k_full, pose)
            view = rng.normal(size=3)
            view[0] = abs(view[0]) + 0.5  # cameras in front of the object
            pts = synthetic_state(th[t], rng, n_points * 2, pose)
            keep = np.argsort(-(pts - pose[:3]) @ (rot @ view))[:n_points]
            clouds[m, t] = pts[keep]
            nxt = th[min(t + 1, T - 1)]
            contact = np.array([0.3 * np.sin(nxt), 0.3 * np.cos(nxt), 0.15]) + [0.175, -0.25, 0.0]
            q[m, t] = contact @ rot.T + pose[:3]
    np.savez(
        d / "shard_00000.npz",
        clouds=clouds,
        full_clouds=full,
        angles=angles,
        q=q,
        object_pose=poses,
        asset_index=np.zeros(M, np.int32),
        traj_seed=np.arange(M, dtype=np.int64) + seed,
        direction=direction,
        hinge_origin=h_origin,
        hinge_basis=h_basis,
        final_angle=angles[:, -1].copy(),
    )
    # collision labels: obstacle near the door's swept region; label by a crude geometric test
    c = n_collision
    ca = rng.uniform(0, 1.57, c).astype(np.float32)
    cpose = np.tile(poses[:1], (c, 1))
    opos = np.stack([rng.uniform(0.1, 0.7, c), rng.uniform(-0.5, 0.3, c), np.full(c, 0.1)], -1)
    osize = rng.uniform(0.05, 0.15, (c, 3))
    door_tip = np.stack([0.175 + 0.5 * np.sin(ca), -0.25 + 0.5 * np.cos(ca), np.full(c, 0.1)], -1)
    label = (np.linalg.norm(opos - door_tip, axis=-1) < 0.2).astype(np.uint8)
    ccl = np.stack([synthetic_state(a, rng, n_points, cpose[0]) for a in ca]).astype(np.float32)
    np.savez(
        d / "collision_00000.npz",
        clouds=ccl,
        angles=ca,
        object_pose=cpose,
        obstacle_pos=opos.astype(np.float32),
        obstacle_yaw=rng.uniform(-np.pi, np.pi, c).astype(np.float32),
        obstacle_size=osize.astype(np.float32),
        label=label,
    )
    (d / "manifest.json").write_text(
        json.dumps({"synthetic": True, "seed": seed, "trajectories": M})
    )
    return d


ROLLOUT_EPISODE_KEYS = ("cloud1", "theta1", "thetaT", "asset_index", "hinge_origin", "hinge_basis")
ROLLOUT_KEYS = ("episode", "mode", "goal", "q", "final_angle")


@dataclass
class RolloutData:
    """Executed DiffPush samples (experiments/rollouts.py writes them): per episode the
    observed initial cloud and hinge labels, per rollout its episode, q and final angle."""

    cloud1: np.ndarray  # [E, N, 3]
    theta1: np.ndarray  # [E]
    thetaT: np.ndarray  # [E] target angle of the episode's bidirectional candidates
    asset_index: np.ndarray  # [E]
    hinge_origin: np.ndarray  # [E, 3]
    hinge_basis: np.ndarray  # [E, 3, 3]
    episode: np.ndarray  # [R] index into the episode arrays
    mode: np.ndarray  # [R] 0 bidirectional, 1 guided
    goal: np.ndarray  # [R]
    q: np.ndarray  # [R, T, 3] world frame
    final_angle: np.ndarray  # [R]

    def __len__(self) -> int:
        return int(self.q.shape[0])


def load_rollouts(d: str | Path) -> RolloutData:
    d = Path(d)
    files = sorted(d.glob("shard_*.npz"))
    if not files:
        raise FileNotFoundError(f"no shard_*.npz under {d} (see `dimsam rollouts`)")
    eps: dict[str, list[np.ndarray]] = {k: [] for k in ROLLOUT_EPISODE_KEYS}
    rows: dict[str, list[np.ndarray]] = {k: [] for k in ROLLOUT_KEYS}
    offset = 0
    for f in files:
        with np.load(f, allow_pickle=False) as z:
            for k in ROLLOUT_EPISODE_KEYS:
                eps[k].append(z[k])
            for k in ROLLOUT_KEYS:
                rows[k].append(z[k] + offset if k == "episode" else z[k])
            offset += len(z["theta1"])
    e = {k: np.concatenate(v) for k, v in eps.items()}
    r = {k: np.concatenate(v) for k, v in rows.items()}
    return RolloutData(
        cloud1=e["cloud1"].astype(np.float32),
        theta1=e["theta1"].astype(np.float32),
        thetaT=e["thetaT"].astype(np.float32),
        asset_index=e["asset_index"].astype(np.int64),
        hinge_origin=e["hinge_origin"].astype(np.float32),
        hinge_basis=e["hinge_basis"].astype(np.float32),
        episode=r["episode"].astype(np.int64),
        mode=r["mode"].astype(np.int64),
        goal=r["goal"].astype(np.int64),
        q=r["q"].astype(np.float32),
        final_angle=r["final_angle"].astype(np.float32),
    )


def rollouts_sha256(d: str | Path) -> str:
    """Digest of a rollout directory's shards (names and bytes)."""
    h = hashlib.sha256()
    for f in sorted(Path(d).glob("shard_*.npz")):
        h.update(f.name.encode())
        h.update(hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()


def write_synthetic_rollouts(
    root: str | Path, split: str = "train", candidates: int = 4, seed: int = 0
) -> Path:
    """Rollouts in the `load_rollouts` format built from a synthetic split: each candidate is
    the trajectory's q shifted by a random offset, and its final angle moves with the offset's
    height (a rule a push-outcome model can learn and a constant cannot)."""
    data = load_trajectories(root, split)
    rng = np.random.default_rng(seed)
    M, T = data.q.shape[:2]
    shift = rng.normal(0, 0.03, (M, candidates, 1, 3)).astype(np.float32)
    q = (data.q[:, None] + shift).reshape(M * candidates, T, 3)
    final = data.angles[:, -1:] + 5.0 * shift[:, :, 0, 2]
    d = Path(root) / "rollouts"
    d.mkdir(parents=True, exist_ok=True)
    np.savez(
        d / "shard_00000.npz",
        cloud1=data.clouds[:, 0],
        theta1=data.angles[:, 0],
        thetaT=data.angles[:, -1],
        asset_index=data.asset_index.astype(np.int32),
        object_pose=data.object_pose,
        hinge_origin=data.hinge_origin,
        hinge_basis=data.hinge_basis,
        episode=np.repeat(np.arange(M, dtype=np.int32), candidates),
        mode=np.zeros(M * candidates, np.int8),
        goal=np.full(M * candidates, -1, np.int8),
        q=q,
        final_angle=final.reshape(-1).astype(np.float32),
        contact=np.ones(M * candidates, bool),
    )
    (d / "manifest.json").write_text(json.dumps({"synthetic": True, "complete": True}))
    return d
