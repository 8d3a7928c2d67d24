"""Push-trajectory and collision-label dataset collection (sharded, resumable, seeded).

Determinism: trajectory slot i of a split draws everything from
`slot_seed(seed, split, i, attempt)`; shards are the unit of work and each shard runs in a
fresh PyBullet world, so the output is identical whatever the worker count, and a resumed
run skips finished shards whose config hash matches.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import platform
import re
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim.dataset.format import (
    FORMAT_VERSION,
    MANIFEST,
    PART_MANIFEST_GLOB,
    collision_name,
    part_manifest_name,
    read_npz,
    save_npz_atomic,
    shard_name,
    write_manifest,
)
from sim.dataset.labels import (
    COLLISION_KINDS,
    box_intersects,
    cavity_box,
    sample_obstacle_around_object,
    sample_obstacle_in_cavity,
    sample_obstacle_near_door,
    sample_obstacle_reaching_in,
)
from sim.objects.urdf_asset import ArticulatedAsset
from sim.perception.camera import CameraConfig, sample_viewpoint
from sim.perception.degrade import NO_DEGRADE, DegradeConfig, sample_degrade
from sim.perception.observe import observe_loaded
from sim.push.execute import ExecConfig, ExecutionResult, execute_loaded
from sim.push.scripted import (
    PushConfig,
    PushPlan,
    door_extent,
    handle_extent,
    plan_push,
    sample_angles,
)
from sim.scene import TABLE_TOP_Z, relative_pose_in_object, sample_object_pose
from sim.world import LoadedAsset, World

SPLIT_CODE = {"train": 1, "heldout": 2}
PRIMITIVES = ("face", "handle")  # index stored as `primitive`
MAX_COLLISION_PER_SLOT = 64  # collision sample j of slot i is seeded by i * 64 + j
# cavity labels: the chance the door angle is drawn from [0, CAVITY_SMALL_ANGLE] rather than
# the whole range, so that closed and barely open doors (which boxes in the cavity's
# front can hit) are well represented
CAVITY_SMALL_ANGLE_P = 0.5
CAVITY_SMALL_ANGLE = 0.5
# reach labels: the chance the door angle is drawn from [REACH_OPEN_ANGLE, max]
REACH_OPEN_P = 0.75
REACH_OPEN_ANGLE = 1.0


@dataclass
class CollectConfig:
    split: str = "train"
    trajectories: int = 1000  # trajectory slots; each retries up to max_attempts
    seed: int = 0
    shard_size: int = 50
    n_points: int = 1024
    n_full: int = 1024
    degrade: bool = True
    max_attempts: int = 5
    collision_per_traj: int = 2  # collision-label samples per slot (at most 64)
    # proportions of the obstacle kinds of the collision labels, in COLLISION_KINDS order
    # (door_sweep, around, cavity, reach; sim/dataset/labels.py); normalised. The default is
    # the door-sweep boxes alone, as collected before the other kinds existed
    collision_mix: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    # collision labels only: no push trajectories (trajectory shards are written empty)
    collision_only: bool = False
    # collision labels at the states z_2..z_T of the slot's own trajectory (the states
    # DiffPush predicts), observed in its clouds, each recording its `traj_slot`/`traj_step`:
    # the collision model is trained on DiffPush's renderings of them too
    # (services/training/stages/collision.py). Needs the trajectories (not collision_only)
    collision_at_states: bool = False
    n_assets: int | None = None  # first n assets of the split (None = all)
    workers: int = 2
    camera: CameraConfig = field(default_factory=CameraConfig)
    degrade_config: DegradeConfig = field(default_factory=DegradeConfig)
    push: PushConfig = field(default_factory=PushConfig)
    execution: ExecConfig = field(default_factory=ExecConfig)
    # tolerances of the validity filter
    target_tol: float = 0.1  # rad, plus target_tol_rel * |requested change|
    target_tol_rel: float = 0.1
    settle_tol: float = 0.05  # rad the door may still move during retreat / settling

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def content_hash(self, assets: list[ArticulatedAsset]) -> str:
        """Hash of everything that changes shard contents (not workers / trajectory count)."""
        d = self.to_dict()
        for k in ("workers", "trajectories"):
            d.pop(k)
        # settings added later hash only when set, so earlier collections keep their hash
        for k in ("collision_mix", "collision_only", "collision_at_states"):
            if json.dumps(d[k]) == json.dumps(getattr(CollectConfig, k)):
                d.pop(k)
        if "collision_mix" in d and d["collision_mix"][3:] == (0.0,):
            d["collision_mix"] = d["collision_mix"][:3]  # as hashed before `reach` existed
        d["assets"] = [a.asset_id for a in assets]
        d["format_version"] = FORMAT_VERSION
        return hashlib.sha1(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def slot_seed(seed: int, split: str, slot: int, attempt: int) -> int:
    code = SPLIT_CODE.get(split, int(hashlib.sha1(split.encode()).hexdigest()[:6], 16))
    ss = np.random.SeedSequence([int(seed), code, int(slot), int(attempt)])
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


@dataclass(frozen=True)
class ShardPart:
    """Part `index` of `count` of one collection split across machines (`--shard K/N`).

    A part collects the file shards k (blocks of `shard_size` slots) with
    k % count == index: a file shard is the unit whose contents depend only on the config
    and its slots (each slot seeds itself from `slot_seed`, each shard runs in a fresh
    world), so a part writes exactly the files a single run writes, and the parts merge
    into that run's dataset (`merge_parts`). It is kept out of `CollectConfig` on purpose:
    the merged manifest's config and hash must be a single run's.
    """

    index: int
    count: int

    def __post_init__(self) -> None:
        if not 0 <= self.index < self.count:
            raise ValueError(
                f"shard part must be K/N with 0 <= K < N (K counts from 0), "
                f"got {self.index}/{self.count}"
            )

    @classmethod
    def parse(cls, spec: str) -> ShardPart:
        """`"K/N"` -> ShardPart(K, N); a ValueError saying what is wrong otherwise."""
        m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", spec)
        if m is None:
            raise ValueError(f"shard part must be K/N, e.g. 0/4 (K counts from 0), got {spec!r}")
        return cls(int(m[1]), int(m[2]))

    def shards(self, n_shards: int) -> list[int]:
        return list(range(self.index, n_shards, self.count))

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"


def check_valid(
    plan: PushPlan, res: ExecutionResult, horizon: int, cfg: CollectConfig
) -> str | None:
    """Reason a scripted trajectory is rejected, or None if it is valid."""
    ec = cfg.execution
    if res.start_in_collision:
        return "start_in_collision"
    if not res.stable:
        return "unstable"
    if res.max_penetration > ec.penetration_tol:
        return "penetration"
    if res.blocked:
        return "blocked"
    z = res.states[:horizon]
    delta = z[-1] - z[0]
    if plan.direction * delta < 0.5 * cfg.push.min_delta:
        return "door_did_not_move"
    want = plan.target_angle - plan.start_angle
    if abs(z[-1] - plan.target_angle) > cfg.target_tol + cfg.target_tol_rel * abs(want):
        return "missed_target"
    if abs(res.final_angle - z[-1]) > cfg.settle_tol:
        return "door_kept_moving"
    if plan.direction * np.diff(z).min() < -0.05:
        return "door_reversed"
    return None


def simulate_trajectory(
    world: World, assets: list[ArticulatedAsset], traj_seed: int, cfg: CollectConfig
) -> tuple[dict[str, Any] | None, str | None]:
    """One scripted push episode from `traj_seed`: (record, None) or (None, reject reason)."""
    rng = np.random.default_rng(traj_seed)
    horizon = cfg.push.horizon
    ai = int(rng.integers(len(assets)))
    asset = assets[ai]
    la = world.load(asset)
    pose = sample_object_pose(la, rng)
    has_handle = handle_extent(la) is not None
    length = door_extent(la)[0]
    direction, start, target = sample_angles(rng, cfg.push, asset.theta_max, has_handle, length)
    world.activate(asset, pose, start)
    try:
        plan = plan_push(world, la, start, target, rng, cfg.push)
    except ValueError:
        return None, "plan_failed"
    res = execute_loaded(world, la, start, plan.waypoints, cfg.execution)
    reason = check_valid(plan, res, horizon, cfg)
    if reason is not None:
        return None, reason
    angles = res.states[:horizon]
    center, front = world.center_and_front(la)
    # one static camera watches the whole push: it keeps its standoff from every state
    swept = []
    for a in angles:
        world.set_angle(la, float(a))
        swept.append(world.surface_points(la))
    vp = sample_viewpoint(rng, center, front, cfg.camera, surface=np.concatenate(swept))
    dparams = sample_degrade(rng, cfg.degrade_config) if cfg.degrade else NO_DEGRADE
    clouds, fulls = [], []
    for a, surface in zip(angles, swept, strict=True):
        world.set_angle(la, float(a))
        try:
            obs = observe_loaded(world, la, vp, cfg.n_points, dparams, rng)
        except ValueError:
            return None, "not_visible"
        clouds.append(obs.points)
        fulls.append(world.full_cloud(la, cfg.n_full, rng, surface=surface))
    # the closed door's (r, v, h) frame: privileged label for canonical-frame learning
    world.set_angle(la, 0.0)
    hinge_origin, hinge_basis = world.door_basis(la)
    return {
        "clouds": np.stack(clouds).astype(np.float32),
        "full_clouds": np.stack(fulls).astype(np.float32),
        "angles": angles.astype(np.float32),
        "q": plan.waypoints.astype(np.float32),
        "object_pose": pose.astype(np.float32),
        "asset_index": np.int32(ai),
        "traj_seed": np.int64(traj_seed),
        "direction": np.int8(plan.direction),
        "target_angle": np.float32(target),
        "final_angle": np.float32(res.final_angle),
        "camera_eye": np.asarray(vp.eye, dtype=np.float32),
        "camera_target": np.asarray(vp.target, dtype=np.float32),
        "push_radius": np.float32(plan.radius),
        "push_height": np.float32(plan.height),
        "hinge_origin": hinge_origin.astype(np.float32),
        "hinge_basis": hinge_basis.astype(np.float32),
        "primitive": np.int8(PRIMITIVES.index(plan.primitive)),
    }, None


def collision_kind(sample_seed: int, mix: tuple[float, ...]) -> int:
    """The obstacle kind (index into COLLISION_KINDS) of collision sample `sample_seed`,
    drawn with the proportions `mix` from a stream of its own, so that the sample's other
    draws are those it had before the kinds existed."""
    w = np.asarray(mix, dtype=np.float64)
    if w.shape != (len(COLLISION_KINDS),) or (w < 0).any() or w.sum() <= 0:
        raise ValueError(f"collision_mix must be {len(COLLISION_KINDS)} weights >= 0, got {mix}")
    if np.count_nonzero(w) == 1:
        return int(np.flatnonzero(w)[0])
    u = np.random.default_rng([int(sample_seed), 0x4B49]).random()
    return int(min(np.searchsorted(np.cumsum(w / w.sum()), u, side="right"), len(w) - 1))


def simulate_collision(
    world: World, assets: list[ArticulatedAsset], sample_seed: int, cfg: CollectConfig
) -> dict[str, Any] | None:
    """One collision-label sample: the object at a random pose and door angle, a box of the
    sample's kind (`collision_kind`; `cavity` falls back to `door_sweep` for an asset
    without a known cavity) labelled against true geometry, and the cloud a random
    viewpoint observes."""
    rng = np.random.default_rng(sample_seed)
    kind = collision_kind(sample_seed, cfg.collision_mix)
    ai = int(rng.integers(len(assets)))
    asset = assets[ai]
    la = world.load(asset)
    pose = sample_object_pose(la, rng)
    a_max = min(cfg.push.max_angle, asset.theta_max)
    if COLLISION_KINDS[kind] in ("cavity", "reach") and cavity_box(la) is None:
        kind = COLLISION_KINDS.index("door_sweep")
    a_min = 0.0
    if COLLISION_KINDS[kind] == "cavity":
        small = np.random.default_rng([int(sample_seed), 0x4B4A]).random() < CAVITY_SMALL_ANGLE_P
        a_max = min(a_max, CAVITY_SMALL_ANGLE) if small else a_max
    if COLLISION_KINDS[kind] == "reach":
        # the arm reaches in past an open door: most doors open, some anywhere
        wide = np.random.default_rng([int(sample_seed), 0x4B4B]).random() < REACH_OPEN_P
        a_min = min(REACH_OPEN_ANGLE, a_max) if wide else 0.0
    angle = float(rng.uniform(a_min, a_max))
    world.activate(asset, pose, angle)
    box = _labelled_box(world, la, kind, rng)
    c, front = world.center_and_front(la)
    vp = sample_viewpoint(rng, c, front, cfg.camera, surface=world.surface_points(la))
    dparams = sample_degrade(rng, cfg.degrade_config) if cfg.degrade else NO_DEGRADE
    try:
        obs = observe_loaded(world, la, vp, cfg.n_points, dparams, rng)
    except ValueError:
        return None
    # the closed door's hinge frame, as the trajectories record it (door-frame heads)
    world.set_angle(la, 0.0)
    hinge_origin, hinge_basis = world.door_basis(la)
    world.set_angle(la, angle)
    return _collision_record(obs.points, angle, pose, box, ai, kind, hinge_origin, hinge_basis)


def _labelled_box(
    world: World, la: LoadedAsset, kind: int, rng: np.random.Generator
) -> tuple[np.ndarray, float, np.ndarray, bool]:
    """A box of obstacle kind `kind` around the activated object, (centre, yaw, size) and
    whether it meets the object (true geometry)."""
    if COLLISION_KINDS[kind] == "around":
        center, yaw, size = sample_obstacle_around_object(world, la, rng, floor_z=TABLE_TOP_Z)
    elif COLLISION_KINDS[kind] == "cavity":
        center, yaw, size = sample_obstacle_in_cavity(world, la, rng)
    elif COLLISION_KINDS[kind] == "reach":
        center, yaw, size = sample_obstacle_reaching_in(world, la, rng)
    else:
        center, yaw, size = sample_obstacle_near_door(world, la, rng, floor_z=TABLE_TOP_Z)
    return center, yaw, size, box_intersects(world, la, center, yaw, size)


def _collision_record(
    cloud: np.ndarray,
    angle: float,
    pose: np.ndarray,
    box: tuple[np.ndarray, float, np.ndarray, bool],
    asset_index: int,
    kind: int,
    hinge_origin: np.ndarray,
    hinge_basis: np.ndarray,
) -> dict[str, Any]:
    center, yaw, size, label = box
    rel, dyaw = relative_pose_in_object(pose, center, yaw)
    return {
        "clouds": np.asarray(cloud, dtype=np.float32),
        "angles": np.float32(angle),
        "object_pose": pose.astype(np.float32),
        "obstacle_pos": rel.astype(np.float32),
        "obstacle_yaw": np.float32(dyaw),
        "obstacle_size": np.asarray(size, dtype=np.float32),
        "label": np.uint8(label),
        "asset_index": np.int32(asset_index),
        "obstacle_kind": np.int8(kind),
        "hinge_origin": np.asarray(hinge_origin, dtype=np.float32),
        "hinge_basis": np.asarray(hinge_basis, dtype=np.float32),
    }


def simulate_collision_at_state(
    world: World,
    assets: list[ArticulatedAsset],
    rec: dict[str, Any],
    sample_seed: int,
    cfg: CollectConfig,
) -> dict[str, Any]:
    """One collision-label sample at a state z_t (t >= 2, drawn) of trajectory `rec`: the
    object as the trajectory left it at that step, a box of the sample's kind labelled
    against true geometry, the trajectory's own cloud of that step; `traj_slot` and
    `traj_step` (0-based) name the state."""
    rng = np.random.default_rng(sample_seed)
    kind = collision_kind(sample_seed, cfg.collision_mix)
    ai = int(rec["asset_index"])
    asset = assets[ai]
    la = world.load(asset)
    t = int(rng.integers(1, len(rec["angles"])))
    pose = np.asarray(rec["object_pose"], dtype=np.float64)
    angle = float(rec["angles"][t])
    if COLLISION_KINDS[kind] in ("cavity", "reach") and cavity_box(la) is None:
        kind = COLLISION_KINDS.index("door_sweep")
    world.activate(asset, pose, angle)
    box = _labelled_box(world, la, kind, rng)
    out = _collision_record(
        rec["clouds"][t], angle, pose, box, ai, kind, rec["hinge_origin"], rec["hinge_basis"]
    )
    out["traj_slot"] = np.int64(rec["slot"])
    out["traj_step"] = np.int8(t)
    return out


def _stack(records: list[dict[str, Any]], template: dict[str, Any]) -> dict[str, np.ndarray]:
    if records:
        return {k: np.stack([np.asarray(r[k]) for r in records]) for k in records[0]}
    return {k: np.zeros((0, *np.shape(v)), dtype=np.asarray(v).dtype) for k, v in template.items()}


def _empty_traj_template(cfg: CollectConfig) -> dict[str, Any]:
    t, n, k = cfg.push.horizon, cfg.n_points, cfg.n_full
    f = np.float32
    return {
        "clouds": np.zeros((t, n, 3), f),
        "full_clouds": np.zeros((t, k, 3), f),
        "angles": np.zeros(t, f),
        "q": np.zeros((t, 3), f),
        "object_pose": np.zeros(7, f),
        "asset_index": np.int32(0),
        "traj_seed": np.int64(0),
        "direction": np.int8(0),
        "target_angle": f(0),
        "final_angle": f(0),
        "camera_eye": np.zeros(3, f),
        "camera_target": np.zeros(3, f),
        "push_radius": f(0),
        "push_height": f(0),
        "hinge_origin": np.zeros(3, f),
        "hinge_basis": np.zeros((3, 3), f),
        "primitive": np.int8(0),
    }


def _empty_coll_template(cfg: CollectConfig) -> dict[str, Any]:
    f = np.float32
    return {
        "clouds": np.zeros((cfg.n_points, 3), f),
        "angles": f(0),
        "object_pose": np.zeros(7, f),
        "obstacle_pos": np.zeros(3, f),
        "obstacle_yaw": f(0),
        "obstacle_size": np.zeros(3, f),
        "label": np.uint8(0),
        "asset_index": np.int32(0),
        "obstacle_kind": np.int8(0),
        "hinge_origin": np.zeros(3, f),
        "hinge_basis": np.zeros((3, 3), f),
        **({"traj_slot": np.int64(0), "traj_step": np.int8(0)} if cfg.collision_at_states else {}),
    }


_PROGRESS: Any = None


def _init_worker(queue: Any) -> None:
    global _PROGRESS
    _PROGRESS = queue


def collect_shard(
    cfg: CollectConfig, assets: list[ArticulatedAsset], shard: int, split_dir: Path, chash: str
) -> dict[str, Any]:
    """Simulate and write shard `shard` (slots shard*S .. ); returns its manifest entry."""
    t0 = time.time()
    world = World()  # fresh per shard: output independent of what this process ran before
    lo = shard * cfg.shard_size
    hi = min(lo + cfg.shard_size, cfg.trajectories)
    recs, colls = [], []
    attempts = 0
    reasons: dict[str, int] = {}
    failed_slots = []
    for slot in range(lo, hi):
        ok = cfg.collision_only
        for attempt in range(0 if cfg.collision_only else cfg.max_attempts):
            attempts += 1
            s = slot_seed(cfg.seed, cfg.split, slot, attempt)
            rec, why = simulate_trajectory(world, assets, s, cfg)
            if rec is not None:
                rec["slot"] = np.int64(slot)
                recs.append(rec)
                ok = True
                break
            reasons[str(why)] = reasons.get(str(why), 0) + 1
        if not ok:
            failed_slots.append(slot)
        for j in range(cfg.collision_per_traj):
            cs = slot_seed(cfg.seed, cfg.split + "/collision", slot * 64 + j, 0)
            if cfg.collision_at_states:
                if ok:  # a slot that failed every attempt has no states
                    colls.append(simulate_collision_at_state(world, assets, recs[-1], cs, cfg))
                continue
            c = simulate_collision(world, assets, cs, cfg)
            if c is not None:
                colls.append(c)
        if _PROGRESS is not None:
            _PROGRESS.put(1)
    world.client.disconnect()
    tmpl = _empty_traj_template(cfg)
    tmpl["slot"] = np.int64(0)
    traj = _stack(recs, tmpl)
    coll = _stack(colls, _empty_coll_template(cfg))
    meta = {
        "config_hash": chash,
        "shard": shard,
        "slots": [lo, hi],
        "format_version": FORMAT_VERSION,
    }
    save_npz_atomic(split_dir / collision_name(shard), coll, meta)
    save_npz_atomic(split_dir / shard_name(shard), traj, meta)  # written last = shard done
    return {
        "file": shard_name(shard),
        "collision_file": collision_name(shard),
        "shard": shard,
        "slots": [lo, hi],
        "n_trajectories": len(recs),
        "n_collision": len(colls),
        "n_collision_positive": int(sum(int(c["label"]) for c in colls)),
        "n_collision_by_kind": _by_kind(colls),
        "n_collision_positive_by_kind": _by_kind([c for c in colls if int(c["label"])]),
        "n_open": int(sum(int(r["direction"]) > 0 for r in recs)),
        "n_handle": int(sum(int(r["primitive"]) == 1 for r in recs)),
        "attempts": attempts,
        "failed_slots": failed_slots,
        "reject_reasons": reasons,
        "seconds": round(time.time() - t0, 3),
    }


def _by_kind(colls: list[dict[str, Any]]) -> dict[str, int]:
    kinds = [int(c["obstacle_kind"]) for c in colls]
    return {k: kinds.count(i) for i, k in enumerate(COLLISION_KINDS)}


def _shard_done(split_dir: Path, shard: int, chash: str) -> bool:
    path = split_dir / shard_name(shard)
    if not path.is_file() or not (split_dir / collision_name(shard)).is_file():
        return False
    try:
        _, meta = read_npz(path)
    except Exception:  # a corrupt file is simply redone
        return False
    return bool(meta.get("config_hash") == chash)


def _run_shard(args: tuple[Any, ...]) -> dict[str, Any]:
    return collect_shard(*args)


def _build_manifest(
    cfg: dict[str, Any],
    chash: str,
    assets: list[dict[str, Any]],
    entries: dict[int, dict[str, Any]],
    n_shards: int,
    final: bool,
    seconds: float,
) -> dict[str, Any]:
    """The split's manifest from its shards' entries (`cfg` as `CollectConfig.to_dict`,
    `assets` as recorded). `merge_parts` builds a single run's manifest with it."""
    sh = [entries[k] for k in sorted(entries)]
    n_traj = sum(e["n_trajectories"] for e in sh)
    n_att = sum(e["attempts"] for e in sh)
    n_col = sum(e["n_collision"] for e in sh)
    n_pos = sum(e["n_collision_positive"] for e in sh)
    reasons: dict[str, int] = {}
    for e in sh:
        for r, c in e["reject_reasons"].items():
            reasons[r] = reasons.get(r, 0) + c
    kinds = {}
    for k in COLLISION_KINDS:
        n_k = sum(e.get("n_collision_by_kind", {}).get(k, 0) for e in sh)
        p_k = sum(e.get("n_collision_positive_by_kind", {}).get(k, 0) for e in sh)
        kinds[k] = {"n": n_k, "positive_rate": round(p_k / max(n_k, 1), 4)}
    return {
        "format_version": FORMAT_VERSION,
        "split": cfg["split"],
        "complete": final and len(sh) == n_shards,
        "config_hash": chash,
        "config": cfg,
        "seeds": {
            "seed": cfg["seed"],
            "slot_seed": "SeedSequence([seed, split_code, slot, attempt])",
            "split_code": SPLIT_CODE.get(cfg["split"]),
        },
        "assets": assets,
        "counts": {
            "slots": sum(e["slots"][1] - e["slots"][0] for e in sh),
            "trajectories": n_traj,
            "attempts": n_att,
            "valid_rate": round(n_traj / max(n_att, 1), 4),
            "open": sum(e["n_open"] for e in sh),
            "close": n_traj - sum(e["n_open"] for e in sh),
            "handle": sum(e.get("n_handle", 0) for e in sh),
            "collision": n_col,
            "collision_positive_rate": round(n_pos / max(n_col, 1), 4),
            "collision_kinds": kinds,
            "reject_reasons": reasons,
        },
        "shards": sh,
        "timing": {
            "this_run_seconds": round(seconds, 2),
            "shard_seconds_total": round(sum(e["seconds"] for e in sh), 2),
            "workers": cfg["workers"],
        },
        "environment": {"python": platform.python_version(), "platform": platform.platform()},
    }


