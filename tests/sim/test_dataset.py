"""Collection: format, determinism for a seed (any worker count), resumability, reader."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from sim.dataset.collect import (
    CollectConfig,
    collect,
    collision_kind,
    simulate_collision,
    simulate_trajectory,
    slot_seed,
)
from sim.dataset.format import (
    COLLISION_ARRAYS,
    EXTRA_COLLISION_ARRAYS,
    FORMAT_VERSION,
    TRAJ_ARRAYS,
    load_split,
)
from sim.dataset.labels import COLLISION_KINDS
from sim.world import World

TINY = dict(
    trajectories=4,
    shard_size=2,
    n_points=96,
    n_full=64,
    collision_per_traj=2,
    n_assets=4,
    workers=1,
)


def _arrays(root: Path, split: str = "train") -> dict[str, np.ndarray]:
    d = load_split(root, split)
    out = {k: v for k, v in d.items() if isinstance(v, np.ndarray)}
    out.update({"collision/" + k: v for k, v in d["collision"].items()})
    return out


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ds")
    collect(root, CollectConfig(**TINY), progress=False)
    return root


def test_format_and_reader(tiny: Path) -> None:
    d = load_split(tiny, "train")
    m = d["manifest"]
    n = m["counts"]["trajectories"]
    assert n == 4 and m["format_version"] == FORMAT_VERSION == 2 and m["complete"]
    assert len(m["assets"]) == 4 and len(m["shards"]) == 2
    assert {"seeds", "config", "timing", "counts"} <= m.keys()
    t = 8
    shapes = {
        "clouds": (n, t, 96, 3),
        "full_clouds": (n, t, 64, 3),
        "angles": (n, t),
        "q": (n, t, 3),
        "object_pose": (n, 7),
        "asset_index": (n,),
        "traj_seed": (n,),
        "direction": (n,),
    }
    for k, (dtype, _) in TRAJ_ARRAYS.items():
        assert d[k].dtype == np.dtype(dtype) and d[k].shape == shapes[k], k
    c = d["collision"]
    for k, (dtype, _) in COLLISION_ARRAYS.items():
        assert c[k].dtype == np.dtype(dtype) and len(c[k]) == 8, k
    assert c["clouds"].shape == (8, 96, 3)
    # direction agrees with the recorded angles; q_1 is pre-contact (z_2 == z_1)
    delta = d["angles"][:, -1] - d["angles"][:, 0]
    assert np.all(np.sign(delta) == d["direction"])
    assert np.allclose(d["angles"][:, 1], d["angles"][:, 0], atol=0.02)
    assert np.all((d["asset_index"] >= 0) & (d["asset_index"] < 4))
    # closed-door hinge frame: orthonormal, and the push waypoints sit at the recorded push
    # height along its axis (so q written in this frame is the push in door coordinates)
    b = d["hinge_basis"]
    assert np.allclose(np.einsum("mji,mjk->mik", b, b), np.eye(3), atol=1e-4)
    rvh = np.einsum("mji,mtj->mti", b, d["q"] - d["hinge_origin"][:, None])
    assert np.allclose(rvh[:, 1:-1, 2], d["push_height"][:, None], atol=0.02)
    # partial clouds lie within their full clouds' extent (world frame, same step)
    for i in range(n):
        for s in (0, t - 1):
            lo, hi = d["full_clouds"][i, s].min(0) - 0.05, d["full_clouds"][i, s].max(0) + 0.05
            assert (
                np.mean(np.all((d["clouds"][i, s] > lo) & (d["clouds"][i, s] < hi), axis=1)) > 0.95
            )
    files = sorted(p.name for p in (tiny / "train").iterdir())
    assert files == [
        "collision_00000.npz",
        "collision_00001.npz",
        "manifest.json",
        "shard_00000.npz",
        "shard_00001.npz",
    ]
    json.loads((tiny / "train" / "manifest.json").read_text())


def test_deterministic_and_resumable(tiny: Path, tmp_path: Path) -> None:
    collect(tmp_path, CollectConfig(**TINY), progress=False)
    a, b = _arrays(tiny), _arrays(tmp_path)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    # resume: delete one shard, rerun -> only it is redone, identical arrays
    shard = tmp_path / "train" / "shard_00001.npz"
    other = tmp_path / "train" / "shard_00000.npz"
    mtime = other.stat().st_mtime_ns
    shard.unlink()
    m = collect(tmp_path, CollectConfig(**TINY), progress=False)
    assert m["complete"] and other.stat().st_mtime_ns == mtime
    c = _arrays(tmp_path)
    for k in a:
        np.testing.assert_array_equal(a[k], c[k], err_msg=k)


def test_slot_independent_of_history() -> None:
    cfg = CollectConfig(**TINY)
    from sim.objects.assets import get_assets

    assets = get_assets("train", 4)
    s = slot_seed(0, "train", 3, 0)
    w1 = World()
    r1, _ = simulate_trajectory(w1, assets, s, cfg)
    w2 = World()
    simulate_trajectory(w2, assets, slot_seed(0, "train", 9, 0), cfg)  # run another first
    r2, _ = simulate_trajectory(w2, assets, s, cfg)
    assert r1 is not None and r2 is not None
    for k in r1:
        np.testing.assert_array_equal(r1[k], r2[k], err_msg=k)
    w1.client.disconnect()
    w2.client.disconnect()


def test_two_workers_match_one(tiny: Path, tmp_path: Path) -> None:
    collect(tmp_path, CollectConfig(**{**TINY, "workers": 2}), progress=False)
    a, b = _arrays(tiny), _arrays(tmp_path)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_heldout_split_uses_heldout_assets(tmp_path: Path) -> None:
    m = collect(
        tmp_path, CollectConfig(**{**TINY, "split": "heldout", "trajectories": 2}), progress=False
    )
    assert all(a["asset_id"].startswith("mw_heldout_") for a in m["assets"])
    with pytest.raises(ValueError, match="no manifest"):
        load_split(tmp_path, "train")


def test_the_static_camera_keeps_its_standoff_through_the_push() -> None:
    """The camera watches all T states from one viewpoint; it keeps its standoff from each,
    and with the rule off some drawn viewpoints would not."""
    from sim.objects.assets import get_assets
    from sim.perception.camera import CameraConfig

    assets = get_assets("train", 4)
    world = World()
    nearest = {"on": [], "off": []}
    for key, standoff in (("on", 0.3), ("off", 0.0)):
        cfg = CollectConfig(**TINY, camera=CameraConfig(min_standoff=standoff))
        for i in range(12):
            rec, _ = simulate_trajectory(world, assets, slot_seed(0, "train", i, 0), cfg)
            if rec is None:
                continue
            la = world.load(assets[int(rec["asset_index"])])
            eye = rec["camera_eye"].astype(np.float64)
            d = []
            for a in rec["angles"]:
                world.activate(la.asset, rec["object_pose"].astype(np.float64), float(a))
                d.append(np.linalg.norm(world.surface_points(la) - eye, axis=1).min())
            nearest[key].append(min(d))
    world.client.disconnect()
    assert len(nearest["on"]) >= 8
    assert min(nearest["on"]) > 0.3 - 1e-3  # float32 eye
    assert min(nearest["off"]) < 0.3


MIX = (0.25, 0.3, 0.25, 0.2)


def test_collision_only_collects_every_kind(tmp_path: Path) -> None:
    """`collision_only`: no trajectories, every slot's collision labels, kinds mixed as
    asked, each sample with its closed door's hinge frame; deterministic for any worker
    count."""
    cfg = CollectConfig(
        **{**TINY, "trajectories": 6, "shard_size": 3, "collision_per_traj": 10},
        collision_only=True,
        collision_mix=MIX,
    )
    m = collect(tmp_path / "a", cfg, progress=False)
    d = load_split(tmp_path / "a", "train")
    assert m["complete"] and m["counts"]["trajectories"] == 0 and m["counts"]["attempts"] == 0
    assert d["angles"].shape == (0, 8) and d["clouds"].shape == (0, 8, 96, 3)
    c = d["collision"]
    n = len(c["label"])
    assert 55 <= n <= 60  # a sample whose viewpoint misses the object is dropped
    for k, (dtype, _) in {**COLLISION_ARRAYS, **EXTRA_COLLISION_ARRAYS}.items():
        assert c[k].dtype == np.dtype(dtype) and len(c[k]) == n, k
    kinds = m["counts"]["collision_kinds"]
    assert [kinds[k]["n"] for k in COLLISION_KINDS] == np.bincount(c["obstacle_kind"]).tolist()
    assert all(kinds[k]["n"] >= 8 for k in COLLISION_KINDS)
    b = c["hinge_basis"]
    assert np.allclose(np.einsum("mji,mjk->mik", b, b), np.eye(3), atol=1e-4)
    collect(tmp_path / "b", dataclasses.replace(cfg, workers=2), progress=False)
    e = load_split(tmp_path / "b", "train")["collision"]
    for k in c:
        np.testing.assert_array_equal(c[k], e[k], err_msg=k)


def test_collision_at_states_labels_the_trajectories_states(tmp_path: Path) -> None:
    """`collision_at_states`: each label names a state z_2..z_T of its slot's trajectory,
    carries that state's door angle, cloud, pose and hinge frame, and its label is the true
    geometry at that angle; deterministic for any worker count."""
    from sim.dataset.format import STATE_COLLISION_ARRAYS
    from sim.dataset.labels import box_intersects
    from sim.objects.assets import get_assets
    from sim.world import quat_to_matrix

    cfg = CollectConfig(
        **{**TINY, "trajectories": 4, "collision_per_traj": 6},
        collision_at_states=True,
        collision_mix=MIX,
    )
    m = collect(tmp_path / "a", cfg, progress=False)
    d = load_split(tmp_path / "a", "train")
    c = d["collision"]
    n = len(c["label"])
    assert n == 6 * m["counts"]["trajectories"] > 0
    for k, (dtype, _) in {**COLLISION_ARRAYS, **EXTRA_COLLISION_ARRAYS,
                          **STATE_COLLISION_ARRAYS}.items():  # fmt: skip
        assert c[k].dtype == np.dtype(dtype) and len(c[k]) == n, k
    row = np.array([list(d["slot"]).index(s) for s in c["traj_slot"]])
    t = c["traj_step"].astype(int)
    assert (t >= 1).all() and (t < d["angles"].shape[1]).all()
    np.testing.assert_array_equal(c["angles"], d["angles"][row, t])
    np.testing.assert_array_equal(c["clouds"], d["clouds"][row, t])
    np.testing.assert_array_equal(c["object_pose"], d["object_pose"][row])
    np.testing.assert_array_equal(c["hinge_origin"], d["hinge_origin"][row])
    assets = get_assets("train", 4)
    world = World()
    for i in range(n):  # the label is the geometry at the state's angle
        la = world.load(assets[int(c["asset_index"][i])])
        world.activate(assets[int(c["asset_index"][i])], c["object_pose"][i].astype(float),
                       float(c["angles"][i]))  # fmt: skip
        pose = c["object_pose"][i].astype(float)
        rot = quat_to_matrix(pose[3:])
        centre = pose[:3] + rot @ c["obstacle_pos"][i]
        yaw = float(c["obstacle_yaw"][i]) + np.arctan2(rot[1, 0], rot[0, 0])
        assert box_intersects(world, la, centre, yaw, c["obstacle_size"][i]) == bool(c["label"][i])
    collect(tmp_path / "b", dataclasses.replace(cfg, workers=2), progress=False)
    e = load_split(tmp_path / "b", "train")["collision"]
    for k in c:
        np.testing.assert_array_equal(c[k], e[k], err_msg=k)
    with pytest.raises(ValueError, match="collision_only"):
        collect(tmp_path / "c", dataclasses.replace(cfg, collision_only=True), progress=False)


def test_collision_kind_draw() -> None:
    draws = np.array([collision_kind(s, MIX) for s in range(3000)])
    assert np.allclose(np.bincount(draws, minlength=4) / 3000, MIX, atol=0.03)
    assert {collision_kind(s, (0, 0, 2.0, 0)) for s in range(50)} == {2}
    with pytest.raises(ValueError, match="collision_mix"):
        collision_kind(0, (1.0, -1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="collision_mix"):
        collision_kind(0, (1.0, 0.0, 0.0))  # one weight per kind


def test_default_mix_keeps_the_door_sweep_samples() -> None:
    """The default mix (door-sweep boxes only) draws each sample as before the kinds, and
    hashes as before; another mix changes the hash."""
    from sim.objects.assets import get_assets

    assets = get_assets("train", 4)
    world = World()
    cfg = CollectConfig(**TINY)
    s = slot_seed(0, "train/collision", 5, 0)
    r = simulate_collision(world, assets, s, cfg)
    r3 = simulate_collision(world, assets, s, CollectConfig(**TINY, collision_mix=(3.0, 0, 0, 0)))
    assert r is not None and r3 is not None and int(r["obstacle_kind"]) == 0
    for k in r:
        np.testing.assert_array_equal(r[k], r3[k], err_msg=k)
    d = CollectConfig(**TINY).to_dict()
    assert cfg.content_hash(assets) == CollectConfig(**TINY, collision_only=False).content_hash(
        assets
    )
    assert cfg.content_hash(assets) != CollectConfig(**TINY, collision_mix=MIX).content_hash(assets)
    assert d["collision_mix"] == (1.0, 0.0, 0.0, 0.0)
    # a mix without `reach` hashes as it did with three kinds
    three = CollectConfig(**TINY, collision_mix=(1.0, 1.0, 1.0, 0.0)).to_dict()
    assert three["collision_mix"][3] == 0.0
    world.client.disconnect()


def test_reach_boxes_are_arm_sized_and_reach_into_the_cavity() -> None:
    """`reach` labels: link-sized boxes from the cavity's back half to beyond its open front,
    mostly with the door open; both labels occur."""
    from sim.dataset.labels import cavity_box
    from sim.objects.assets import get_assets
    from sim.world import quat_to_matrix

    assets = [a for a in get_assets("train", 6) if a.source == "procedural"]
    world = World()
    cfg = CollectConfig(**TINY, collision_mix=(0.0, 0.0, 0.0, 1.0))
    labels, angles = [], []
    for j in range(24):
        r = simulate_collision(world, assets, slot_seed(0, "train/collision", j, 0), cfg)
        if r is None:
            continue
        assert int(r["obstacle_kind"]) == COLLISION_KINDS.index("reach")
        size = np.sort(r["obstacle_size"])
        assert 0.08 - 1e-6 <= size[2] <= 0.26 + 1e-6 and 0.03 - 1e-6 <= size[0]
        la = world.load(assets[int(r["asset_index"])])
        lo, hi = cavity_box(la)
        pose = r["object_pose"].astype(np.float64)
        centre = pose[:3] + quat_to_matrix(pose[3:]) @ r["obstacle_pos"].astype(np.float64)
        base = world.base_frame(la)  # the object stays where the sample put it
        local = (centre - base[:3, 3]) @ base[:3, :3]
        assert (lo[0] + hi[0]) / 2 - 1e-4 <= local[0] <= hi[0] + 0.18 + 1e-4
        assert lo[1] - 1e-4 <= local[1] <= hi[1] + 1e-4 and lo[2] - 1e-4 <= local[2]
        labels.append(int(r["label"]))
        angles.append(float(r["angles"]))
        assert hi[0] > lo[0]
    world.client.disconnect()
    assert len(labels) >= 16 and 0 < sum(labels) < len(labels)
    assert np.mean(np.asarray(angles) >= 1.0) >= 0.5
