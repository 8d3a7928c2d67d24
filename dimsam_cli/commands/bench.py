"""`dimsam bench ...`: benchmarks. `dimsam bench sampler` measures the sampler service,
`dimsam bench motion` the planner's IK and motion planning, `dimsam bench arm-push` the Panda
executing pushes, `dimsam bench cluster` replicas and planners over Zenoh with a failover."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import typer

app = typer.Typer(
    help="Benchmarks (sampler service; others register their own).", no_args_is_help=True
)


def _show(report: dict, out: Path | None, as_json: bool, text: Callable[[dict], str]) -> None:
    """Write `report` to `out` as JSON (when given) and print it: JSON, or `text(report)`."""
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=2))
    typer.echo(json.dumps(report, indent=2) if as_json else text(report))


@app.command("sampler")
def sampler(
    steps: int = typer.Option(10, help="denoising steps per request (DDIM)"),
    duration: float = typer.Option(3.0, help="seconds per load point"),
    concurrency: str = typer.Option("1,4,16,64", help="comma-separated client counts"),
    transports: str = typer.Option("http,zenoh", help="http,zenoh"),
    modes: str = typer.Option("on,off", help="batching on,off"),
    checkpoints: Path = typer.Option(None, help="bundle dir (default: checkpoints/ if present)"),
    random_init: bool = typer.Option(
        False, "--random-init", help="untrained training-size bundle instead of checkpoints"
    ),
    max_batch: int = typer.Option(64, help="server max_batch"),
    max_delay_ms: float = typer.Option(10.0, help="server max_delay_ms"),
    overhead_reps: int = typer.Option(10, help="repetitions of the 32-sample request"),
    threads: int = typer.Option(
        1, help="server torch threads (1: steady on shared CPUs; 0 = torch default)"
    ),
    components: bool = typer.Option(
        True,
        help="per-component figures (encoder, denoising step, outcome, collision, request)"
        " at batch 1 and 32, reference vs fast backend, in process",
    ),
    component_reps: int = typer.Option(10, help="repetitions per component figure"),
    service: bool = typer.Option(True, help="the service load points and transport overhead"),
    device: str = typer.Option("cpu", help="device of the component figures: cpu | cuda"),
    as_json: bool = typer.Option(False, "--json", help="print the JSON report only"),
    out: Path = typer.Option(None, help="also write the JSON report here"),
) -> None:
    """Per-component model figures (reference vs fast backend), then the service's
    latency/throughput at several concurrencies, HTTP vs Zenoh, batching on vs off."""
    from experiments.bench_sampler import BenchConfig, format_report, run_bench

    cfg = BenchConfig(
        steps=steps,
        duration_s=duration,
        concurrency=[int(c) for c in concurrency.split(",") if c.strip()],
        transports=[t.strip() for t in transports.split(",") if t.strip()],
        batching=[m.strip() == "on" for m in modes.split(",") if m.strip()],
        checkpoints=str(checkpoints) if checkpoints else None,
        random_init=random_init,
        max_batch=max_batch,
        max_delay_ms=max_delay_ms,
        overhead_reps=overhead_reps,
        threads=threads or None,
        components=components,
        component_reps=component_reps,
        service=service,
        device=device,
    )
    report = run_bench(cfg, progress=not as_json)
    _show(report, out, as_json, format_report)
    if not report["verdict"]["zero_errors"]:
        raise typer.Exit(1)


@app.command("motion")
def motion(
    queries: int = typer.Option(20, help="planning queries per kind"),
    ik: int = typer.Option(200, help="IK targets per kind"),
    seed: int = typer.Option(0),
    time_limit: float = typer.Option(2.0, help="planning time limit per query (s)"),
) -> None:
    """IK and OMPL motion planning for the Panda on its rail around a box (planner side)."""
    from planner_client.motion.bench import main

    main(
        ["--queries", str(queries), "--ik", str(ik), "--seed", str(seed)]
        + ["--time-limit", str(time_limit)]
    )


@app.command("arm-push")
def arm_push(
    episodes: int = typer.Option(50, help="held-out episodes"),
    seed: int = typer.Option(0, help="episode seed (the orientation rule was chosen on 1)"),
    orientation: str = typer.Option("auto", help="auto, push, side+, side-, down"),
) -> None:
    """Scripted pushes executed by the floating tool and by the Panda (IK chain, RRTConnect
    approach, physics), side by side."""
    from experiments.arm_push import main

    main(["--episodes", str(episodes), "--seed", str(seed), "--orientation", orientation])


@app.command("cluster")
def cluster(
    replicas: str = typer.Option("1,2,4", help="comma-separated replica counts"),
    planners: str = typer.Option("1,4,16", help="comma-separated planner (client) counts"),
    duration: float = typer.Option(3.0, help="seconds per load point"),
    steps: int = typer.Option(10, help="denoising steps per request (DDIM)"),
    checkpoints: Path = typer.Option(None, help="bundle dir (default: checkpoints/)"),
    random_init: bool = typer.Option(False, "--random-init", help="untrained bundle"),
    d_z: int = typer.Option(None, "--d-z", help="latent size of a --random-init bundle"),
    threads: int = typer.Option(1, help="torch threads per replica"),
    failover: bool = typer.Option(
        True, help="SIGKILL one of 2 replicas under load (needs 2 and 1 in --replicas)"
    ),
    failover_planners: int = typer.Option(8, help="planners during the failover point"),
    failover_requests: int = typer.Option(300, help="calls in the failover point"),
    as_json: bool = typer.Option(False, "--json", help="print the JSON report only"),
    out: Path = typer.Option(None, help="also write the JSON report here"),
) -> None:
    """Zenoh throughput, p50/p99 and scaling efficiency for each (replicas, planners) pair on
    one local cluster (router + replica processes), plus the failover figures (calls lost,
    extra latency) with one replica of two killed under load."""
    from experiments.bench_cluster import ClusterBenchConfig, format_report, run_bench

    cfg = ClusterBenchConfig(
        replicas=tuple(int(r) for r in replicas.split(",") if r.strip()),
        planners=tuple(int(p) for p in planners.split(",") if p.strip()),
        duration_s=duration,
        steps=steps,
        checkpoints=str(checkpoints) if checkpoints else None,
        random_init=random_init,
        d_z=d_z,
        threads=threads,
        failover=failover,
        failover_planners=failover_planners,
        failover_requests=failover_requests,
    )
    report = run_bench(cfg, progress=not as_json)
    _show(report, out, as_json, format_report)
    lost = report["verdict"]["failover_lost"]
    if not report["verdict"]["zero_errors"] or lost:
        raise typer.Exit(1)
