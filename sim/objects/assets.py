"""Asset registry: procedural train / held-out microwaves, generated on demand into a cache.

Train assets use generator seeds 1000.., held-out assets seeds 900000..; the two sets are
disjoint by id, by seed and by parameters (checked in tests). URDFs are written to
`$DIMSAM_ASSET_DIR` (default `~/.cache/dimsam/assets`) and rewritten only when missing or
different, so concurrent processes agree on them.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from sim.objects.microwave import MicrowaveParams, generate_urdf, sample_params
from sim.objects.urdf_asset import ArticulatedAsset

# 240 shapes, not 48: the door frame (where the hinge is) must generalise to unseen shapes,
# and with 48 it was 2.4 cm / 4 deg off on training shapes but 3 cm / 7.5 deg on held-out ones
N_TRAIN = 240
N_HELDOUT = 12
TRAIN_SEED0 = 1000
HELDOUT_SEED0 = 900000
SPLITS = ("train", "heldout")


def asset_dir() -> Path:
    d = os.environ.get("DIMSAM_ASSET_DIR")
    return Path(d) if d else Path.home() / ".cache" / "dimsam" / "assets"


def _write_if_changed(path: Path, text: str) -> None:
    if path.exists() and path.read_text() == text:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)  # atomic, so a reader never sees half a file


def procedural_asset(seed: int, split: str, root: Path | None = None) -> ArticulatedAsset:
    """The procedural microwave of generator seed `seed`, its URDF written to the cache."""
    params = sample_params(seed)
    asset_id = f"mw_{split}_{seed:06d}"
    path = (root or asset_dir()) / f"{asset_id}.urdf"
    _write_if_changed(path, generate_urdf(params, name=asset_id))
    return asset_from_params(params, asset_id, str(path), seed=seed, split=split)


def asset_from_params(
    params: MicrowaveParams, asset_id: str, urdf_path: str, seed: int | None = None, split: str = ""
) -> ArticulatedAsset:
    return ArticulatedAsset(
        asset_id=asset_id,
        urdf_path=urdf_path,
        door_joint="door_hinge",
        door_link="door",
        closed_at="lower",
        joint_lower=0.0,
        joint_upper=params.door_upper,
        door_friction=params.door_friction,
        door_damping=params.door_damping,
        source="procedural",
        params={"generator_seed": seed, "split": split, **params.to_dict()},
    )


def split_seeds(split: str, n: int | None = None) -> list[int]:
    if split == "train":
        return list(range(TRAIN_SEED0, TRAIN_SEED0 + (N_TRAIN if n is None else n)))
    if split == "heldout":
        return list(range(HELDOUT_SEED0, HELDOUT_SEED0 + (N_HELDOUT if n is None else n)))
    raise ValueError(f"split must be one of {SPLITS}, got {split!r}")


def get_assets(
    split: str, n: int | None = None, root: Path | None = None
) -> list[ArticulatedAsset]:
    """All procedural assets of `split` ("train" or "heldout"), URDFs generated if needed."""
    return [procedural_asset(s, split, root) for s in split_seeds(split, n)]


def get_asset(asset_id: str, root: Path | None = None) -> ArticulatedAsset:
    """Look up a procedural asset by id (e.g. "mw_train_001000") or load a URDF path."""
    if asset_id.endswith(".urdf") or os.path.sep in asset_id:
        from sim.objects.urdf_asset import load_urdf_asset

        return load_urdf_asset(asset_id)
    parts = asset_id.split("_")
    if len(parts) != 3 or parts[0] != "mw" or parts[1] not in SPLITS or not parts[2].isdigit():
        raise ValueError(f"asset_id {asset_id!r} is not 'mw_<split>_<seed>' nor a .urdf path")
    return procedural_asset(int(parts[2]), parts[1], root)
