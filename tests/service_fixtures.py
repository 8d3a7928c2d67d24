"""Settings for real sampler servers started by tests (random-init bundle, small dims)."""

from __future__ import annotations

from typing import Any

from services.config import ServiceSettings
from services.server import free_port
from shared_schemas import Limits, ModelDims

DIMS = ModelDims(d_z=32, n_points=128)
TOKEN = "test-token-123"


def make_settings(**kw: Any) -> ServiceSettings:
    base: dict[str, Any] = dict(
        http_port=0,
        zenoh_listen=[f"tcp/127.0.0.1:{free_port()}"],
        random_init=True,
        random_dims=DIMS,
        log_level="warning",
        max_delay_ms=5.0,
        warmup_batch_sizes=[1],
        limits=Limits(
            max_samples=64,
            max_steps=50,
            max_points=2048,
            max_clouds=16,
            max_decode_points=512,
            max_latents=256,
            max_body_bytes=1 << 20,
        ),
    )
    base.update(kw)
    return ServiceSettings(**base)
