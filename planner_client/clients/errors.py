"""The one exception sampler clients raise, built from the service's error envelope."""

from __future__ import annotations

import json
from typing import Any

from pydantic import ValidationError

from shared_schemas import ErrorCode, ErrorEnvelope, envelope_from_validation


class SamplerError(RuntimeError):
    """A failed sampler call: ``code`` (shared_schemas.ErrorCode), ``message``, ``field``."""

    def __init__(
        self,
        code: ErrorCode | str,
        message: str,
        field: str | None = None,
        status: int | None = None,
    ) -> None:
        try:
            self.code: ErrorCode | str = ErrorCode(code)
        except ValueError:
            self.code = str(code)
        self.message = message
        self.field = field
        self.status = status
        where = f" [{field}]" if field else ""
        super().__init__(f"{self.code}: {message}{where}")

    @property
    def retryable(self) -> bool:
        return self.code in (ErrorCode.OVERLOADED, ErrorCode.NOT_READY, ErrorCode.TIMEOUT)

    @classmethod
    def from_envelope(
        cls, payload: bytes | str | dict[str, Any], status: int | None = None
    ) -> SamplerError:
        """Parse an envelope; anything else becomes an INTERNAL error quoting the payload."""
        try:
            data = json.loads(payload) if isinstance(payload, bytes | str) else payload
            env = ErrorEnvelope.model_validate(data)
        except (ValueError, ValidationError, TypeError):
            text = payload if isinstance(payload, str) else repr(payload)[:300]
            code = (
                ErrorCode.TIMEOUT if text.strip().strip("b'\"") == "Timeout" else ErrorCode.INTERNAL
            )
            return cls(code, f"unexpected error reply: {text}", None, status)
        return cls(env.error.code, env.error.message, env.error.field, status)

    @classmethod
    def from_validation(cls, exc: ValidationError) -> SamplerError:
        env = envelope_from_validation(exc)
        return cls(env.error.code, env.error.message, env.error.field)
