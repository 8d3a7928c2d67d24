"""`dimsam serve`: the sampler service (FastAPI on uvicorn + Zenoh) in front of one engine.

Settings come from DIMSAM_* environment variables (services.config.ServiceSettings); the
options below override them. The bearer token is read from DIMSAM_API_TOKEN or --token-file,
never from the command line (it would show in the process list).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

app = typer.Typer(
    help="Serve the learned samplers over HTTP and Zenoh.", invoke_without_command=True
)


def _split(value: str | None) -> list[str] | None:
    return [s.strip() for s in value.split(",") if s.strip()] if value else None


@app.callback()
def serve(
    host: str = typer.Option(None, help="HTTP bind address (default: 127.0.0.1)"),
    port: int = typer.Option(None, "--port", help="HTTP port [8765], 0 = ephemeral"),
    no_http: bool = typer.Option(False, "--no-http", help="Zenoh only"),
    zenoh_listen: str = typer.Option(None, help="comma-separated zenoh endpoints to listen on"),
    zenoh_connect: str = typer.Option(None, help="comma-separated endpoints (e.g. a router)"),
    zenoh_mode: str = typer.Option(None, help="peer | client"),
    zenoh_config: Path = typer.Option(None, help="zenoh json5 config file"),
    no_zenoh: bool = typer.Option(False, "--no-zenoh", help="HTTP only"),
    replica_id: str = typer.Option(None, help="liveliness id (default: host-pid-random)"),
    checkpoints: Path = typer.Option(
        None, help="bundle dir or folder of them (default: checkpoints/)"
    ),
    device: str = typer.Option(None, help="auto | cpu | cuda"),
    random_init: bool = typer.Option(False, "--random-init", help="untrained bundle (dev/tests)"),
    d_z: int = typer.Option(None, "--d-z", help="latent size of a --random-init bundle"),
    size: str = typer.Option(None, help="--random-init network size: small | default"),
    max_batch: int = typer.Option(None, help="rows per forward pass (default: 64)"),
    max_delay_ms: float = typer.Option(None, help="batch fill wait (default: 5)"),
    no_batching: bool = typer.Option(False, "--no-batching", help="one request per forward"),
    max_queue: int = typer.Option(None, help="queued requests before 503 (default: 256)"),
    timeout_s: float = typer.Option(
        None, "--timeout", help="server-side request timeout (default: 120)"
    ),
    threads: int = typer.Option(None, help="torch intra-op threads"),
    backend: str = typer.Option(None, help="network backend: fast (default) | reference"),
    token_file: Path = typer.Option(None, help="file holding the bearer token"),
    log_level: str = typer.Option(None, help="debug | info | warning"),
) -> None:
    """Start the sampler service; /readyz turns 200 once models are loaded and warm."""
    from pydantic import ValidationError

    from services.config import ServiceSettings
    from services.engine.loading import CheckpointNotFound, find_bundle_dirs
    from shared_schemas import ModelDims

    overrides: dict[str, Any] = {
        "host": host,
        "http_port": port,
        "zenoh_listen": _split(zenoh_listen),
        "zenoh_connect": _split(zenoh_connect),
        "zenoh_mode": zenoh_mode,
        "zenoh_config": zenoh_config,
        "replica_id": replica_id,
        "checkpoints": checkpoints,
        "device": device,
        "max_batch": max_batch,
        "max_delay_ms": max_delay_ms,
        "max_queue": max_queue,
        "request_timeout_s": timeout_s,
        "torch_threads": threads,
        "backend": backend,
        "log_level": log_level,
        "random_size": size,
    }
    if no_http:
        overrides["http_enabled"] = False
    if no_zenoh:
        overrides["zenoh_enabled"] = False
    if no_batching:
        overrides["batching"] = False
    if random_init:
        overrides["random_init"] = True
    if d_z is not None:
        overrides["random_dims"] = ModelDims(d_z=d_z)
    if token_file is not None:
        overrides["api_token"] = token_file.read_text().strip()
    try:
        settings = ServiceSettings.from_env(**overrides)
    except ValidationError as exc:
        raise typer.BadParameter(str(exc)) from exc
    if not settings.random_init:
        try:
            find_bundle_dirs(settings.checkpoints)
        except CheckpointNotFound as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from exc
    if settings.host not in ("127.0.0.1", "localhost", "::1") and settings.token is None:
        typer.echo("warning: binding beyond loopback without DIMSAM_API_TOKEN", err=True)

    from services.server import run

    run(settings)
