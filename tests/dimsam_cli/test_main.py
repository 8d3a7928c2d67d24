from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dimsam_cli.main import app

runner = CliRunner()


def test_help_lists_registered_groups() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0, result.output
    assert "info" in result.output


def test_info_json_reports_contract() -> None:
    result = runner.invoke(app, ["info", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["contract_version"] == "v1"
    assert report["default_dims"] == {"d_z": 256, "horizon": 8, "d_q": 3, "n_points": 1024}


def test_console_script_is_installed() -> None:
    exe = Path(sys.executable).with_name("dimsam")
    assert exe.exists() or shutil.which("dimsam"), "pip install -e . should provide `dimsam`"
    out = subprocess.run([str(exe), "info"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "wire contract v1" in out.stdout


def test_help_does_not_import_torch() -> None:
    code = "import sys; from dimsam_cli.main import app; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "False", out.stderr


@pytest.mark.slow
def test_models_pipeline_glue(tmp_path: Path) -> None:
    """The CLI chain `make models` runs (train all -> angle -> rollouts -> outcome), tiny."""
    pytest.importorskip("pybullet")
    data, ck = tmp_path / "data", tmp_path / "ck"
    common = ["--size", "small", "--d-z", "16"]
    r = runner.invoke(
        app,
        ["train", "all", "--synthetic", "24", "--steps-scale", "0.01", "--data", str(data),
         "--out", str(ck), *common],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    r = runner.invoke(
        app,
        ["train", "angle", "--data", str(data), "--out", str(ck), "--stage-steps", "angle=3",
         *common],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    for split, n, out in (("train", "3", "rollouts"), ("heldout", "2", "rollouts_heldout")):
        r = runner.invoke(
            app,
            ["rollouts", "--checkpoint", str(ck), "--out", str(data / out), "--episodes", n,
             "--split", split, "--steps", "2", "--no-progress", "--threads", "1"],
        )  # fmt: skip
        assert r.exit_code == 0, r.output
    r = runner.invoke(
        app,
        ["train", "outcome", "--data", str(data), "--out", str(ck), "--steps-scale", "0.05",
         "--json", *common],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    manifest = json.loads((ck / "manifest.json").read_text())
    assert {"outcome", "angle_estimator"} <= set(manifest["models"])
    assert manifest["metrics"]["components"]["outcome"]["heldout_assets"]["n"] == 2 * 8
    # the ranking audit runs on what the chain made, and refuses a single candidate by name
    r = runner.invoke(
        app,
        ["eval", "ranking", "--checkpoint", str(ck), "--episodes", "2", "--candidates", "2",
         "--steps", "2", "--threads", "1", "--plot", str(tmp_path / "r.png"),
         "--save", str(tmp_path / "a.npz"), "--json"],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    res = json.loads(r.output[r.output.index("{") :])
    assert res["candidates"] == 2 and "best_in_hindsight" in res["errors"]
    # `dimsam train` records the scene's mirror plane, so the audit reads through it, and
    # rescoring (the observed reading alone) refuses that audit by name
    assert res["mirror"] is True
    r = runner.invoke(app, ["eval", "rescore", str(tmp_path / "a.npz"), "--checkpoint", str(ck)])
    assert r.exit_code != 0 and "--no-mirror" in r.output
    r = runner.invoke(
        app,
        ["eval", "ranking", "--checkpoint", str(ck), "--episodes", "2", "--candidates", "2",
         "--steps", "2", "--threads", "1", "--plot", str(tmp_path / "r.png"),
         "--save", str(tmp_path / "a.npz"), "--no-mirror", "--json"],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    res = json.loads(r.output[r.output.index("{") :])
    assert res["mirror"] is False
    # its saved candidates rescore in other door frames; a missing file is refused by name
    r = runner.invoke(
        app, ["eval", "rescore", str(tmp_path / "a.npz"), "--checkpoint", str(ck), "--json"]
    )
    assert r.exit_code == 0, r.output
    rs = json.loads(r.output[r.output.index("{") :])
    assert rs["pick_error"]["joint"] == pytest.approx(res["errors"]["picked_by_outcome"]["mean"])
    r = runner.invoke(app, ["eval", "rescore", str(tmp_path / "nope.npz"), "--checkpoint", str(ck)])
    assert r.exit_code != 0 and "nope.npz" in r.output
    r = runner.invoke(app, ["eval", "ranking", "--checkpoint", str(ck), "--candidates", "1"])
    assert r.exit_code != 0 and "candidates" in r.output
    r = runner.invoke(app, ["eval", "ranking", "--checkpoint", str(ck), "--views", "3"])
    assert r.exit_code != 0 and "views" in r.output
    r = runner.invoke(
        app,
        ["eval", "ranking", "--checkpoint", str(ck), "--goal", "fully_closed", "--episodes", "2",
         "--candidates", "2", "--steps", "2", "--threads", "1", "--json"],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    res = json.loads(r.output[r.output.index("[\n") :])
    assert res[0]["goal"] == "fully_closed" and "best_in_hindsight" in res[0]["success"]
    r = runner.invoke(app, ["eval", "ranking", "--checkpoint", str(ck), "--goal", "ajar"])
    assert r.exit_code != 0 and "ajar" in r.output


def test_mirror_defaults_to_what_the_checkpoint_declares() -> None:
    import dataclasses

    import typer

    from dimsam_cli.commands.eval import _mirror
    from services.models.bundle import ModelBundle
    from shared_schemas import ModelDims

    b = ModelBundle.random_init(ModelDims(d_z=16, n_points=64), seed=0)
    assert _mirror(b, None) is False and _mirror(b, False) is False
    with pytest.raises(typer.BadParameter, match="mirror_plane_x"):
        _mirror(b, True)
    b.encoder.cfg = dataclasses.replace(b.encoder.cfg, mirror_plane_x=0.0)
    assert _mirror(b, None) is True and _mirror(b, False) is False


@pytest.mark.parametrize("table", ["guided", "bidirectional"])
def test_tables_refuse_an_unknown_view_count(table: str) -> None:
    r = runner.invoke(app, ["eval", table, "--views", "3"])
    assert r.exit_code != 0 and "--views" in r.output


def test_tables_default_to_the_headline_configuration_and_paper_to_the_papers() -> None:
    from dimsam_cli.commands.eval import resolve_protocol

    unset = {"sampler": None, "steps": None, "candidates": None, "retries": None}
    assert resolve_protocol("bidirectional", False, **unset) == {
        "sampler": "ddim", "steps": 50, "candidates": 32, "retries": 3,
    }  # fmt: skip
    assert resolve_protocol("guided", False, **unset) == {
        "sampler": "ddim", "steps": 50, "candidates": 8, "retries": 2,
    }  # fmt: skip
    paper = {"sampler": "ddpm", "steps": None, "candidates": 1, "retries": 0}
    assert resolve_protocol("guided", True, **unset) == paper
    # explicit options win over either base; unset steps follow the sampler actually run
    assert resolve_protocol("bidirectional", True, **{**unset, "candidates": 4}) == {
        **paper, "candidates": 4,
    }  # fmt: skip
    assert resolve_protocol("bidirectional", False, **{**unset, "sampler": "ddpm"})["steps"] is None
    assert resolve_protocol("guided", True, **{**unset, "sampler": "ddim"})["steps"] == 50
    assert resolve_protocol("guided", False, **{**unset, "steps": 20, "retries": 0}) == {
        "sampler": "ddim", "steps": 20, "candidates": 8, "retries": 0,
    }  # fmt: skip


def test_guided_headline_guides_only_opening_goals_by_the_outcome_model() -> None:
    from dimsam_cli.commands.eval import OPENING_OUTCOME_SCALE, guided_outcome_scale

    assert guided_outcome_scale("fully_open", False, None, True) == OPENING_OUTCOME_SCALE
    assert guided_outcome_scale("half_open", False, None, True) == OPENING_OUTCOME_SCALE
    assert guided_outcome_scale("fully_closed", False, None, True) == 0.0
    assert guided_outcome_scale("half_closed", False, None, True) == 0.0
    # the paper's protocol, a checkpoint without the outcome model, and explicit values
    assert guided_outcome_scale("fully_open", True, None, True) == 0.0
    assert guided_outcome_scale("fully_open", False, None, False) == 0.0
    assert guided_outcome_scale("fully_closed", False, 3.0, True) == 3.0
    assert guided_outcome_scale("fully_open", False, 0.0, True) == 0.0


def test_bench_motion_prints_its_figures() -> None:
    r = runner.invoke(app, ["bench", "motion", "--queries", "1", "--ik", "2", "--seed", "3"])
    assert r.exit_code == 0, r.output
    for line in ("validity checks:", "IK, position only:", "plan, IK pairs across the box"):
        assert line in r.output
    assert "solved paths failing re-check: 0" in r.output


def test_bench_arm_push_prints_its_table() -> None:
    from sim.push.arm import _ARMS
    from sim.world import get_world

    r = runner.invoke(app, ["bench", "arm-push", "--episodes", "2", "--seed", "5"])
    assert r.exit_code == 0, r.output
    assert "2 episodes, seed 5" in r.output and "floating tool" in r.output
    assert get_world() not in _ARMS  # the harness unloads its Panda
