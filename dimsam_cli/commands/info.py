"""`dimsam info`: what this install provides (versions, contract dimensions, extras)."""

from __future__ import annotations

import importlib.metadata as md
import importlib.util
import json

import typer

app = typer.Typer(
    help="Show versions, contract defaults and installed extras.", invoke_without_command=True
)

_OPTIONAL = ["torch", "fastapi", "uvicorn", "zenoh", "safetensors", "pybullet", "ompl", "pyperplan"]


@app.callback()
def info(as_json: bool = typer.Option(False, "--json", help="Print JSON instead of text.")) -> None:
    """Print package version, wire-contract version and which optional backends import."""
    from shared_schemas import CONTRACT_VERSION, ModelDims

    found = {name: importlib.util.find_spec(name) is not None for name in _OPTIONAL}
    report = {
        "dimsam": md.version("dimsam"),
        "contract_version": CONTRACT_VERSION,
        "default_dims": ModelDims().model_dump(),
        "backends": found,
    }
    if as_json:
        typer.echo(json.dumps(report, indent=2))
        return
    typer.echo(f"dimsam {report['dimsam']}  (wire contract {CONTRACT_VERSION})")
    dims = report["default_dims"]
    typer.echo(f"default dims: d_z={dims['d_z']} T={dims['horizon']} d_q={dims['d_q']}")
    for name, ok in found.items():
        typer.echo(f"  {name:12s} {'yes' if ok else 'no'}")
