"""Fixtures shared by the service, transport and client tests: real servers on loopback."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest

from services.server import SamplerServer
from tests.service_fixtures import make_settings


@pytest.fixture(scope="session")
def server_factory() -> Iterator[Callable[..., SamplerServer]]:
    started: list[SamplerServer] = []

    def make(**kw: Any) -> SamplerServer:
        srv = SamplerServer(make_settings(**kw)).start()
        started.append(srv)
        return srv

    yield make
    for srv in started:
        srv.stop()


@pytest.fixture(scope="session")
def server(server_factory: Callable[..., SamplerServer]) -> SamplerServer:
    return server_factory()
