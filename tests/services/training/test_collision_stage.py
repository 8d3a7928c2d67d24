"""The collision stage on a collision-only dataset (no trajectories): the frame head learns
from the labels' hinge frames, figures per obstacle kind on the held-out split, and the
per-kind evaluation command's numbers equal the stage's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from experiments import collision_eval
from services.training.config import TrainConfig
from services.training.data import COLLISION_KINDS, load_collision, write_synthetic_dataset
from services.training.pipeline import train
from services.training.stages.collision import classification_metrics, report_by_kind

CFG = dict(
    d_z=16, size="small", encoder_steps=30, collision_steps=60, frame_steps=30, batch=32,
    progress=False, threads=1,
)  # fmt: skip


def _collision_only(src: Path, dst: Path, split: str, seed: int) -> None:
    """`src/split` rewritten as `dimsam collect --collision-only` writes it: a trajectory
    shard with no rows, collision labels with their kind and the closed door's hinge frame."""
    rng = np.random.default_rng(seed)
    d = dst / split
    d.mkdir(parents=True)
    with np.load(src / split / "shard_00000.npz") as z:
        traj = {k: z[k][:0] for k in z.files}
        origin, basis = z["hinge_origin"][0], z["hinge_basis"][0]
    with np.load(src / split / "collision_00000.npz") as z:
        coll = {k: z[k] for k in z.files}
    m = len(coll["label"])
    coll["obstacle_kind"] = rng.integers(0, len(COLLISION_KINDS), m).astype(np.int8)
    coll["hinge_origin"] = np.tile(origin, (m, 1)).astype(np.float32)
    coll["hinge_basis"] = np.tile(basis, (m, 1, 1)).astype(np.float32)
    np.savez(d / "shard_00000.npz", **traj)
    np.savez(d / "collision_00000.npz", **coll)
    (d / "manifest.json").write_text(json.dumps({"synthetic": True, "collision_only": True}))


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict]:
    torch.set_num_threads(1)
    full = tmp_path_factory.mktemp("full")
    write_synthetic_dataset(full, "train", 8, seed=0, n_points=96, k_full=96, n_collision=96)
    write_synthetic_dataset(full, "heldout", 2, seed=1, n_points=96, k_full=96, n_collision=48)
    out = tmp_path_factory.mktemp("ckpt")
    cfg = TrainConfig(**CFG)  # type: ignore[arg-type]
    train("encoder", full, out, cfg)
    only = tmp_path_factory.mktemp("only")
    _collision_only(full, only, "train", 0)
    _collision_only(full, only, "heldout", 1)
    res = train("collision", only, out, cfg)
    return only, out, res["collision"]


def test_collision_only_dataset_trains(trained: tuple[Path, Path, dict]) -> None:
    only, out, m = trained
    assert m["frame_head"]["labels"] == "collision samples"
    assert np.isfinite(m["frame_head"]["val"]["origin_m"])
    assert set(m["heldout_assets"]) == {"all", *COLLISION_KINDS}
    assert m["heldout_assets"]["all"]["n"] == 48
    assert sum(m["heldout_assets"][k]["n"] for k in COLLISION_KINDS) == 48
    assert set(m["val_by_kind"]["all"]) >= {"accuracy", "auroc", "precision", "recall"}
    cfg = json.loads((out / "collision" / "config.json").read_text())
    assert cfg["extra"]["metrics"]["heldout_assets"] == json.loads(json.dumps(m["heldout_assets"]))


def test_eval_command_matches_the_stage(trained: tuple[Path, Path, dict]) -> None:
    only, out, m = trained
    res = collision_eval.run(only, {"new": out / "collision"}, out / "encoder", "heldout")
    got = res["models"]["new"]
    for k in ("all", *COLLISION_KINDS):
        for f in ("accuracy", "auroc", "n"):
            assert got[k][f] == pytest.approx(m["heldout_assets"][k][f], abs=1e-6), (k, f)
    table = collision_eval.format_table(res)
    assert all(k in table for k in COLLISION_KINDS)


def test_metrics_by_hand() -> None:
    p = np.array([0.9, 0.8, 0.2, 0.6, 0.1, 0.4])
    y = np.array([1, 0, 1, 1, 0, 0])
    r = classification_metrics(p, y)
    assert r["accuracy"] == pytest.approx(4 / 6)
    assert r["precision"] == pytest.approx(2 / 3) and r["recall"] == pytest.approx(2 / 3)
    assert r["auroc"] == pytest.approx(6 / 9)
    by = report_by_kind(p, y, np.array([0, 0, 0, 2, 2, 2]))
    assert set(by) == {"all", "door_sweep", "cavity"}
    assert by["cavity"]["accuracy"] == 1.0 and by["cavity"]["auroc"] == 1.0


def test_older_collision_files_read_as_door_sweep(tmp_path: Path) -> None:
    write_synthetic_dataset(tmp_path, "train", 2, seed=0, n_points=32, k_full=32, n_collision=8)
    c = load_collision(tmp_path, "train")
    assert c is not None and not c.has_frames and c.kind is not None
    assert (c.kind == 0).all()


