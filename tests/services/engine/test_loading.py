"""The service's backend setting reaches the loaded networks (services/engine/loading.py)."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from services.config import ServiceSettings
from services.engine.loading import load_bundles
from tests.service_fixtures import DIMS


def backends(settings: ServiceSettings) -> set[str]:
    bundles, _ = load_bundles(settings)
    (b,) = bundles.values()
    nets = [b.diffpush.net, b.encoder, b.outcome]
    return {b.backend, *(n.backend for n in nets if n is not None)}


def test_fast_is_the_default_and_reference_is_selectable() -> None:
    assert backends(ServiceSettings(random_init=True, random_dims=DIMS)) == {"fast"}
    ref = ServiceSettings(random_init=True, random_dims=DIMS, backend="reference")
    assert backends(ref) == {"reference"}


def test_backend_from_the_environment() -> None:
    s = ServiceSettings.from_env({"DIMSAM_BACKEND": "reference"}, random_init=True)
    assert s.backend == "reference"
    with pytest.raises(ValidationError):
        ServiceSettings(backend="onnx")  # type: ignore[arg-type]
