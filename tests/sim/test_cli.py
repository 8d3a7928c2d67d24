"""`dimsam collect` and `dimsam sim ...` commands."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image
from typer.testing import CliRunner

from dimsam_cli.main import app
from sim.dataset.format import load_split


def test_collect_command(tmp_path: Path) -> None:
    args = [
        "collect",
        "--out",
        str(tmp_path),
        "--split",
        "train",
        "--trajectories",
        "2",
        "--seed",
        "3",
        "--workers",
        "1",
        "--shard-size",
        "2",
        "--n-points",
        "64",
        "--n-full",
        "64",
        "--n-assets",
        "2",
        "--min-standoff",
        "0.25",
        "--no-progress",
    ]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "valid trajectories" in r.output
    d = load_split(tmp_path, "train")
    assert d["clouds"].shape[1:] == (8, 64, 3) and d["manifest"]["seeds"]["seed"] == 3
    assert d["manifest"]["config"]["camera"]["min_standoff"] == 0.25


def test_collect_external_urdf(tmp_path: Path, cabinet_urdf: Path) -> None:
    args = [
        "collect",
        "--out",
        str(tmp_path),
        "--split",
        "cabinet",
        "--trajectories",
        "2",
        "--workers",
        "1",
        "--n-points",
        "64",
        "--n-full",
        "64",
        "--asset-urdf",
        str(cabinet_urdf),
        "--no-progress",
    ]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    d = load_split(tmp_path, "cabinet")
    assert d["manifest"]["assets"][0]["door_joint"] == "leaf_hinge" and len(d["angles"]) >= 1


def test_render_commands(tmp_path: Path) -> None:
    for what, name in (
        ("observation", "obs.png"),
        ("scene", "scene.png"),
        ("trajectory", "traj.gif"),
    ):
        out = tmp_path / name
        r = CliRunner().invoke(
            app,
            [
                "sim",
                "render",
                "--what",
                what,
                "--asset",
                "mw_heldout_900000",
                "--angle",
                "1.0",
                "--out",
                str(out),
            ],
        )
        assert r.exit_code == 0, r.output
        im = Image.open(out)
        assert im.size[0] > 100 and np.asarray(im.convert("RGB")).std() > 5  # not blank


def test_push_and_observe_commands(tmp_path: Path) -> None:
    r = CliRunner().invoke(
        app, ["sim", "push", "--asset", "mw_train_001001", "--start", "1.2", "--target", "0.2"]
    )
    assert r.exit_code == 0 and '"final_angle"' in r.output, r.output
    out = tmp_path / "c.npy"
    r = CliRunner().invoke(
        app, ["sim", "observe", "--angle", "0.5", "--out", str(out), "--n-points", "200"]
    )
    assert r.exit_code == 0, r.output
    assert np.load(out).shape == (200, 3)
    r = CliRunner().invoke(app, ["sim", "assets", "--split", "heldout"])
    assert r.exit_code == 0 and "mw_heldout_900000" in r.output
