"""The sampler service's engine behind the client interface, in this process.

``InProcessSamplerClient`` has the methods of the HTTP and Zenoh clients
(``shared_schemas.client.SamplerClientBase``) and runs every request through the same
``SamplerEngine`` the service serves: the same validation (errors as ``SamplerError`` naming
the field), the same seeding, the same batching of merged requests. Code written against a
client (the tables, the demo, the planner's samplers) therefore measures exactly what
``dimsam serve`` answers, and switches to a remote service by swapping the client.
"""

from __future__ import annotations

import time
from collections.abc import Hashable, Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from services.engine.engine import COMPUTE_OPS, SamplerEngine
from services.engine.service import error_envelope
from services.models.bundle import ModelBundle
from shared_schemas import HealthResponse, Limits, Operation
from shared_schemas.client import M, SamplerClientBase, SamplerError

# rows one merged forward pass takes at most (the service's default max_batch)
BATCH_ROWS = 64


class InProcessSamplerClient(SamplerClientBase):
    """``InProcessSamplerClient.from_pretrained()`` loads the committed checkpoint;
    ``InProcessSamplerClient(engine)`` wraps an engine (or a service's) directly.

    ``call_many`` merges requests that share a batch key into forward passes of at most
    ``batch_rows`` rows, in order, as the service's batcher does with concurrent requests."""

    def __init__(
        self,
        engine: SamplerEngine,
        batch_rows: int = BATCH_ROWS,
        object_type: str = "microwave",
    ) -> None:
        if batch_rows < 1:
            raise ValueError(f"batch_rows must be >= 1, got {batch_rows}")
        self.engine = engine
        self.batch_rows = batch_rows
        self.object_type = object_type
        self._started = time.monotonic()

    @classmethod
    def from_pretrained(
        cls,
        checkpoint: str | Path | None = None,
        device: str = "cpu",
        limits: Limits | None = None,
        batch_rows: int = BATCH_ROWS,
    ) -> InProcessSamplerClient:
        """The bundle at `checkpoint` (default: the committed checkpoints/microwave)."""
        bundle = ModelBundle.from_pretrained(checkpoint, device)
        return cls(SamplerEngine({"microwave": bundle}, limits, device), batch_rows)

    @property
    def bundle(self) -> ModelBundle:
        """The served bundle of this client's object type (for in-process-only diagnostics
        such as the tables' baselines, which the service does not serve)."""
        b = self.engine.bundle_for(self.object_type)
        assert isinstance(b, ModelBundle)
        return b

    def close(self) -> None:
        """Nothing to release (the engine lives as long as the client)."""

    def __enter__(self) -> InProcessSamplerClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def call(self, op: Operation, request: BaseModel | None, response: type[M]) -> M:
        return self.call_many(op, [request], response)[0]

    def call_many(
        self, op: Operation, requests: Sequence[BaseModel | None], response: type[M]
    ) -> list[M]:
        if op is Operation.MODELS:
            return [self._typed(self.engine.models(), response) for _ in requests]
        if op is Operation.HEALTH:
            health = HealthResponse(
                status="ok",
                ready=True,
                version=self.engine.version,
                device=str(self.engine.device),
                uptime_s=time.monotonic() - self._started,
            )
            return [self._typed(health, response) for _ in requests]
        if op not in COMPUTE_OPS:
            raise SamplerError("not_found", f"operation {op.value} is not served in process")
        out: list[BaseModel | None] = [None] * len(requests)
        try:
            for r in requests:
                if r is None:
                    raise SamplerError("invalid_argument", f"{op.value} needs a request body")
                self.engine.validate(op, r)
            for group in self._groups(op, requests):
                replies = self.engine.execute(op, [requests[i] for i in group])
                for i, reply in zip(group, replies, strict=True):
                    out[i] = reply
        except SamplerError:
            raise
        except Exception as exc:  # noqa: BLE001 - every failure becomes the service's envelope
            env, _ = error_envelope(exc)
            raise SamplerError(env.error.code, env.error.message, env.error.field) from exc
        return [self._typed(r, response) for r in out]

    def _groups(self, op: Operation, requests: Sequence[Any]) -> list[list[int]]:
        """Request indices in forward passes: equal batch keys, at most batch_rows rows each
        (a single larger request runs alone), in request order within each key."""
        open_: dict[Hashable, tuple[list[int], int]] = {}
        groups: list[list[int]] = []
        for i, r in enumerate(requests):
            key, rows = self.engine.batch_key(op, r), self.engine.rows(op, r)
            members, total = open_.get(key, ([], 0))
            if members and total + rows > self.batch_rows:
                groups.append(members)
                members, total = [], 0
            open_[key] = (members + [i], total + rows)
        groups.extend(m for m, _ in open_.values() if m)
        return groups

    @staticmethod
    def _typed(reply: BaseModel | None, response: type[M]) -> M:
        if not isinstance(reply, response):
            raise SamplerError(
                "internal", f"engine replied {type(reply).__name__}, expected {response.__name__}"
            )
        return reply