def collect(
    out_dir: str | Path,
    cfg: CollectConfig,
    assets: list[ArticulatedAsset] | None = None,
    progress: bool = True,
    part: ShardPart | None = None,
) -> dict[str, Any]:
    """Collect `cfg.trajectories` slots of `cfg.split` into `out_dir/<split>/`; resumable.

    With `part`, only that part's file shards are collected and its manifest is
    `part_manifest_name(...)` (manifest.json is left to `merge_parts`); when every part's
    manifest is then in the directory and complete, they are merged there (parts written to
    one shared directory need no merge step)."""
    from tqdm import tqdm

    from sim.objects.assets import get_assets

    if cfg.trajectories <= 0:
        raise ValueError(f"trajectories must be positive, got {cfg.trajectories}")
    if cfg.shard_size <= 0:
        raise ValueError(f"shard_size must be positive, got {cfg.shard_size}")
    if not 0 <= cfg.collision_per_traj <= MAX_COLLISION_PER_SLOT:
        raise ValueError(
            f"collision_per_traj must be in [0, {MAX_COLLISION_PER_SLOT}], "
            f"got {cfg.collision_per_traj}"
        )
    if cfg.collision_only and cfg.collision_per_traj == 0:
        raise ValueError("collision_only with collision_per_traj = 0 collects nothing")
    if cfg.collision_only and cfg.collision_at_states:
        raise ValueError(
            "collision_at_states labels the trajectories' states: not with collision_only"
        )
    collision_kind(0, cfg.collision_mix)  # validates the mix
    n_shards = (cfg.trajectories + cfg.shard_size - 1) // cfg.shard_size
    owned = part.shards(n_shards) if part else list(range(n_shards))
    if not owned:
        raise ValueError(
            f"shard part {part} has no file shards: {cfg.trajectories} trajectories make "
            f"{n_shards} shards of {cfg.shard_size}; use fewer parts or a smaller shard_size"
        )
    if assets is None:
        assets = get_assets(cfg.split, cfg.n_assets)
    split_dir = Path(out_dir) / cfg.split
    split_dir.mkdir(parents=True, exist_ok=True)
    chash = cfg.content_hash(assets)
    prev_entries: dict[int, dict[str, Any]] = {}
    mname = part_manifest_name(part.index, part.count) if part else MANIFEST
    mpath = split_dir / mname
    if mpath.is_file():
        try:
            old = json.loads(mpath.read_text())
            if old.get("config_hash") == chash:
                prev_entries = {e["shard"]: e for e in old.get("shards", [])}
        except (json.JSONDecodeError, KeyError):
            pass
    todo = [k for k in owned if not (_shard_done(split_dir, k, chash) and k in prev_entries)]
    # a shard whose last slot range changed (different --trajectories) must be redone
    todo += [
        k
        for k in owned
        if k not in todo
        and prev_entries[k]["slots"]
        != [k * cfg.shard_size, min((k + 1) * cfg.shard_size, cfg.trajectories)]
    ]
    entries = {k: prev_entries[k] for k in owned if k not in todo}
    t0 = time.time()
    done_slots = sum(e["slots"][1] - e["slots"][0] for e in entries.values())
    bar = tqdm(
        total=sum(min(cfg.shard_size, cfg.trajectories - k * cfg.shard_size) for k in owned),
        initial=done_slots,
        desc=f"collect {cfg.split}" + (f" part {part}" if part else ""),
        unit="traj",
        disable=not progress,
    )
    asset_dicts = [{"index": i, **a.to_dict()} for i, a in enumerate(assets)]

    def manifest(final: bool) -> dict[str, Any]:
        m = _build_manifest(
            cfg.to_dict(), chash, asset_dicts, entries, len(owned), final, time.time() - t0
        )
        if part:
            m["part"] = {"index": part.index, "count": part.count, "shards": owned}
        return m

    def write(m: dict[str, Any]) -> None:
        write_manifest(split_dir, m, mname)

    jobs = [(cfg, assets, k, split_dir, chash) for k in todo]
    if cfg.workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            e = collect_shard(*job)
            entries[e["shard"]] = e
            bar.update(e["slots"][1] - e["slots"][0])
            write(manifest(False))
    else:
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        with ctx.Pool(min(cfg.workers, len(jobs)), initializer=_init_worker, initargs=(q,)) as pool:
            pending = [pool.apply_async(_run_shard, (job,)) for job in jobs]
            while pending:
                while not q.empty():
                    bar.update(q.get())
                still = []
                for r in pending:
                    if r.ready():
                        e = r.get()
                        entries[e["shard"]] = e
                        write(manifest(False))
                    else:
                        still.append(r)
                pending = still
                time.sleep(0.1)
            while not q.empty():
                bar.update(q.get())
    bar.close()
    m = manifest(True)
    write(m)
    if part:
        m["merged"] = None
        if not missing_parts(split_dir, part.count, chash):
            m["merged"] = str(merge_parts(split_dir)["path"])
    return m


