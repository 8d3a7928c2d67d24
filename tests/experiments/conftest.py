"""Fixtures of the harness tests: a small untrained bundle served in process, and tiny
versions of the named protocols (few candidates, 2-3 DDIM steps)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import pytest
import torch

from planner_client.samplers import HEADLINE, Protocol, overridden
from services.engine.engine import SamplerEngine
from services.inprocess import InProcessSamplerClient
from services.models.bundle import ModelBundle
from shared_schemas import ModelDims

DIMS = ModelDims(d_z=16, n_points=256)


def small_bundle(seed: int = 0, mirror_plane_x: float | None = None) -> ModelBundle:
    """A random bundle of the tests' dims; with `mirror_plane_x` its encoder declares that
    mirror plane (as `dimsam train` records the scene's)."""
    b = ModelBundle.random_init(DIMS, seed=seed)
    if mirror_plane_x is not None:
        b.encoder.cfg = dataclasses.replace(b.encoder.cfg, mirror_plane_x=mirror_plane_x)
    return b


def serve(bundle: ModelBundle) -> InProcessSamplerClient:
    """The service's engine on `bundle`, behind the client interface."""
    return InProcessSamplerClient(SamplerEngine({"microwave": bundle}))


def tiny_protocol(
    base: Protocol = HEADLINE,
    *,
    bidirectional: dict[str, Any] | None = None,
    guided: dict[str, Any] | None = None,
    **both: Any,
) -> Protocol:
    """`base` with 2 DDIM steps (unless given) and `both` overriding both decisions' fields,
    `bidirectional` / `guided` one decision's only."""
    both = {"sampler": "ddim", "steps": 2, **both}
    return base.model_copy(
        update={
            "bidirectional": overridden(base.bidirectional, **{**both, **(bidirectional or {})}),
            "guided": overridden(base.guided, **{**both, **(guided or {})}),
        }
    )


@pytest.fixture(scope="session")
def bundle() -> ModelBundle:
    torch.set_num_threads(1)
    return small_bundle(seed=0)


@pytest.fixture(scope="session")
def client(bundle: ModelBundle) -> InProcessSamplerClient:
    """The session's bundle served in process (tests monkeypatch the bundle's methods to
    control what the service answers; monkeypatch undoes it after each test)."""
    return serve(bundle)


@pytest.fixture(scope="session")
def mirror_client() -> InProcessSamplerClient:
    """Another bundle of seed 0 whose encoder declares the mirror plane x = 0."""
    torch.set_num_threads(1)
    return serve(small_bundle(seed=0, mirror_plane_x=0.0))


@pytest.fixture(scope="session")
def tiny() -> Callable[..., Protocol]:
    """tiny_protocol: the named protocols with few candidates and steps."""
    return tiny_protocol


@pytest.fixture(scope="session")
def serve_bundle() -> Callable[[ModelBundle], InProcessSamplerClient]:
    """serve: a client on another bundle."""
    return serve
