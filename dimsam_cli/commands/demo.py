"""`dimsam demo`: the furthest end-to-end job that exists, on the committed checkpoints."""

from __future__ import annotations

import json
from pathlib import Path

import typer

app = typer.Typer(help="Run the end-to-end demo (service + planner side + simulator).")


@app.callback(invoke_without_command=True)
def demo(
    episodes: int = typer.Option(4, min=1, max=100, help="held-out episodes"),
    seed: int = typer.Option(0, min=0),
    protocol: str = typer.Option(
        "headline",
        help="how pushes are drawn and chosen: headline (the tables' configuration), paper "
        "(one DDPM sample), two-view",
    ),
    out: Path = typer.Option(Path("outputs/demo"), help="output folder"),
    checkpoints: Path = typer.Option(None, help="checkpoint dir (default: committed ones)"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Serve the samplers in their own process, then close and move unseen microwave doors
    from partial point clouds with sampled pushes executed in PyBullet."""
    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    from experiments.demo import DemoConfig, run_demo

    cfg = DemoConfig(
        episodes=episodes,
        seed=seed,
        protocol=protocol,
        out=out,
        checkpoints=checkpoints,
    )
    console = Console(stderr=True)
    with Progress(console=console, transient=True) as bar:
        task = bar.add_task("starting sampler service", total=episodes)

        def tick(i: int, n: int) -> None:
            bar.update(task, completed=i, description=f"episode {i + 1}/{n}")

        result = run_demo(cfg, progress=tick)
        bar.update(task, completed=episodes)
    summary = result.summary()
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
        return
    table = Table(title="dimsam demo (held-out microwaves, sampled pushes executed in PyBullet)")
    for col in ("kind", "asset", "theta_1", "target", "theta_final", "ok", "sample ms"):
        table.add_column(col)
    for e in result.episodes:
        target = e.target if isinstance(e.target, str) else f"{e.target:.2f}"
        table.add_row(
            e.kind,
            e.asset_id,
            f"{e.initial_angle:.2f}",
            target,
            f"{e.final_angle:.2f}",
            "yes" if e.success else "no",
            f"{e.sample_ms:.0f}",
        )
    Console().print(table)
    g, b = summary["guided_success_rate"], summary["bidirectional_mean_abs_error_rad"]
    typer.echo(
        f"guided '{'fully_closed'}' success: {g:.0%}   bidirectional mean |error|: {b:.3f} rad"
    )
    typer.echo(f"transport check: {summary['transport_check']}")
    typer.echo(f"renders: {', '.join(summary['renders'])}   summary: {out / 'summary.json'}")
