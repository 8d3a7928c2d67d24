"""The microwave TAMP commands' shared parts: `dimsam plan --task ...` and `dimsam eval tamp`.

Both plan against a sampler service: the one given with --service, else one started for the
run on loopback (its own process) and stopped after.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import typer

# the commands share eval's error handler
from dimsam_cli.commands.eval import clear_errors  # noqa: F401

TASK_HELP = "close | stow-close | stow-close-b"
SAMPLING_HELP = "conditional (classifier-guided pushes, the c* rows) | rejection (forward + test)"


def check_inputs(task: str, sampling: str, asset: str | None) -> None:
    from sim.tasks import TASKS

    if task not in TASKS:
        raise typer.BadParameter(f"unknown task {task!r}; expected one of {list(TASKS)}",
                                 param_hint="--task")  # fmt: skip
    if sampling not in ("conditional", "rejection"):
        raise typer.BadParameter(
            f"expected conditional or rejection, got {sampling!r}", param_hint="--sampling"
        )
    if asset is not None:
        p = Path(asset)
        if not p.is_file() or p.suffix.lower() != ".urdf":
            raise typer.BadParameter(f"no URDF file at {asset!r}", param_hint="--asset")


@contextmanager
def service_client(service: str | None) -> Iterator[Any]:
    """A client of `service`, or of a local service process started (and stopped) here."""
    from dimsam_cli.commands.eval import connect

    if service is not None:
        client = connect(service, None, 1)
        try:
            yield client
        finally:
            close = getattr(client, "close", None)
            if close is not None:
                close()
        return
    from experiments.local_service import local_service
    from planner_client.clients import HttpSamplerClient

    typer.echo("starting a local sampler service (no --service given) ...", err=True)
    try:
        with local_service() as svc:
            client = HttpSamplerClient(svc.http, timeout=600.0)
            try:
                yield client
            finally:
                client.close()
    except RuntimeError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(1) from e


def plan_report(row: dict[str, Any]) -> str:
    """The text `dimsam plan --task` prints."""
    p = row["plan"]
    st = p["stats"]
    lines = [
        f"{row['task']} seed {row['seed']} ({row['sampling']} sampling), asset {row['asset']}, "
        f"door {row['initial_angle']:.2f} rad: {p['status']} in {p['planning_time_s']:.1f} s",
    ]
    lines += [f"  {i + 1}. {a}" for i, a in enumerate(p["actions"])]
    lines.append(
        f"search {st['search_time']:.1f} s x{st['search_iterations']}, sampling "
        f"{st['sample_time']:.1f} s, skeletons {st['skeletons']}, stream calls "
        f"{sum(st['stream_calls'].values())}"
    )
    sm = p["sampler"]
    ops = ", ".join(f"{k} {v['requests']} ({v['seconds']:.1f} s)"
                    for k, v in sm["by_operation"].items())  # fmt: skip
    lines.append(f"sampler requests {sm['requests']} ({sm['seconds']:.1f} s): {ops}")
    ex = row.get("execution")
    if ex is not None:
        j = ex["judgement"]
        lines.append(
            f"execution: {'SUCCESS' if j['success'] else 'FAILURE'} (door {j['door_angle']:.3f}"
            f" rad, stowed {j['stowed']}, off the table {j['off_table']}, grasp failures "
            f"{ex['grasp_failures']})"
        )
    loop = row.get("closed_loop")
    if loop is not None:
        for a in loop["looks"]:
            q = a["plan"]
            seen = (
                "the goal holds"
                if q["status"] == "solved" and not q["actions"]
                else (f"{q['status']} in {q['planning_time_s']:.1f} s: " + "; ".join(q["actions"]))
            )
            lines.append(f"look {a['look']}: {seen}")
            if "execution" in a:
                j = a["execution"]["judgement"]
                lines.append(f"  executed: door {j['door_angle']:.3f} rad")
        j = loop["judgement"]
        lines.append(
            f"after {loop['replans']} re-plans: {'SUCCESS' if loop['success'] else 'FAILURE'} "
            f"(door {j['door_angle']:.3f} rad, stowed {j['stowed']})"
        )
    if ex is not None and ex.get("gif"):
        lines.append(f"wrote {ex['gif']}")
    return "\n".join(lines)


def dump(obj: Any, as_json: bool, text: str, out: Path | None = None) -> None:
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(obj, indent=2, default=str))
    typer.echo(json.dumps(obj, indent=2, default=str) if as_json else text)
