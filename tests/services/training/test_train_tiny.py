"""Tiny train-then-evaluate run on synthetic data in the agreed shard format."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from services.models.bundle import ModelBundle
from services.training.config import TrainConfig
from services.training.data import (
    load_collision,
    load_rollouts,
    load_trajectories,
    write_synthetic_dataset,
    write_synthetic_rollouts,
)
from services.training.loop import fit
from services.training.pipeline import train
from services.training.stages.collision import auroc


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("data")
    write_synthetic_dataset(root, "train", 24, seed=0, n_points=96, k_full=96, n_collision=48)
    write_synthetic_dataset(root, "heldout", 6, seed=1, n_points=96, k_full=96, n_collision=16)
    out = tmp_path_factory.mktemp("ckpt")
    cfg = TrainConfig(
        d_z=16, size="small", encoder_steps=40, diffpush_steps=60, classifier_steps=150,
        collision_steps=20, baseline_steps=20, ebm_steps=20, batch=64, progress=False,
        threads=1,
    )  # fmt: skip
    res = train("all", root, out, cfg)
    return root, out, res


def test_format_roundtrip(trained) -> None:
    root, _, _ = trained
    d = load_trajectories(root, "train")
    assert d.clouds.shape == (24, 8, 96, 3) and d.q.shape == (24, 8, 3)
    c = load_collision(root, "train")
    assert c is not None and c.obstacle_pos.shape == (48, 3)


def test_all_stages_and_bundle(trained) -> None:
    root, out, res = trained
    assert set(res["timings_s"]) == {"encoder", "diffpush", "classifiers", "collision", "baselines"}
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] and manifest["data_manifest_sha256"]
    log = json.loads((out / "train_log.json").read_text())
    assert log[-1]["data_manifest_sha256"] == manifest["data_manifest_sha256"]
    b = ModelBundle.from_pretrained(out)
    assert b.version == manifest["version"]
    # door-frame path (the default): heads trained on the synthetic hinge labels, errors logged
    comp = manifest["metrics"]["components"]
    assert b.diffpush.frame_head is not None and b.models["regression"].frame_head is not None
    assert np.isfinite(comp["diffpush"]["frame_head"]["val"]["origin_m"])
    assert comp["encoder"]["aux_frame_weight"] > 0 and "frame_head" in comp["encoder"]["val"]
    d = load_trajectories(root, "heldout")
    z = b.encode(torch.from_numpy(d.clouds[:, 0]))
    gens = [torch.Generator().manual_seed(i) for i in range(len(z))]
    zz, q = b.sample_trajectories("bidirectional", z, z, gens, steps=10, sampler="ddim")
    assert torch.equal(zz[:, 0], z) and torch.isfinite(q).all()
    assert {"regression", "ebm"} <= set(b.models)
    with torch.no_grad():
        assert b.models["regression"](z, z).shape == (len(z), 7, 3)
    assert b.models["ebm"].sample(z, z, gens, n_candidates=32, iters=2).shape == (len(z), 7, 3)


def test_guidance_raises_classifier_probability(trained) -> None:
    _, out, _ = trained
    b = ModelBundle.from_pretrained(out)
    z1 = b.diffpush.z_mean.repeat(16, 1)
    g = lambda: [torch.Generator().manual_seed(100 + i) for i in range(16)]  # noqa: E731
    name = "fully_open"
    zs0, _ = b.sample_trajectories("forward", z1, None, g(), steps=10, sampler="ddim")
    zs1, _ = b.sample_trajectories(
        "guided", z1, None, g(), steps=10, sampler="ddim", guidance=[(name, 20.0)]
    )
    p0 = b.classify(zs0[:, -1], [name])[name].mean()
    p1 = b.classify(zs1[:, -1], [name])[name].mean()
    assert p1 > p0


def test_resume_continues(tmp_path) -> None:
    torch.manual_seed(0)
    m = torch.nn.Linear(3, 1)
    x = torch.randn(32, 3)

    def loss(g):
        return (m(x) ** 2).mean()

    r1 = fit(m, loss, 10, state_dir=tmp_path / "s", progress=False, save_every=5)
    r2 = fit(m, loss, 20, state_dir=tmp_path / "s", progress=False)
    assert r1["steps"] == 10 and r2["steps"] == 20
    assert not list(tmp_path.rglob("*.pt"))


def test_auroc() -> None:
    assert auroc(np.array([0.1, 0.2, 0.8, 0.9]), np.array([0, 0, 1, 1])) == 1.0
    assert auroc(np.array([0.5, 0.5]), np.array([0, 1])) == 0.5


def test_fit_ema_weights_are_the_average(tmp_path) -> None:
    torch.manual_seed(0)
    m = torch.nn.Linear(3, 1)
    x, y = torch.randn(64, 3), torch.randn(64, 1)

    def loss(g: torch.Generator) -> torch.Tensor:
        return ((m(x) - y) ** 2).mean()

    r = fit(m, loss, 30, lr=0.1, progress=False, ema_decay=0.9, state_dir=tmp_path / "s")
    assert r["ema_decay"] == 0.9
    ema_w = m.weight.detach().clone()
    # resuming a finished run reloads the same EMA weights
    m2 = torch.nn.Linear(3, 1)
    fit(m2, loss, 30, lr=0.1, progress=False, ema_decay=0.9, state_dir=tmp_path / "s")
    assert torch.equal(m2.weight.detach(), ema_w)


def test_fit_ignores_resume_state_of_other_architecture(tmp_path) -> None:
    x = torch.randn(16, 3)

    def run(width: int) -> dict:
        m = torch.nn.Sequential(torch.nn.Linear(3, width), torch.nn.Linear(width, 1))
        return fit(m, lambda g: m(x).pow(2).mean(), 6, progress=False, state_dir=tmp_path / "s")

    assert run(4)["steps"] == 6
    assert run(5)["steps"] == 6  # fresh start instead of a shape-mismatch crash


def test_outcome_stage_learns_the_rollout_rule(trained) -> None:
    root, out, _ = trained
    cfg = TrainConfig(d_z=16, size="small", outcome_steps=400, progress=False, threads=1)
    with pytest.raises(FileNotFoundError, match="dimsam rollouts"):
        train("outcome", root, out, cfg)
    write_synthetic_rollouts(root, "train", candidates=6, seed=0)
    res = train("outcome", root, out, cfg)
    m = res["outcome"]
    ro = load_rollouts(root / "rollouts")
    spread = float(np.abs(ro.final_angle - ro.final_angle.mean()).mean())
    # held-back episodes: far better than the best constant guess
    assert m["val"]["rollouts"]["mae_rad"] < 0.6 * spread
    sel = m["val"]["rollouts"]["bidirectional_selection"]
    assert sel["best_in_hindsight_err_rad"] <= sel["picked_by_outcome_err_rad"]
    assert sel["picked_by_outcome_err_rad"] < sel["first_candidate_err_rad"]
    b = ModelBundle.from_pretrained(out)
    assert b.outcome is not None
    assert json.loads((out / "manifest.json").read_text())["models"]["outcome"]["sha256"]
    # new rollouts into the same checkpoint train afresh: the finished state of the first
    # rollouts must not be resumed (it was: 0 steps trained, the old model kept)
    write_synthetic_rollouts(root, "train", candidates=6, seed=1)
    m2 = train("outcome", root, out, cfg)["outcome"]
    assert m2["rollouts_sha256"] != m["rollouts_sha256"]
    assert m2["final_loss_ema"] is not None and m2["train_seconds"] > 0, m2


def test_angle_stage_fine_tunes_a_copy_of_the_encoder(trained, tmp_path) -> None:
    root, out, _ = trained
    cfg = TrainConfig(
        d_z=16, size="small", angle_steps=150, angle_batch=32, angle_lr=1e-3, progress=False,
        threads=1,
    )  # fmt: skip
    with pytest.raises(FileNotFoundError, match="trained encoder"):
        train("angle", root, tmp_path / "empty", cfg)
    enc_sha = json.loads((out / "manifest.json").read_text())["models"]["encoder"]["sha256"]
    m = train("angle", root, out, cfg)["angle"]
    # on held-out clouds the fine-tuned copy reads the angle better than the head it started as
    v = m["val"]
    assert v["estimator_mae_rad"] < v["encoder_head_mae_rad"], v
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["models"]["encoder"]["sha256"] == enc_sha == m["encoder_sha256"]
    b = ModelBundle.from_pretrained(out)
    assert b.angle_estimator is not None
    clouds = torch.from_numpy(load_trajectories(root, "heldout").clouds[:, 0])
    assert torch.equal(b.read_angle(clouds), b.angle_estimator.read(clouds))
    # the stage calibrates its read-out on the 24 final states: 4 knots (>= 5 clouds each)
    assert m["calibration"]["knots"] == 4 == b.angle_estimator.cfg.calibration_knots
    # it averages more point subsets than the encoder it started from (an inference option)
    assert (
        b.angle_estimator.cfg.test_subsets == cfg.angle_test_subsets != b.encoder.cfg.test_subsets
    )
    assert set(m["calibration"]["val_final_states"]) >= {"raw_mae_rad", "calibrated_mae_rad"}
    # `calibrate` refits the map alone: same network, another map, another checksum
    with pytest.raises(FileNotFoundError, match="no angle estimator"):
        train("calibrate", root, tmp_path / "empty", cfg)
    sha = json.loads((out / "manifest.json").read_text())["models"]["angle_estimator"]["sha256"]
    cm = train("calibrate", root, out, dataclasses.replace(cfg, angle_calibration_knots=2))
    assert cm["calibrate"]["knots"] == 2
    # the refit starts from the network's raw read-out, not from the old map's readings
    raw = [x["val_final_states"]["raw_mae_rad"] for x in (m["calibration"], cm["calibrate"])]
    assert raw[0] == pytest.approx(raw[1], abs=1e-6)
    b2 = ModelBundle.from_pretrained(out)
    assert b2.angle_estimator.cfg.calibration_knots == 2  # type: ignore[union-attr]
    assert torch.equal(b2.angle_estimator.read_raw(clouds), b.angle_estimator.read_raw(clouds))  # type: ignore[union-attr]
    assert (
        json.loads((out / "manifest.json").read_text())["models"]["angle_estimator"]["sha256"]
        != sha
    )


def test_resume_state_belongs_to_the_data_it_was_trained_on(tmp_path) -> None:
    """A finished run's resume state must not stand in for training on other data that
    shares the work directory (it used to: the second run trained 0 steps)."""
    torch.set_num_threads(1)
    cfg = TrainConfig(
        d_z=16, size="small", encoder_steps=5, batch=16, progress=False, threads=1,
        work_dir=str(tmp_path / "work"),
    )  # fmt: skip
    results = []
    for seed in (0, 1):
        data = tmp_path / f"data{seed}"
        write_synthetic_dataset(data, "train", 6, seed=seed, n_points=96, k_full=96, n_collision=8)
        results.append(train("encoder", data, tmp_path / f"ck{seed}", cfg)["encoder"])
    assert all(r["final_loss_ema"] is not None for r in results), results
