from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import BaseModel
from typer.testing import CliRunner

from dimsam_cli.main import app
from planner_client.samplers import (
    HEADLINE,
    PAPER,
    PROTOCOLS,
    TWO_VIEW,
    BidirectionalProtocol,
    GuidedProtocol,
    overridden,
)

runner = CliRunner()
GOALS = ("fully_closed", "fully_open", "half_closed", "half_open")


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


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> tuple[Path, Path]:
    """The CLI chain `make models` runs (train all -> angle -> rollouts -> outcome), tiny:
    (the checkpoint, a scratch folder)."""
    pytest.importorskip("pybullet")
    tmp_path = tmp_path_factory.mktemp("chain")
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
    return ck, tmp_path


@pytest.mark.slow
def test_models_pipeline_glue(chain: tuple[Path, Path]) -> None:
    """What the chain made serves the ranking audit, which refuses a single candidate and an
    unknown goal by name."""
    ck, tmp_path = chain
    manifest = json.loads((ck / "manifest.json").read_text())
    assert {"outcome", "angle_estimator"} <= set(manifest["models"])
    assert manifest["metrics"]["components"]["outcome"]["heldout_assets"]["n"] == 2 * 8
    audit = ["eval", "ranking", "--checkpoint", str(ck), "--episodes", "2", "--threads", "1"]
    r = runner.invoke(
        app,
        [*audit, "--candidates", "2", "--plot", str(tmp_path / "r.png"), "--save",
         str(tmp_path / "a.npz"), "--json"],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    res = json.loads(r.output[r.output.index("{") :])
    assert res["candidates"] == 2 and "best_in_hindsight" in res["errors"]
    # `dimsam train` records the scene's mirror plane, so the audit reads through it
    assert res["mirror"] is True and res["protocol"] == "headline"
    r = runner.invoke(app, ["eval", "ranking", "--checkpoint", str(ck), "--candidates", "1"])
    assert r.exit_code == 2 and "candidates" in r.output
    r = runner.invoke(app, [*audit, "--goal", "fully_closed", "--candidates", "2", "--json"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.output[r.output.index("[\n") :])
    assert res[0]["goal"] == "fully_closed" and "best_in_hindsight" in res[0]["success"]
    r = runner.invoke(app, ["eval", "ranking", "--checkpoint", str(ck), "--goal", "ajar"])
    assert r.exit_code == 2 and "ajar" in r.output


@pytest.mark.slow
def test_rescoring_the_chains_audits(chain: tuple[Path, Path]) -> None:
    """Rescoring refuses a mirrored audit, naming --no-mirror; an unmirrored one rescores
    to its own pick in the joint frame; a missing file is refused by name."""
    ck, tmp_path = chain
    audit = ["eval", "ranking", "--checkpoint", str(ck), "--episodes", "2", "--threads", "1",
             "--candidates", "2", "--steps", "2", "--plot", str(tmp_path / "r.png")]  # fmt: skip
    r = runner.invoke(app, [*audit, "--save", str(tmp_path / "m.npz")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["eval", "rescore", str(tmp_path / "m.npz"), "--checkpoint", str(ck)])
    assert r.exit_code != 0 and "--no-mirror" in r.output
    r = runner.invoke(app, [*audit, "--save", str(tmp_path / "a.npz"), "--no-mirror", "--json"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.output[r.output.index("{") :])
    assert res["mirror"] is False
    r = runner.invoke(
        app, ["eval", "rescore", str(tmp_path / "a.npz"), "--checkpoint", str(ck), "--json"]
    )
    assert r.exit_code == 0, r.output
    rs = json.loads(r.output[r.output.index("{") :])
    assert rs["pick_error"]["joint"] == pytest.approx(res["errors"]["picked_by_outcome"]["mean"])
    r = runner.invoke(app, ["eval", "rescore", str(tmp_path / "nope.npz"), "--checkpoint", str(ck)])
    assert r.exit_code != 0 and "nope.npz" in r.output
    r = runner.invoke(app, ["eval", "ranking", "--checkpoint", str(ck), "--views", "3"])
    assert r.exit_code == 2 and "--views" in _flat(r.output)


def _flat(output: str) -> str:
    """The CLI's output without its error box: one space between words."""
    return " ".join(re.sub("[\u2500-\u257f]", " ", output).split())


def _capture(monkeypatch, connect_to: bool = True) -> dict[str, list]:
    """The eval commands' configs, captured instead of run: `connect` returns a stand-in
    client (unless not `connect_to`) and the harnesses record their configs."""
    pytest.importorskip("pybullet")
    from dimsam_cli.commands import eval as ev
    from experiments import ranking, table1_bidirectional, table2_guided

    seen: dict[str, list] = {"connect": [], "t1": [], "t2": [], "audit": []}
    client = object()

    def connect(service, checkpoint, threads):
        seen["connect"].append((service, checkpoint, threads))
        return client

    def record(key: str):
        def run(c, cfg):
            assert c is client
            seen[key].append(cfg)
            return {}

        return run

    if connect_to:
        monkeypatch.setattr(ev, "connect", connect)
    monkeypatch.setattr(table1_bidirectional, "run", record("t1"))
    monkeypatch.setattr(table2_guided, "run", record("t2"))
    monkeypatch.setattr(ranking, "run", record("audit"))
    monkeypatch.setattr(ranking, "run_guided", record("audit"))
    for m in (table1_bidirectional, table2_guided, ranking):
        monkeypatch.setattr(m, "format_table", lambda res: "table")
    return seen


def _table(table: str, *args: str):
    """`dimsam eval TABLE ARGS` (guided: for one goal)."""
    goal = ["--goal", "fully_open"] if table == "guided" else []
    return runner.invoke(app, ["eval", table, *goal, *args])


def _changed(a: BaseModel, b: BaseModel) -> dict[str, tuple]:
    """The fields in which b differs from a: {name: (a's, b's)}."""
    x, y = a.model_dump(), b.model_dump()
    return {k: (x[k], y[k]) for k in x if x[k] != y[k]}


def test_the_cli_without_options_runs_the_python_defaults(monkeypatch) -> None:
    from experiments.ranking import AuditConfig
    from experiments.table1_bidirectional import Table1Config
    from experiments.table2_guided import Table2Config

    seen = _capture(monkeypatch)
    r = runner.invoke(app, ["eval", "bidirectional"])
    assert r.exit_code == 0, r.output
    assert seen["connect"] == [(None, None, 2)]  # in process, the committed checkpoint
    (cfg,) = seen["t1"]
    assert cfg.protocol == HEADLINE and cfg.protocol.bidirectional == BidirectionalProtocol()
    assert cfg == Table1Config(plots=Path("outputs/eval"))
    r = runner.invoke(app, ["eval", "guided"])
    assert r.exit_code == 0, r.output
    assert sorted(c.goal for c in seen["t2"]) == sorted(GOALS)  # every goal
    for c in seen["t2"]:
        assert c.protocol == HEADLINE and c.protocol.guided == GuidedProtocol()
        assert c == Table2Config(goal=c.goal, plots=Path("outputs/eval"))
    r = runner.invoke(app, ["eval", "ranking"])
    assert r.exit_code == 0, r.output
    (cfg,) = seen["audit"]
    assert cfg == AuditConfig(plot=Path("outputs/eval/ranking.png"))
    assert cfg.protocol == HEADLINE


@pytest.mark.parametrize(
    "args, name",
    [([], "headline"), (["--paper"], "paper"), (["--protocol", "paper"], "paper"),
     (["--protocol", "two-view"], "two-view"), (["--protocol", "headline"], "headline")],
)  # fmt: skip
def test_protocol_options_select_the_named_protocols(monkeypatch, args, name: str) -> None:
    seen = _capture(monkeypatch)
    for table in ("bidirectional", "guided"):
        r = _table(table, *args)
        assert r.exit_code == 0, r.output
    ((t1,), (t2,)) = seen["t1"], seen["t2"]
    assert t1.protocol == t2.protocol == PROTOCOLS[name]
    assert {"paper": PAPER, "two-view": TWO_VIEW}.get(name, HEADLINE) == t1.protocol


@pytest.mark.parametrize(
    "table, args, changed",
    [
        ("bidirectional", ["--candidates", "4"], {"candidates": (32, 4)}),
        # a sampler given alone runs its own steps: DDPM the model's
        ("bidirectional", ["--sampler", "ddpm"],
         {"sampler": ("ddim", "ddpm"), "steps": (50, None)}),
        ("bidirectional", ["--views", "2"], {"views": (1, 2)}),
        ("bidirectional", ["--no-mirror", "--no-surface-check"],
         {"mirror": (True, False), "surface_check": (True, False)}),
        ("bidirectional", ["--select", "clearance", "--retries", "0", "--at-target-tol", "0.1",
                           "--outcome-scale", "2"],
         {"select": ("auto", "clearance"), "retries": (3, 0), "at_target_tol": (0.06, 0.1),
          "outcome_scale": (0.0, 2.0)}),
        ("guided", ["--candidates", "4"], {"candidates": (8, 4)}),
        ("guided", ["--steps", "20", "--scale", "5"], {"steps": (50, 20), "scale": (30.0, 5.0)}),
        # one outcome scale for every goal
        ("guided", ["--outcome-scale", "3"],
         {"opening_outcome_scale": (10.0, 3.0), "closing_outcome_scale": (0.0, 3.0)}),
        ("guided", ["--select", "classifier", "--surface-check", "--views", "2"],
         {"select": ("auto", "classifier"), "surface_check": (False, True), "views": (1, 2)}),
    ],
)  # fmt: skip
def test_an_override_changes_only_its_field(monkeypatch, table: str, args, changed) -> None:
    seen = _capture(monkeypatch)
    r = _table(table, *args)
    assert r.exit_code == 0, r.output
    (cfg,) = seen["t1" if table == "bidirectional" else "t2"]
    other = "guided" if table == "bidirectional" else "bidirectional"
    assert _changed(getattr(HEADLINE, table), getattr(cfg.protocol, table)) == changed
    assert getattr(cfg.protocol, other) == getattr(HEADLINE, other)
    assert cfg.protocol.name == "headline"


def test_overrides_apply_to_the_named_protocol(monkeypatch) -> None:
    seen = _capture(monkeypatch)
    r = _table("guided", "--paper", "--candidates", "4")
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["eval", "bidirectional", "--paper", "--sampler", "ddim"])
    assert r.exit_code == 0, r.output
    ((t2,), (t1,)) = seen["t2"], seen["t1"]
    assert _changed(PAPER.guided, t2.protocol.guided) == {"candidates": (1, 4)}
    # DDIM given without steps: its 50, not the paper's DDPM steps
    assert _changed(PAPER.bidirectional, t1.protocol.bidirectional) == {
        "sampler": ("ddpm", "ddim"), "steps": (None, 50),
    }  # fmt: skip
    r = runner.invoke(app, ["eval", "ranking", "--protocol", "two-view", "--candidates", "4"])
    assert r.exit_code == 0, r.output
    (audit,) = seen["audit"]
    assert _changed(TWO_VIEW.bidirectional, audit.protocol.bidirectional) == {"candidates": (32, 4)}
    assert _changed(TWO_VIEW.guided, audit.protocol.guided) == {"candidates": (8, 4)}


@pytest.mark.parametrize("table", ["bidirectional", "guided", "ranking"])
def test_a_bad_protocol_or_view_count_is_a_bad_parameter(monkeypatch, table: str) -> None:
    seen = _capture(monkeypatch)
    r = runner.invoke(app, ["eval", table, "--protocol", "three-view"])
    out = _flat(r.output)
    assert r.exit_code == 2 and "Invalid value for --protocol" in out and "'three-view'" in out
    assert "['headline', 'paper', 'two-view']" in out  # the known ones
    if table != "ranking":
        r = runner.invoke(app, ["eval", table, "--views", "3"])
        assert r.exit_code == 2 and "Invalid value for --views" in _flat(r.output)
        r = runner.invoke(app, ["eval", table, "--candidates", "0"])
        assert r.exit_code == 2 and "Invalid value for --candidates" in _flat(r.output)
    assert seen["connect"] == seen["t1"] == seen["t2"] == seen["audit"] == []  # before any work


@pytest.mark.parametrize("table", ["bidirectional", "guided", "ranking"])
def test_an_unknown_service_address_is_a_bad_parameter(monkeypatch, table: str) -> None:
    seen = _capture(monkeypatch, connect_to=False)
    r = runner.invoke(app, ["eval", table, "--service", "ftp://host:1"])
    out = _flat(r.output)
    assert r.exit_code == 2 and "Invalid value for --service" in out and "ftp://host:1" in out
    assert seen["t1"] == seen["t2"] == seen["audit"] == []


def test_a_bad_guided_outcome_scale_names_its_option(monkeypatch) -> None:
    _capture(monkeypatch)
    r = runner.invoke(app, ["eval", "guided", "--outcome-scale", "-1"])
    assert r.exit_code == 2 and "Invalid value for --outcome-scale" in _flat(r.output)


def test_ranking_takes_the_tables_overrides(monkeypatch) -> None:
    seen = _capture(monkeypatch)
    r = runner.invoke(app, ["eval", "ranking", "--steps", "2", "--no-mirror", "--views", "2"])
    assert r.exit_code == 0, r.output
    (audit,) = seen["audit"]
    assert _changed(HEADLINE.bidirectional, audit.protocol.bidirectional) == {
        "steps": (50, 2), "mirror": (True, False), "views": (1, 2),
    }  # fmt: skip


def test_guided_headline_guides_only_opening_goals_by_the_outcome_model() -> None:
    g = HEADLINE.guided
    assert g.outcome_scale("fully_open") == g.outcome_scale("half_open") == 10.0
    assert g.outcome_scale("fully_closed") == g.outcome_scale("half_closed") == 0.0
    # the paper's protocol, and explicit values for every goal
    assert all(PAPER.guided.outcome_scale(goal) == 0.0 for goal in GOALS)
    three = overridden(g, opening_outcome_scale=3.0, closing_outcome_scale=3.0)
    assert all(three.outcome_scale(goal) == 3.0 for goal in GOALS)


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


@pytest.mark.parametrize("transport", ["http", "zenoh"])
def test_an_unreachable_service_is_a_clear_error(monkeypatch, transport: str) -> None:
    from dimsam_cli.commands import eval as ev
    from services.server import free_port

    monkeypatch.setattr(ev, "READY_TIMEOUT_S", 0.5)
    port = free_port()
    url = f"http://127.0.0.1:{port}" if transport == "http" else f"zenoh/tcp/127.0.0.1:{port}"
    r = runner.invoke(app, ["eval", "guided", "--service", url, "--episodes", "1"])
    out = _flat(r.output)
    assert r.exit_code == 2 and "Invalid value for --service" in out and "cannot use" in out
    r = runner.invoke(app, ["eval", "guided", "--service", url, "--checkpoint", "x"])
    assert r.exit_code == 2 and "Invalid value for --checkpoint" in _flat(r.output)
