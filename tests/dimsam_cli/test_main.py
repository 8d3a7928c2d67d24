from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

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
