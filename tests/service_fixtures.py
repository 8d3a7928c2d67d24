"""Settings for real sampler servers started by tests (random-init bundle, small dims)."""

from __future__ import annotations

import threading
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


class HeldOperation:
    """Holds the model thread inside one operation until released.

    Timing-free queueing for tests: a "slow" request can finish before the requests meant to
    queue behind it on a fast machine, a held one cannot.
    """

    def __init__(self, server: Any, op: Any) -> None:
        self.entered = threading.Event()
        self.release = threading.Event()
        engine = server.service.engine
        real = engine.execute

        def execute(this_op: Any, reqs: Any) -> Any:
            if this_op is op:
                self.entered.set()
                self.release.wait(60)
            return real(this_op, reqs)

        engine.execute = execute
