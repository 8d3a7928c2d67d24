"""One error envelope for every transport: ``{"error": {"code", "message", "field"}}``."""

from __future__ import annotations

from enum import StrEnum
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError


class ErrorCode(StrEnum):
    """Machine-readable error codes; HTTP status codes are derived from these."""

    INVALID_ARGUMENT = "invalid_argument"
    MALFORMED_PAYLOAD = "malformed_payload"
    PAYLOAD_TOO_LARGE = "payload_too_large"
    NOT_FOUND = "not_found"
    UNAUTHENTICATED = "unauthenticated"
    OVERLOADED = "overloaded"
    TIMEOUT = "timeout"
    NOT_READY = "not_ready"
    INTERNAL = "internal"


HTTP_STATUS: dict[ErrorCode, int] = {
    ErrorCode.INVALID_ARGUMENT: 422,
    ErrorCode.MALFORMED_PAYLOAD: 400,
    ErrorCode.PAYLOAD_TOO_LARGE: 413,
    ErrorCode.NOT_FOUND: 404,
    ErrorCode.UNAUTHENTICATED: 401,
    ErrorCode.OVERLOADED: 503,
    ErrorCode.TIMEOUT: 504,
    ErrorCode.NOT_READY: 503,
    ErrorCode.INTERNAL: 500,
}


class ErrorDetail(BaseModel):
    model_config = ConfigDict(extra="forbid")

    code: ErrorCode
    message: str
    field: str | None = None


class ErrorEnvelope(BaseModel):
    """The body of every error reply, over HTTP and Zenoh alike."""

    model_config = ConfigDict(extra="forbid")

    error: ErrorDetail


class ContractError(ValueError):
    """A request or payload that breaks the wire contract; carries the offending field."""

    def __init__(
        self, message: str, field: str | None = None, code: ErrorCode = ErrorCode.INVALID_ARGUMENT
    ) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.message = message
        self.field = field
        self.code = code

    def envelope(self) -> ErrorEnvelope:
        return ErrorEnvelope(
            error=ErrorDetail(code=self.code, message=self.message, field=self.field)
        )


def _loc_to_field(loc: tuple[Any, ...]) -> str | None:
    parts = [str(p) for p in loc if p not in ("body",)]
    return ".".join(parts) if parts else None


def envelope_from_validation(exc: ValidationError) -> ErrorEnvelope:
    """Turn a pydantic ValidationError into the envelope, naming the first failing field."""
    errors = exc.errors(include_url=False)
    if not errors:
        return ErrorEnvelope(error=ErrorDetail(code=ErrorCode.INVALID_ARGUMENT, message=str(exc)))
    first = errors[0]
    field = _loc_to_field(tuple(first.get("loc", ())))
    msg = str(first.get("msg", "invalid value"))
    # pydantic prefixes messages from our validators with "Value error, "; drop the noise.
    msg = msg.removeprefix("Value error, ")
    if len(errors) > 1:
        msg += f" (and {len(errors) - 1} more error(s))"
    return ErrorEnvelope(
        error=ErrorDetail(code=ErrorCode.INVALID_ARGUMENT, message=msg, field=field)
    )
