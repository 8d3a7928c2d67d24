"""Config defaults are the shipped model's configuration, and older config files keep their
meaning: a format-1 config.json (no config_format) fills missing fields with the defaults of
that time (services/models/checkpoint.py)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest
import torch

from services.models.bundle import (
    COMPONENTS,
    MANIFEST,
    ModelBundle,
    default_configs,
    default_repo_checkpoint,
)
from services.models.checkpoint import CONFIG_FORMAT, CONFIG_NAME, config_from_dict

CHECKPOINT = default_repo_checkpoint("microwave")
needs_checkpoint = pytest.mark.skipif(
    not (CHECKPOINT / MANIFEST).exists(), reason=f"no committed checkpoint at {CHECKPOINT}"
)

# the defaults before they were made the shipped model's: what a field missing from a
# format-1 config.json means (written out here, independent of the classes' own tables)
FORMAT1: dict[str, dict[str, Any]] = {
    "encoder": dict(
        n_points=256, aux_frame=False, center_input=False, test_subsets=1, mirror_plane_x=None
    ),
    "decoder": {},
    "diffpush": dict(
        q_loss_weight=30.0,
        global_cond=False,
        z_pca_dims=0,
        prediction="eps",
        q_frame="world",
        frame_uncertainty=False,
    ),
    "door_classifiers": {},
    "collision": dict(obstacle_frame="world", frame_uncertainty=False),
    "regression": dict(q_frame="world", frame_uncertainty=False),
    "ebm": dict(
        hidden=512,
        n_negatives=128,
        q_frame="world",
        frame_uncertainty=False,
        uniform_negatives=0.5,
        batch_negatives=0.0,
        prior_negatives=0.0,
        local_sigmas=(0.3,),
        prior=False,
        dfo_iters=4,
    ),
    "outcome": dict(hidden=512, ensemble=1),
    "angle_estimator": dict(
        n_points=256,
        center_input=False,
        test_subsets=1,
        mirror_plane_x=None,
        calibration_knots=0,
        test_mirror=False,
    ),
}


def field_diffs(a: Any, b: Any) -> list[str]:
    return [
        f"{f.name}: {getattr(a, f.name)!r} != {getattr(b, f.name)!r}"
        for f in dataclasses.fields(a)
        if getattr(a, f.name) != getattr(b, f.name)
    ]


@pytest.fixture(scope="module")
def shipped() -> ModelBundle:
    return ModelBundle.from_pretrained(CHECKPOINT)


@needs_checkpoint
@pytest.mark.parametrize("name", sorted(COMPONENTS))
def test_defaults_are_the_shipped_config(shipped: ModelBundle, name: str) -> None:
    assert name in shipped.models, f"the committed checkpoint has no {name!r}"
    cls = COMPONENTS[name].config_class
    loaded = shipped.models[name].cfg  # type: ignore[attr-defined]
    diffs = field_diffs(cls(), loaded)
    assert not diffs, f"{cls.__name__}() differs from checkpoints/microwave/{name}: {diffs}"
    # and the file states every field, so no default (of any format) filled one in
    written = json.loads((CHECKPOINT / name / CONFIG_NAME).read_text())["config"]
    missing = {f.name for f in dataclasses.fields(cls)} - set(written)
    assert not missing, f"checkpoints/microwave/{name}/config.json lacks {sorted(missing)}"


@needs_checkpoint
def test_default_configs_are_the_shipped_config(shipped: ModelBundle) -> None:
    for name, cfg in default_configs(shipped.dims).items():
        diffs = field_diffs(cfg, shipped.models[name].cfg)  # type: ignore[attr-defined]
        assert not diffs, f"default_configs()[{name!r}] differs from the checkpoint: {diffs}"


@pytest.mark.parametrize("name", sorted(COMPONENTS))
def test_missing_fields_by_format(name: str) -> None:
    cls = COMPONENTS[name].config_class
    assert config_from_dict(cls, {}, config_format=CONFIG_FORMAT) == cls()
    old = config_from_dict(cls, {}, config_format=1)
    assert old == dataclasses.replace(cls(), **FORMAT1[name]), field_diffs(old, cls())
    # a field the file states wins over either format's default
    f = dataclasses.fields(cls)[0]
    assert getattr(config_from_dict(cls, {f.name: 7}, config_format=1), f.name) == 7


def test_unknown_config_format_is_refused() -> None:
    cls = COMPONENTS["decoder"].config_class
    for fmt in (0, CONFIG_FORMAT + 1):
        with pytest.raises(ValueError, match="config format"):
            config_from_dict(cls, {}, config_format=fmt)


def old_model(name: str) -> torch.nn.Module:
    """A component as the format-1 defaults built it, at a small d_z."""
    klass = COMPONENTS[name]
    cfg = dataclasses.replace(klass.config_class(), **FORMAT1[name], d_z=16)
    torch.manual_seed(0)
    return klass(cfg).eval()


@pytest.mark.parametrize("name", sorted(COMPONENTS))
def test_old_format_file_loads_the_same_model(tmp_path: Path, name: str) -> None:
    """A config.json written before config_format existed, without the fields whose defaults
    later changed, loads into the model it always described: same config, same weights
    (strictly: a different layout would not even load), same bundle-version digest."""
    m = old_model(name)
    m.save_pretrained(tmp_path)  # type: ignore[operator]
    path = tmp_path / CONFIG_NAME
    meta = json.loads(path.read_text())
    assert meta.pop("config_format") == CONFIG_FORMAT
    for k in FORMAT1[name]:
        del meta["config"][k]
    path.write_text(json.dumps(meta))
    loaded = COMPONENTS[name].from_pretrained(tmp_path)
    assert not field_diffs(loaded.cfg, m.cfg), field_diffs(loaded.cfg, m.cfg)  # type: ignore[attr-defined]
    want, got = m.state_dict(), loaded.state_dict()
    assert want.keys() == got.keys() and all(torch.equal(want[k], got[k]) for k in want)
    # the config digest (bundle version) reads the file as written
    assert loaded.saved_config == meta["config"]  # type: ignore[attr-defined]


def test_old_format_encoder_encodes_as_before(tmp_path: Path) -> None:
    """Beyond the layout, inference options (test_subsets, centring) keep their old meaning."""
    m = old_model("encoder")
    m.save_pretrained(tmp_path)  # type: ignore[operator]
    meta = json.loads((tmp_path / CONFIG_NAME).read_text())
    del meta["config_format"]
    meta["config"] = {k: v for k, v in meta["config"].items() if k not in FORMAT1["encoder"]}
    (tmp_path / CONFIG_NAME).write_text(json.dumps(meta))
    loaded = COMPONENTS["encoder"].from_pretrained(tmp_path)
    pts = torch.randn(2, 600, 3, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        assert torch.equal(loaded(pts), m(pts))


def test_saved_files_record_the_format(tmp_path: Path) -> None:
    m = old_model("decoder")
    m.save_pretrained(tmp_path)  # type: ignore[operator]
    assert json.loads((tmp_path / CONFIG_NAME).read_text())["config_format"] == CONFIG_FORMAT
