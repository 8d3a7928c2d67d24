"""The stage registry: what `dimsam train` lists and `all` runs, without training anything."""

from __future__ import annotations

import subprocess
import sys

import pytest
from typer.testing import CliRunner

from dimsam_cli.commands.train import app
from services.training.config import EncoderStageConfig, TrainConfig
from services.training.stages import STAGES, Stage, in_dependency_order, register, select


def test_all_runs_the_stages_in_dependency_order() -> None:
    names = [s.name for s in select("all")]
    assert names == ["encoder", "diffpush", "classifiers", "collision", "baselines"]
    shuffled = [STAGES[n] for n in ("classifiers", "baselines", "diffpush", "encoder")]
    assert [s.name for s in in_dependency_order(shuffled)] == [
        "encoder",
        "baselines",
        "diffpush",
        "classifiers",
    ]


def test_every_stage_has_a_run_and_train_config_holds_its_settings() -> None:
    cfg = TrainConfig()
    for stage in STAGES.values():
        assert callable(stage.run), stage.name
        assert isinstance(cfg, stage.config), stage.name
        assert stage.steps_field is None or hasattr(cfg, stage.steps_field)


def test_unknown_and_duplicate_stages_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown stage 'nope'"):
        select("nope")
    with pytest.raises(ValueError, match="already registered"):
        register(Stage("encoder", "again", EncoderStageConfig))


def test_the_registry_does_not_import_torch() -> None:
    code = "import sys, services.training.stages; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "False", out.stderr


def test_cli_lists_every_registered_stage() -> None:
    r = CliRunner().invoke(app, ["--help"])
    assert r.exit_code == 0, r.output
    for name in [*STAGES, "all"]:
        assert name in r.output


def test_train_refuses_a_config_without_the_stage_settings(tmp_path) -> None:
    from services.training.data import write_synthetic_dataset
    from services.training.pipeline import train

    write_synthetic_dataset(tmp_path / "d", "train", 2, seed=0, n_points=32, k_full=32)
    with pytest.raises(TypeError, match="DiffPushStageConfig"):
        train("diffpush", tmp_path / "d", tmp_path / "ck", EncoderStageConfig(progress=False))