def _part_manifests(split_dir: Path) -> list[dict[str, Any]]:
    out = []
    for p in sorted(split_dir.glob(PART_MANIFEST_GLOB)):
        try:
            out.append({**json.loads(p.read_text()), "_file": p.name})
        except json.JSONDecodeError:
            continue  # being written by another part (writes are atomic): treated as missing
    return out


def missing_parts(split_dir: Path, count: int, chash: str) -> list[int]:
    """Indices of the `count` parts with no complete manifest of config `chash` here."""
    done = {
        m["part"]["index"]
        for m in _part_manifests(split_dir)
        if m.get("complete") and m.get("config_hash") == chash and m["part"]["count"] == count
    }
    return [k for k in range(count) if k not in done]


def merge_parts(split_dir: str | Path, sources: list[str | Path] | None = None) -> dict[str, Any]:
    """Merge the parts of a `--shard K/N` collection into `split_dir/manifest.json`, the
    manifest a single run writes (its `timing` and per-shard `seconds` aside); the shard
    files are already a single run's. `sources` are other split directories holding parts
    (collected on other machines): their files are copied into `split_dir` first.

    Returns {"path": manifest path, "manifest": it}; a ValueError names what is missing or
    inconsistent (parts of two collections, a missing part, a missing file)."""
    split_dir = Path(split_dir)
    split_dir.mkdir(parents=True, exist_ok=True)
    for src in map(Path, sources or []):
        if src.resolve() == split_dir.resolve():
            continue
        found = _part_manifests(src)
        if not found:
            raise ValueError(f"{src}: no part manifests ({PART_MANIFEST_GLOB}) to merge")
        for m in found:
            for e in m["shards"]:
                for name in (e["file"], e["collision_file"]):
                    shutil.copy2(src / name, split_dir / name)
            shutil.copy2(src / m["_file"], split_dir / m["_file"])
    parts = _part_manifests(split_dir)
    if not parts:
        raise ValueError(f"{split_dir}: no part manifests ({PART_MANIFEST_GLOB}) to merge")
    first = parts[0]
    count = first["part"]["count"]
    for m in parts[1:]:
        same = (m["config_hash"], m["part"]["count"], m["config"]["trajectories"]) == (
            first["config_hash"],
            count,
            first["config"]["trajectories"],
        )
        if not same:
            raise ValueError(
                f"{split_dir}: {m['_file']} and {first['_file']} are parts of different "
                "collections (config hash, part count or trajectories differ)"
            )
    missing = missing_parts(split_dir, count, first["config_hash"])
    if missing:
        raise ValueError(
            f"{split_dir}: parts {', '.join(f'{k}/{count}' for k in missing)} missing or "
            f"incomplete; run `dimsam collect --shard K/{count}` for each with the same options"
        )
    cfg = first["config"]
    n_shards = (cfg["trajectories"] + cfg["shard_size"] - 1) // cfg["shard_size"]
    entries: dict[int, dict[str, Any]] = {}
    for m in parts:
        for e in m["shards"]:
            if e["shard"] in entries:
                raise ValueError(f"{split_dir}: shard {e['shard']} is in two parts")
            entries[e["shard"]] = e
    absent = [
        n
        for e in entries.values()
        for n in (e["file"], e["collision_file"])
        if not (split_dir / n).is_file()
    ]
    if sorted(entries) != list(range(n_shards)) or absent:
        raise ValueError(f"{split_dir}: the parts do not hold every shard (missing: {absent})")
    seconds = max(m["timing"]["this_run_seconds"] for m in parts)
    # the config of part 0: parts may differ only in `workers`, which changes no array
    cfg = next(m for m in parts if m["part"]["index"] == 0)["config"]
    merged = _build_manifest(
        cfg, first["config_hash"], first["assets"], entries, n_shards, True, seconds
    )
    write_manifest(split_dir, merged)
    return {"path": split_dir / MANIFEST, "manifest": merged}
