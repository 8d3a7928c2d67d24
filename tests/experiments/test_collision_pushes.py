"""experiments/collision_pushes.py: the cfree-push check against each task's box, the task's
design as the truth."""

from __future__ import annotations

import pytest
import torch
from typer.testing import CliRunner

pytest.importorskip("pybullet")

from dimsam_cli.main import app  # noqa: E402
from experiments.collision_pushes import (  # noqa: E402
    RULES,
    CollisionPushesConfig,
    format_table,
    parse_seeds,
    run,
)
from services.inprocess import InProcessSamplerClient  # noqa: E402


def test_pushes_are_scored_by_both_rules_against_the_design_truth() -> None:
    torch.set_num_threads(1)
    client = InProcessSamplerClient.from_pretrained()
    cases = (("close", "fully_closed"), ("stow-close", "fully_closed"))
    cfg = CollisionPushesConfig(cases=cases, seeds=(0,), candidates=2)
    try:
        res = run(client, cfg, progress=False)
    finally:
        client.close()
    assert [(c["task"], c["goal"]) for c in res["cases"]] == list(cases)
    assert [c["truth"] for c in res["cases"]] == ["hit", "clear"]
    for c in res["cases"]:
        (row,) = c["seeds"]
        assert row["seed"] == 0
        assert 0 <= c["pushes"] <= 2 and c["pushes"] == len(row["push"]) == len(row["p_goal"])
        assert all(p is None or p >= 0.5 for p in row["p_goal"])
        for k in RULES:
            assert len(row[k]) == c["pushes"]
            assert 0 <= c["flagged"][k] == sum(row[k]) <= c["pushes"]
            r = c["rate"][k]
            assert (r is None) == (c["pushes"] == 0)
            assert r is None or 0.0 <= r <= 1.0
    table = format_table(res)
    assert "| close | fully_closed | hit | catch |" in table
    assert "| stow-close | fully_closed | clear | false alarm |" in table


def test_seeds_take_ranges_and_lists() -> None:
    assert parse_seeds("0-3") == (0, 1, 2, 3)
    assert parse_seeds("0,2, 5") == (0, 2, 5)
    assert parse_seeds("0-1,7") == (0, 1, 7)
    with pytest.raises(ValueError, match="seeds"):
        parse_seeds("3-1")
    with pytest.raises(ValueError, match="seeds"):
        parse_seeds("a")


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"cases": (("open", "fully_closed"),)}, "unknown task"),
        ({"cases": (("close", "half_open"),)}, "goal"),
        ({"cases": (("close", "fully_open"),)}, "says nothing"),
        ({"cases": ()}, "cases"),
        ({"candidates": 0}, "candidates"),
        ({"seeds": ()}, "seeds"),
    ],
)
def test_a_bad_config_is_refused_naming_its_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        CollisionPushesConfig(**kwargs)


def test_the_command_refuses_an_unknown_task_naming_the_option() -> None:
    r = CliRunner().invoke(app, ["eval", "collision-pushes", "--task", "open"])
    assert r.exit_code != 0
    assert "--task" in r.output and "unknown task" in r.output
    r = CliRunner().invoke(app, ["eval", "collision-pushes", "--seeds", "x"])
    assert r.exit_code != 0 and "--seeds" in r.output
