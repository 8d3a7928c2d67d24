"""On-disk dataset format (npz shards + manifest.json) and its reader. See FORMAT.md."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

FORMAT_VERSION = 2
# v2 added hinge_origin / hinge_basis; v1 datasets still load (without those arrays)
READABLE_VERSIONS = (1, 2)
MANIFEST = "manifest.json"
# a part of a collection split across machines (`dimsam collect --shard K/N`) writes its own
# manifest beside the shards; `merge_parts` (sim/dataset/collect.py) joins them as MANIFEST
PART_MANIFEST_GLOB = "manifest.part-*-of-*.json"


def part_manifest_name(index: int, count: int) -> str:
    return f"manifest.part-{index:03d}-of-{count:03d}.json"


# Arrays every trajectory shard holds (name -> (dtype, shape description)).
TRAJ_ARRAYS: dict[str, tuple[str, str]] = {
    "clouds": ("float32", "[M, T, N, 3] partial world-frame clouds, episode viewpoint"),
    "full_clouds": ("float32", "[M, T, K, 3] complete surface clouds"),
    "angles": ("float32", "[M, T] door angle z_t before moving to q_t"),
    "q": ("float32", "[M, T, 3] tool-tip waypoints, world frame"),
    "object_pose": ("float32", "[M, 7] base link xyz + quat xyzw"),
    "asset_index": ("int32", "[M] index into manifest['assets']"),
    "traj_seed": ("int64", "[M] seed that regenerates the trajectory"),
    "direction": ("int8", "[M] +1 open, -1 close"),
}
EXTRA_TRAJ_ARRAYS: dict[str, tuple[str, str]] = {
    "slot": ("int64", "[M] trajectory slot index within the split"),
    "target_angle": ("float32", "[M] angle the scripted policy aimed for"),
    "final_angle": ("float32", "[M] door angle after all T waypoints and settling"),
    "camera_eye": ("float32", "[M, 3] viewpoint eye"),
    "camera_target": ("float32", "[M, 3] viewpoint look-at point"),
    "push_radius": ("float32", "[M] contact distance from the hinge"),
    "push_height": ("float32", "[M] contact coordinate along the hinge axis"),
    "hinge_origin": ("float32", "[M, 3] closed door's hinge point, world frame (v2)"),
    "hinge_basis": ("float32", "[M, 3, 3] closed door's columns e_r, e_v, axis (v2)"),
    "primitive": ("int8", "[M] scripted primitive: 0 door-face push, 1 handle push"),
}
COLLISION_ARRAYS: dict[str, tuple[str, str]] = {
    "clouds": ("float32", "[M, N, 3] partial cloud of the object at `angles`"),
    "angles": ("float32", "[M] door angle"),
    "object_pose": ("float32", "[M, 7]"),
    "obstacle_pos": ("float32", "[M, 3] box centre in the object base frame"),
    "obstacle_yaw": ("float32", "[M] box yaw relative to the object yaw"),
    "obstacle_size": ("float32", "[M, 3] full box extents"),
    "label": ("uint8", "[M] 1 = object (door at angle) intersects the box"),
    "asset_index": ("int32", "[M]"),
}
# written since the obstacle kinds were added; older collision files lack them
EXTRA_COLLISION_ARRAYS: dict[str, tuple[str, str]] = {
    "obstacle_kind": ("int8", "[M] index into sim.dataset.labels.COLLISION_KINDS"),
    "hinge_origin": ("float32", "[M, 3] closed door's hinge point, world frame"),
    "hinge_basis": ("float32", "[M, 3, 3] closed door's columns e_r, e_v, axis"),
}
# written by `collect --collision-at-states` only: the trajectory state a label was made at
STATE_COLLISION_ARRAYS: dict[str, tuple[str, str]] = {
    "traj_slot": ("int64", "[M] slot of the trajectory the label was made at"),
    "traj_step": ("int8", "[M] its 0-based step t (z_{t+1}), 1..T-1"),
}


def shard_name(k: int) -> str:
    return f"shard_{k:05d}.npz"


def collision_name(k: int) -> str:
    return f"collision_{k:05d}.npz"


def save_npz_atomic(path: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Write an npz with a JSON `meta` string, atomically (tmp file + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
    os.close(fd)
    try:
        with open(tmp, "wb") as f:
            np.savez(f, meta=np.array(json.dumps(meta, sort_keys=True)), **arrays)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def read_npz(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != "meta"}
        meta = json.loads(str(z["meta"])) if "meta" in z.files else {}
    return arrays, meta


def write_manifest(split_dir: Path, manifest: dict[str, Any], name: str = MANIFEST) -> None:
    fd, tmp = tempfile.mkstemp(dir=split_dir, suffix=".json.tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(manifest, f, indent=2, sort_keys=False)
    os.chmod(tmp, 0o644)
    os.replace(tmp, split_dir / name)


def load_manifest(root: str | Path, split: str) -> dict[str, Any]:
    path = Path(root) / split / MANIFEST
    parts = sorted(p.name for p in path.parent.glob(PART_MANIFEST_GLOB))
    if not path.is_file() and parts:
        raise ValueError(
            f"{path.parent} holds parts of a sharded collection ({', '.join(parts)}) but no "
            f"merged {MANIFEST}: collect the missing parts (`dimsam collect --shard K/N`), or "
            f"merge parts collected elsewhere with `dimsam collect --out {root} --split {split} "
            "--merge OTHER_ROOT`"
        )
    if not path.is_file():
        raise ValueError(
            f"no manifest at {path}; run `dimsam collect --out {root} --split {split}`"
        )
    m: dict[str, Any] = json.loads(path.read_text())
    if m.get("format_version") not in READABLE_VERSIONS:
        raise ValueError(
            f"{path}: format_version {m.get('format_version')} not in {READABLE_VERSIONS}"
        )
    return m


def _concat(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    if not parts:
        return {}
    # arrays added to the format later are kept only when every shard has them
    keys = [k for k in parts[0] if all(k in p for p in parts)]
    return {k: np.concatenate([p[k] for p in parts], axis=0) for k in keys}


def load_split(
    root: str | Path, split: str = "train", collision: bool = True, mmap: bool = False
) -> dict[str, Any]:
    """All shards of a split concatenated.

    Returns {"manifest": dict, <TRAJ_ARRAYS and EXTRA_TRAJ_ARRAYS names>: arrays,
    "collision": {<COLLISION_ARRAYS names>: arrays}} (collision omitted when False).
    """
    del mmap  # npz members are compressed-or-zipped; always loaded into memory
    m = load_manifest(root, split)
    d = Path(root) / split
    traj, coll = [], []
    empty: dict[str, dict[str, np.ndarray]] = {}  # a shard with no rows keeps the arrays' shapes
    for s in m["shards"]:
        arrays, _ = read_npz(d / s["file"])
        if len(arrays.get("angles", [])):
            traj.append(arrays)
        else:
            empty.setdefault("traj", arrays)
        if collision and s.get("collision_file"):
            ca, _ = read_npz(d / s["collision_file"])
            if len(ca.get("label", [])):
                coll.append(ca)
            else:
                empty.setdefault("coll", ca)
    if not traj and "traj" in empty:
        traj = [empty["traj"]]
    if not coll and "coll" in empty:
        coll = [empty["coll"]]
    out: dict[str, Any] = {"manifest": m, **_concat(traj)}
    if collision:
        out["collision"] = _concat(coll)
    return out
