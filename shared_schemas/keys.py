"""Versioned Zenoh key expressions. Build keys only through these functions."""

from __future__ import annotations

import re
from typing import Any

API_VERSION = "v1"
ROOT = "dimsam"
SAMPLER_PREFIX = f"{ROOT}/sampler/{API_VERSION}"
OBS_WILDCARD = f"{ROOT}/obs/*/pointcloud"
LATENT_WILDCARD = f"{ROOT}/latent/*"
REPLICA_WILDCARD = f"{ROOT}/replicas/{API_VERSION}/*"

# Zenoh reserves * $ ? # and / inside a chunk; object ids stay to a safe alphabet.
_ID = re.compile(r"^[A-Za-z0-9_.\-]{1,128}$")


def _check_id(value: str, field: str) -> str:
    if not _ID.fullmatch(value):
        raise ValueError(f"{field} must match [A-Za-z0-9_.-]{{1,128}}, got {value!r}")
    return value


def sampler_key(operation: str) -> str:
    """``dimsam/sampler/v1/<operation>``, e.g. ``dimsam/sampler/v1/diffpush/forward``."""
    return f"{SAMPLER_PREFIX}/{operation}"


def obs_key(object_id: str) -> str:
    return f"{ROOT}/obs/{_check_id(object_id, 'object_id')}/pointcloud"


def latent_key(object_id: str) -> str:
    return f"{ROOT}/latent/{_check_id(object_id, 'object_id')}"


def replica_key(replica_id: str) -> str:
    """Liveliness token key a service replica declares."""
    return f"{ROOT}/replicas/{API_VERSION}/{_check_id(replica_id, 'replica_id')}"


def object_id_from_obs_key(key: str) -> str:
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != ROOT or parts[1] != "obs" or parts[3] != "pointcloud":
        raise ValueError(f"not an observation key: {key!r}")
    return _check_id(parts[2], "object_id")


def replica_sampler_key(replica_id: str, operation: str) -> str:
    """``dimsam/replicas/v1/<replica_id>/sampler/<operation>``: one replica's queryable.

    Queryables don't load-balance; a client that discovered replicas (liveliness on
    ``REPLICA_WILDCARD``) addresses one of them through this key.
    """
    return f"{replica_key(replica_id)}/sampler/{operation}"


def replica_id_from_key(key: str) -> str:
    """Inverse of ``replica_key`` (for liveliness replies)."""
    prefix = f"{ROOT}/replicas/{API_VERSION}/"
    if not key.startswith(prefix) or "/" in key[len(prefix) :]:
        raise ValueError(f"not a replica key: {key!r}")
    return _check_id(key[len(prefix) :], "replica_id")


def live_replica_ids(session: Any, timeout: float) -> set[str]:
    """The replica ids whose liveliness tokens a Zenoh `session` sees now (one liveliness
    get on REPLICA_WILDCARD; replies that are errors or other keys are left out)."""
    found: set[str] = set()
    for reply in session.liveliness().get(REPLICA_WILDCARD, timeout=timeout):
        if reply.ok is not None:
            try:
                found.add(replica_id_from_key(str(reply.ok.key_expr)))
            except ValueError:
                continue
    return found


# Error replies carry the JSON envelope; a retry-after hint travels in the encoding's schema
# (``application/json;retry_after_ms=350``), beside the body as HTTP's Retry-After header is,
# so the envelope stays one shape on both transports.
ERROR_ENCODING = "application/json"
_RETRY_AFTER = "retry_after_ms="


def error_encoding(retry_after_s: float | None = None) -> str:
    """The encoding of an error reply, with the retry-after hint if there is one."""
    if retry_after_s is None:
        return ERROR_ENCODING
    return f"{ERROR_ENCODING};{_RETRY_AFTER}{max(0, round(retry_after_s * 1000))}"


def retry_after_from_encoding(encoding: str) -> float | None:
    """Inverse of ``error_encoding``: the hint in seconds, None if absent or unreadable."""
    _, _, schema = encoding.partition(";")
    if not schema.startswith(_RETRY_AFTER):
        return None
    try:
        ms = float(schema[len(_RETRY_AFTER) :])
    except ValueError:
        return None
    return ms / 1000.0 if ms >= 0 else None
