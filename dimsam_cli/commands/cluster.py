"""`dimsam cluster up`: a local sampler cluster on loopback (services.cluster.LocalCluster).

A router session in this process (zenohd is not needed) and N `dimsam serve` replicas in
client mode connected to it, each with its own replica id and no HTTP (or its own port with
--http). It prints the endpoints, waits until every replica is ready, and stops them all on
Ctrl-C / SIGTERM. Planners connect to the printed endpoint:
``ZenohSamplerClient("tcp/127.0.0.1:PORT")`` or ``--service zenoh/tcp/127.0.0.1:PORT``.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path
from types import FrameType

import typer

app = typer.Typer(help="A local sampler cluster: a Zenoh router and N replicas.")


@app.callback()
def _group() -> None:
    """Local clusters on loopback (router + replicas)."""


@app.command("up")
def up(
    replicas: int = typer.Option(2, min=1, help="sampler replicas (processes)"),
    router: bool = typer.Option(
        True, "--router/--no-router", help="start a router session here (else: --connect)"
    ),
    connect: str = typer.Option(None, help="an existing router, e.g. tcp/10.0.0.5:7447"),
    router_port: int = typer.Option(0, help="router port on 127.0.0.1 (0: a free one)"),
    http: bool = typer.Option(False, "--http", help="each replica also serves HTTP (free ports)"),
    checkpoints: Path = typer.Option(None, help="bundle dir (default: checkpoints/)"),
    random_init: bool = typer.Option(False, "--random-init", help="untrained bundle (dev/tests)"),
    d_z: int = typer.Option(None, "--d-z", help="latent size of a --random-init bundle"),
    device: str = typer.Option(None, help="auto | cpu | cuda (every replica)"),
    threads: int = typer.Option(1, help="torch threads per replica"),
    log_dir: Path = typer.Option(None, help="replica logs (default: a temporary folder)"),
    startup_timeout: float = typer.Option(180.0, help="seconds to wait for every replica"),
    as_json: bool = typer.Option(False, "--json", help="print the endpoints as one JSON line"),
) -> None:
    """Start a router and N replicas; print the endpoints once all are ready.

    Runs until Ctrl-C / SIGTERM, then stops every replica (SIGTERM, SIGKILL after 15 s) and
    the router."""
    from services.cluster import ClusterConfig, LocalCluster

    serve_args: list[str] = []
    if checkpoints is not None:
        serve_args += ["--checkpoints", str(checkpoints)]
    if random_init:
        serve_args.append("--random-init")
    if d_z is not None:
        serve_args += ["--d-z", str(d_z)]
    if device is not None:
        serve_args += ["--device", device]
    try:
        config = ClusterConfig(
            replicas=replicas,
            router=router,
            connect=connect,
            router_port=router_port,
            http=http,
            threads=threads,
            serve_args=tuple(serve_args),
            log_dir=log_dir,
            startup_timeout_s=startup_timeout,
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc

    stop, started = threading.Event(), threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()
        # while still starting, leave the wait at once (the finally below cleans up)
        if not started.is_set():
            raise KeyboardInterrupt

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    cluster = LocalCluster(config)
    info = cluster.describe()
    if not as_json:
        where = f"router {cluster.endpoint}" if router else f"joining {cluster.endpoint}"
        typer.echo(f"starting {replicas} replica(s), {where}; logs in {cluster.log_dir}")
    try:
        t0 = time.monotonic()
        cluster.start()
        started.set()
        info = cluster.describe()
        info["ready_s"] = round(time.monotonic() - t0, 1)
        if as_json:
            typer.echo(json.dumps(info))
        else:
            for rep in info["replicas"]:
                http_part = f", HTTP {rep['http']}" if rep["http"] else ""
                typer.echo(f"  {rep['id']}: pid {rep['pid']}{http_part}")
            typer.echo(
                f"ready in {info['ready_s']} s; planners: "
                f"ZenohSamplerClient({cluster.endpoint!r}) or --service zenoh/{cluster.endpoint}"
            )
            typer.echo("Ctrl-C stops the cluster")
        reported: set[str] = set()
        while not stop.wait(1.0):
            for rep in cluster.replicas:  # say so once when a replica dies on its own
                if not rep.alive and rep.replica_id not in reported:
                    reported.add(rep.replica_id)
                    code = rep.proc.returncode if rep.proc is not None else None
                    typer.echo(
                        f"warning: replica {rep.replica_id} exited ({code}); see {rep.log_path}",
                        err=True,
                    )
    except KeyboardInterrupt:
        pass
    except RuntimeError as exc:  # a replica that died or never got ready while starting
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from exc
    finally:
        cluster.stop()
        if not as_json:
            typer.echo("cluster stopped")
