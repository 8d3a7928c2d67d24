"""Typed settings of the sampler service.

Every field can be set by an environment variable ``DIMSAM_<FIELD>`` (upper case), e.g.
``DIMSAM_HTTP_PORT=8765``, ``DIMSAM_API_TOKEN=...``, ``DIMSAM_MAX_BATCH=64``,
``DIMSAM_MAX_DELAY_MS=5``, ``DIMSAM_CHECKPOINTS=checkpoints/microwave``. List fields take
comma-separated values (``DIMSAM_ZENOH_LISTEN=tcp/127.0.0.1:7447,tcp/10.0.0.2:7447``).
Explicit keyword arguments (the CLI's options) win over the environment, which wins over
the defaults. pydantic-settings is not a dependency, so the env reading is done here.
"""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator

from shared_schemas import Limits, ModelDims

ENV_PREFIX = "DIMSAM_"
REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CHECKPOINTS = REPO_ROOT / "checkpoints"
DEFAULT_PEER_LISTEN = "tcp/127.0.0.1:7447"


def _default_replica_id() -> str:
    host = "".join(c if c.isalnum() or c in "-_." else "-" for c in socket.gethostname())[:64]
    return f"{host or 'replica'}-{os.getpid()}-{uuid.uuid4().hex[:6]}"


class ServiceSettings(BaseModel):
    """Settings of one sampler-service process (HTTP + Zenoh in front of one engine)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    # --- HTTP ---
    host: str = Field("127.0.0.1", description="HTTP bind address; loopback unless told")
    http_port: int = Field(8765, ge=0, le=65535, description="0 = ephemeral")
    http_enabled: bool = True
    api_token: SecretStr | None = Field(
        None, description="bearer token for /v1 (HTTP) and the Zenoh operations; none = open"
    )

    # --- Zenoh ---
    zenoh_enabled: bool = True
    zenoh_mode: Literal["peer", "client"] = "peer"
    zenoh_listen: list[str] | None = Field(
        None,
        description="endpoints to listen on; unset: tcp/127.0.0.1:7447 for a peer, none for a "
        "client (see zenoh_listen_endpoints)",
    )
    zenoh_connect: list[str] = Field(default_factory=list)
    zenoh_config: Path | None = Field(
        None, description="a zenoh json5 config file; listen/connect above still override"
    )
    replica_id: str = Field(
        default_factory=_default_replica_id, pattern=r"^[A-Za-z0-9_.\-]{1,128}$"
    )
    subscribe_observations: bool = True

    # --- models ---
    checkpoints: Path = Field(
        DEFAULT_CHECKPOINTS,
        description="a bundle directory (with manifest.json) or a folder of them (per object type)",
    )
    device: Literal["auto", "cpu", "cuda"] = "auto"
    random_init: bool = Field(False, description="untrained bundle (tests / dev), no checkpoint")
    random_dims: ModelDims = Field(default_factory=ModelDims)
    random_seed: int = 0
    random_size: Literal["small", "default"] = Field(
        "small", description="network size of a random-init bundle (default = training size)"
    )
    object_type: str = "microwave"
    torch_threads: int | None = Field(None, ge=1)
    backend: Literal["fast", "reference"] = Field(
        "fast", description="network inference backend (reference: the modules as defined)"
    )
    warmup: bool = True
    warmup_batch_sizes: list[int] = Field(
        default_factory=lambda: [1, 2, 4, 8, 16, 32, 64],
        description="DiffPush batch sizes run once before ready (oneDNN builds kernels per shape)",
    )

    # --- batching and limits ---
    max_batch: int = Field(64, ge=1, description="rows (samples / clouds / latents) per forward")
    max_delay_ms: float = Field(
        10.0, ge=0.0, description="longest wait of a batch for company (see batching docs)"
    )
    adaptive_batching: bool = Field(
        True, description="wait only for as many rows as the previous batch had (no idle wait)"
    )
    batching: bool = Field(True, description="false: one request per forward pass")
    max_queue: int = Field(256, ge=1, description="queued requests before 503 / overloaded")
    request_timeout_s: float = Field(120.0, gt=0.0, description="server-side cap per request")
    limits: Limits = Field(default_factory=Limits)

    log_level: str = "info"

    @field_validator("zenoh_listen", "zenoh_connect", "warmup_batch_sizes", mode="before")
    @classmethod
    def _split(cls, v: Any) -> Any:
        if isinstance(v, str):
            return [s.strip() for s in v.split(",") if s.strip()]
        return v

    @property
    def zenoh_listen_endpoints(self) -> list[str]:
        """What the session listens on: the explicit list, else the mode's default.

        A client reaches the network through the router it connects to; listening too would
        make a second replica on the same host fail to bind the same default port."""
        if self.zenoh_listen is not None:
            return list(self.zenoh_listen)
        return [DEFAULT_PEER_LISTEN] if self.zenoh_mode == "peer" else []

    @property
    def token(self) -> str | None:
        return self.api_token.get_secret_value() if self.api_token else None

    @classmethod
    def from_env(
        cls, environ: Mapping[str, str] | None = None, **overrides: Any
    ) -> ServiceSettings:
        """Defaults < ``DIMSAM_*`` environment < ``overrides`` (None values are ignored)."""
        env = os.environ if environ is None else environ
        values: dict[str, Any] = {}
        for name, field in cls.model_fields.items():
            raw = env.get(ENV_PREFIX + name.upper())
            if raw is None or raw == "":
                continue
            ann = field.annotation
            if ann in (ModelDims, Limits):
                values[name] = ann.model_validate_json(raw)  # type: ignore[union-attr]
            elif ann is bool:
                values[name] = raw.strip().lower() in ("1", "true", "yes", "on")
            else:
                values[name] = raw
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls.model_validate(values)
