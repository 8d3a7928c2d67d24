"""`dimsam demo`: the microwave TAMP demo (`dimsam demo samplers`: the learned samplers alone),
on the committed checkpoints."""

from __future__ import annotations

import json
from pathlib import Path

import typer

app = typer.Typer(help="Run the end-to-end demo (service + planner side + simulator).")


@app.callback(invoke_without_command=True)
def demo(
    ctx: typer.Context,
    # Close seed 2 plans in about 30 s and its plan closes the door (RESULTS.md); the Stow
    # tasks do not plan reliably yet
    task: str = typer.Option("close", help="close | stow-close | stow-close-b"),
    seed: int = typer.Option(2, min=0),
    sampling: str = typer.Option("conditional", help="conditional | rejection"),
    max_time: float = typer.Option(300.0, help="planning limit, s"),
    out: Path = typer.Option(Path("outputs/demo"), help="output folder"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Start the sampler service on loopback, plan a microwave task over Zenoh against a
    held-out microwave seen only as a partial point cloud, execute the plan with the full arm
    in PyBullet, write a GIF, and stop the service."""
    if ctx.invoked_subcommand is not None:
        return
    from dimsam_cli.commands.tamp import check_inputs, clear_errors, dump, plan_report
    from experiments.local_service import local_service
    from experiments.tamp import TampConfig, run_episode
    from planner_client.clients import ZenohSamplerClient

    check_inputs(task, sampling, None)
    out.mkdir(parents=True, exist_ok=True)
    gif = out / f"{task}_seed{seed}.gif"
    cfg = TampConfig(task=task, seed=seed, sampling=sampling, max_time=max_time, gif=str(gif))
    typer.echo("starting the sampler service (HTTP + Zenoh on loopback) ...", err=True)
    with local_service(log_path=out / "service.log") as svc, clear_errors():
        typer.echo(f"planning {task} seed {seed} over {svc.zenoh} ...", err=True)
        with ZenohSamplerClient(svc.zenoh.removeprefix("zenoh/"), timeout=600.0) as client:
            row = run_episode(client, cfg)
    typer.echo("sampler service stopped", err=True)
    dump(row, as_json, plan_report(row), out / "tamp.json")
    if not row["planned"]:
        raise typer.Exit(1)


@app.command("samplers")
def samplers(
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
