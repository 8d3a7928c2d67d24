"""`dimsam plan`: solve a TAMP problem with the Adaptive planner and print plan + statistics."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import typer

app = typer.Typer(
    help="Solve a TAMP problem (PDDLStream-style Adaptive).", invoke_without_command=True
)


def _jsonable(v: Any) -> Any:
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {k: _jsonable(x) for k, x in dataclasses.asdict(v).items()}
    if isinstance(v, tuple | list):
        return [_jsonable(x) for x in v]
    if isinstance(v, float | int | str | bool) or v is None:
        return v
    try:
        return float(v)
    except (TypeError, ValueError):
        return str(v)


@app.callback()
def plan(
    domain: str = typer.Option("2d", "--domain", help="2d, or microwave (implied by --task)."),
    task: str | None = typer.Option(
        None, "--task", help="Microwave task: close | stow-close | stow-close-b."
    ),
    sampling: str = typer.Option(
        "conditional", "--sampling", help="Microwave: conditional (c*) | rejection."
    ),
    service: str | None = typer.Option(
        None,
        "--service",
        help="Microwave: http://HOST:PORT or zenoh/tcp/HOST:PORT (default: a local service "
        "process, started and stopped here).",
    ),
    asset: str | None = typer.Option(None, "--asset", help="Microwave: any door URDF."),
    gif: str | None = typer.Option(None, "--gif", help="Microwave: GIF of the execution."),
    replans: int = typer.Option(
        2, "--replans", min=0, help="Microwave: look again and re-plan after executing, at most."
    ),
    problem: str = typer.Option("obstacle", "--problem", help="Named problem or path to a .json."),
    seed: int = typer.Option(0, "--seed", help="Seed for the samplers."),
    planner: str = typer.Option("pyperplan", "--planner", help="pyperplan | fast_downward"),
    max_time: float | None = typer.Option(
        None, "--max-time", help="Wall-clock limit in seconds (default 60; microwave 120)."
    ),
    ratio: float = typer.Option(1.0 / 15.0, "--search-sample-ratio", help="PDDLStream ratio."),
    weight: float = typer.Option(2.0, "--weight", help="Weighted A* weight."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of text."),
    png: str | None = typer.Option(None, "--png", help="Write a PNG of the plan here."),
    list_problems: bool = typer.Option(False, "--list", help="List named problems and exit."),
) -> None:
    """Plan, print the plan and stream/search statistics, optionally draw it. With --task,
    plan the microwave task against the sampler service and execute the plan in PyBullet."""
    if task is not None or domain.lower() == "microwave":
        if task is None:
            raise typer.BadParameter("the microwave domain needs --task", param_hint="--task")
        from experiments.tamp import TampConfig

        limit = TampConfig().max_time if max_time is None else max_time
        _plan_microwave(task, seed, sampling, service, asset, gif, limit, as_json, replans)
        return
    max_time = 60.0 if max_time is None else max_time
    if domain.lower() not in ("2d", "two_d"):
        raise typer.BadParameter(f"unknown domain {domain!r}; available: 2d, microwave")
    from planner_client.domains import two_d
    from planner_client.domains.two_d.check import simulate
    from planner_client.tamp import AdaptiveConfig, solve

    if list_problems:
        for name in two_d.problem_names():
            typer.echo(f"{name:12s} {two_d.load_world(name).description}")
        return
    world = two_d.load_world(problem)
    cfg = AdaptiveConfig(
        planner=planner, max_time=max_time, search_sample_ratio=ratio, weight=weight, seed=seed
    )
    sol = solve(two_d.make_problem(world), two_d.make_streams(world, seed=seed), cfg)
    values = sol.plan_values() if sol.plan is not None else []
    violations = simulate(world, values)[1] if sol.plan is not None else []
    png_path = None
    if png:
        from planner_client.domains.two_d.plot import plot_plan

        png_path = str(
            plot_plan(
                world, values, png, title=f"{world.name} (seed {seed}, {planner}): {sol.status}"
            )
        )
    report = {
        "problem": world.name,
        "status": sol.status,
        "cost": sol.cost,
        "plan": [[a, list(args)] for a, args in (sol.plan or [])],
        "plan_values": [[a, _jsonable(args)] for a, args in values],
        "geometric_violations": violations,
        "stats": sol.stats.to_dict(),
        "png": png_path,
    }
    if as_json:
        typer.echo(json.dumps(report, indent=2))
    else:
        typer.echo(f"{world.name}: {sol.status} (cost {sol.cost}) in {sol.stats.total_time:.2f}s")
        for a, args in sol.plan or []:
            typer.echo(f"  {a}({', '.join(args)})")
        st = sol.stats
        typer.echo(
            f"search {st.search_time:.2f}s x{st.search_iterations}, sample {st.sample_time:.3f}s, "
            f"skeletons {st.skeletons}, complexity {st.complexity_limit}"
        )
        for s, n in st.stream_calls.items():
            typer.echo(f"  {s:22s} calls {n:4d}  successes {st.stream_successes[s]:4d}")
        if png_path:
            typer.echo(f"wrote {png_path}")
    if sol.status != "solved":
        raise typer.Exit(code=0 if sol.status == "unsolvable" else 1)


def _plan_microwave(
    task: str,
    seed: int,
    sampling: str,
    service: str | None,
    asset: str | None,
    gif: str | None,
    max_time: float,
    as_json: bool,
    replans: int,
) -> None:
    from dimsam_cli.commands.tamp import (
        check_inputs,
        clear_errors,
        dump,
        plan_report,
        service_client,
    )
    from experiments.tamp import TampConfig, run_episode

    check_inputs(task, sampling, asset)
    cfg = TampConfig(task=task, seed=seed, sampling=sampling, max_time=max_time, asset=asset,
                     gif=gif, replans=replans)  # fmt: skip
    with service_client(service) as client, clear_errors():
        row = run_episode(client, cfg)
    dump(row, as_json, plan_report(row))
    if not row["planned"]:
        typer.echo(
            f"error: no plan within the {max_time:.0f} s limit ({row['plan']['status']})", err=True
        )
        raise typer.Exit(1)
    if not row.get("success", True):
        raise typer.Exit(3)  # planned, but the execution (and its re-plans) missed the goal
