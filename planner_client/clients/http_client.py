"""HTTP sampler client (httpx, binary message codec by default)."""

from __future__ import annotations

import time
from typing import Any

import httpx
from pydantic import BaseModel, ValidationError

from shared_schemas import (
    BINARY_CONTENT_TYPE,
    OPERATIONS,
    ContractError,
    ErrorCode,
    Operation,
    from_wire,
    to_wire,
)
from shared_schemas.client import M, SamplerClientBase, SamplerError
from shared_schemas.contract import timeout_header_ms


class HttpSamplerClient(SamplerClientBase):
    """``HttpSamplerClient("http://127.0.0.1:8765", token=...)``; raises ``SamplerError``.

    ``binary=True`` sends and asks for the binary codec (fast for large tensors);
    ``binary=False`` uses JSON (tensors as nested lists).
    """

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8765",
        token: str | None = None,
        timeout: float = 60.0,
        binary: bool = True,
        object_type: str = "microwave",
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.base_url = base_url.rstrip("/")
        self.timeout = timeout
        self.binary = binary
        self.object_type = object_type
        self._http = httpx.Client(
            base_url=self.base_url,
            headers=headers,
            timeout=timeout,
            transport=transport,
            limits=httpx.Limits(max_connections=64, max_keepalive_connections=16),
        )

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> HttpSamplerClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def call(self, op: Operation, request: BaseModel | None, response: type[M]) -> M:
        path = OPERATIONS[op].http_path
        ctype = BINARY_CONTENT_TYPE if self.binary else "application/json"
        # the server-side deadline within the header's bounds; a shorter client timeout still
        # ends the call at its own time (httpx), the server then drops the work it left
        headers = {"Accept": ctype, "X-Dimsam-Timeout-Ms": timeout_header_ms(self.timeout)}
        try:
            if request is None:
                r = self._http.get(path, headers=headers)
            else:
                body = to_wire(request) if self.binary else request.model_dump_json().encode()
                r = self._http.post(path, content=body, headers={**headers, "Content-Type": ctype})
        except httpx.TimeoutException as exc:
            raise SamplerError(
                ErrorCode.TIMEOUT, f"HTTP timeout after {self.timeout}s: {exc}"
            ) from exc
        except httpx.HTTPError as exc:
            raise SamplerError(ErrorCode.NOT_READY, f"cannot reach {self.base_url}: {exc}") from exc
        return self._decode(r, response)

    @staticmethod
    def _decode(r: httpx.Response, response: type[M]) -> M:
        if r.status_code != 200:
            raise SamplerError.from_envelope(r.content, r.status_code)
        try:
            if r.headers.get("content-type", "").startswith(BINARY_CONTENT_TYPE):
                return from_wire(response, r.content)
            return response.model_validate_json(r.content)
        except (ContractError, ValidationError, ValueError) as exc:
            raise SamplerError(ErrorCode.MALFORMED_PAYLOAD, f"bad reply: {exc}") from exc

    def wait_ready(self, timeout: float = 120.0, interval: float = 0.2) -> Any:
        """Poll /readyz until the service is warm; returns its HealthResponse."""
        deadline = time.monotonic() + timeout
        last: Exception | None = None
        while time.monotonic() < deadline:
            try:
                r = self._http.get("/readyz")
                if r.status_code == 200:
                    return self.health()
            except httpx.HTTPError as exc:
                last = exc
            time.sleep(interval)
        raise SamplerError(ErrorCode.NOT_READY, f"not ready after {timeout}s ({last})")