def _at_states(src: Path, dst: Path, split: str, seed: int) -> None:
    """`src/split` rewritten as `dimsam collect --collision-at-states` writes it: trajectories
    with their slots, each label naming a state z_2..z_T of one of them."""
    rng = np.random.default_rng(seed)
    d = dst / split
    d.mkdir(parents=True)
    with np.load(src / split / "shard_00000.npz") as z:
        traj = {k: z[k] for k in z.files}
    m_t, t = traj["angles"].shape
    traj["slot"] = np.arange(100, 100 + m_t, dtype=np.int64)  # slots are not row numbers
    with np.load(src / split / "collision_00000.npz") as z:
        coll = {k: z[k] for k in z.files}
    m = len(coll["label"])
    row = rng.integers(0, m_t, m)
    coll["traj_slot"] = traj["slot"][row]
    coll["traj_step"] = rng.integers(1, t, m).astype(np.int8)
    coll["obstacle_kind"] = rng.integers(0, len(COLLISION_KINDS), m).astype(np.int8)
    coll["hinge_origin"] = traj["hinge_origin"][row]
    coll["hinge_basis"] = traj["hinge_basis"][row]
    np.savez(d / "shard_00000.npz", **traj)
    np.savez(d / "collision_00000.npz", **coll)
    (d / "manifest.json").write_text(json.dumps({"synthetic": True, "at_states": True}))


def test_labels_at_states_also_train_at_rendered_states(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    full = tmp_path / "full"
    write_synthetic_dataset(full, "train", 8, seed=0, n_points=96, k_full=96, n_collision=64)
    write_synthetic_dataset(full, "heldout", 3, seed=1, n_points=96, k_full=96, n_collision=30)
    out = tmp_path / "ckpt"
    cfg = TrainConfig(**CFG, diffpush_steps=20, classifier_steps=20, collision_render_steps=10)  # type: ignore[arg-type]
    train("encoder", full, out, cfg)
    train("diffpush", full, out, cfg)
    train("classifiers", full, out, cfg)  # guided renderings of pushes ending closed / open
    states = tmp_path / "states"
    _at_states(full, states, "train", 0)
    _at_states(full, states, "heldout", 1)
    cd = load_collision(states, "train")
    assert cd is not None and cd.traj_slot is not None and (cd.traj_slot >= 100).all()
    m = train("collision", states, out, cfg)["collision"]
    assert m["frame_head"]["labels"] == "collision samples"
    # every held-out label at its rendering and at its encoding, side by side
    assert m["heldout_states"]["encoded"]["all"]["n"] == 30
    assert m["heldout_states"]["rendered"]["all"]["n"] >= 60  # two strengths, and z_T draws
    assert m["val_rendered_by_kind"]["all"]["n"] >= 2 * m["val"]["n"]
    # one rendering per trajectory and strength: labels at the same state share it
    from services.training.context import StageContext
    from services.training.data import load_trajectories
    from services.training.stages.collision import collision_latents, rendered_latents

    ctx = StageContext(states, out, cfg, load_trajectories(states, "train"))
    rows, zr, fr = rendered_latents(ctx, cfg, "train", cd)  # type: ignore[misc]
    n = len(cd)
    assert (rows[:n] == np.arange(n)).all() and (rows[n : 2 * n] == np.arange(n)).all()
    # then the labels at the last state of pushes ending closed or open, once per z_T draw
    ends = load_trajectories(states, "train").angles[:, -1]
    row = {int(s): i for i, s in enumerate(load_trajectories(states, "train").slot)}
    end = np.array([ends[row[int(s)]] for s in cd.traj_slot])
    last = np.flatnonzero((cd.traj_step == 7) & ((end < 0.2) | (end > 1.4))).tolist()
    assert len(last) > 0 and rows[2 * n :].tolist() == last * cfg.collision_render_goal_draws
    ze = collision_latents(ctx, "train", cd)
    assert np.linalg.norm(zr[: len(cd)] - ze, axis=1).min() > 1e-4
    state = cd.traj_slot * 100 + cd.traj_step  # type: ignore[operator]
    same = state[:, None] == state[None]
    d = np.linalg.norm(zr[: len(cd), None] - zr[None, : len(cd)], axis=2)
    assert same.sum() > len(cd) and (d[same] < 1e-6).all() and (d[~same] > 1e-6).all()
    # each rendering is located by its trajectory's encoded z_1 (the observed state)
    _, tz = ctx.latents("train")
    np.testing.assert_array_equal(fr, tz[[row[int(s)] for s in cd.traj_slot[rows]], 0])
    with pytest.raises(ValueError, match="no trajectories"):
        _collision_only(full, tmp_path / "bad", "train", 0)
        bad = load_collision(tmp_path / "bad", "train")
        bad.traj_slot, bad.traj_step = cd.traj_slot[: len(bad)], cd.traj_step[: len(bad)]
        rendered_latents(StageContext(tmp_path / "bad", out, cfg, ctx.data), cfg, "train", bad)
