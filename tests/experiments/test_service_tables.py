"""The tables measure what the service serves: a tiny Table I and Table II run through a
real service, over HTTP and over Zenoh, give the episodes the in-process client gives."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch

pytest.importorskip("pybullet")

from experiments import table1_bidirectional, table2_guided  # noqa: E402
from planner_client.clients import HttpSamplerClient, ZenohSamplerClient  # noqa: E402
from planner_client.samplers import HEADLINE, overridden  # noqa: E402
from services.engine.engine import SamplerEngine  # noqa: E402
from services.inprocess import InProcessSamplerClient  # noqa: E402
from services.models.bundle import ModelBundle  # noqa: E402
from services.server import SamplerServer  # noqa: E402
from shared_schemas import Limits, ModelDims  # noqa: E402
from tests.service_fixtures import make_settings  # noqa: E402

K = 2  # candidates per decision
PROTOCOL = HEADLINE.model_copy(
    update={
        "bidirectional": overridden(HEADLINE.bidirectional, steps=2, candidates=K, retries=1),
        "guided": overridden(HEADLINE.guided, steps=2, candidates=K, retries=1),
    }
)


@pytest.fixture(scope="module")
def engine() -> SamplerEngine:
    torch.set_num_threads(1)
    return SamplerEngine({"microwave": ModelBundle.random_init(ModelDims(d_z=16, n_points=256))})


@pytest.fixture(scope="module")
def server(engine: SamplerEngine) -> Iterator[SamplerServer]:
    # one request per forward pass on both sides, so the samples are bitwise the same
    settings = make_settings(batching=False, limits=Limits(), warmup=False)
    with SamplerServer(settings, engine=engine) as server:
        yield server


@pytest.fixture(scope="module")
def http(server: SamplerServer) -> Iterator[HttpSamplerClient]:
    client = HttpSamplerClient(server.http_url, timeout=120)
    yield client
    client.close()


def _finals(res: dict) -> list[float]:
    return [r["final_angle"] for r in res["per_episode"]]


def test_table2_through_http_is_table2_in_process(engine, http) -> None:
    cfg = table2_guided.Table2Config(goal="fully_open", episodes=2, seed=1, protocol=PROTOCOL)
    remote = table2_guided.run(http, cfg)
    local = table2_guided.run(InProcessSamplerClient(engine, batch_rows=K), cfg)
    assert _finals(remote) == _finals(local)
    assert remote["closed_loop"] == local["closed_loop"]
    assert remote["success_rate"] == local["success_rate"]


def test_table1_through_http_is_table1_in_process(engine, http) -> None:
    cfg = table1_bidirectional.Table1Config(episodes=2, seed=2, protocol=PROTOCOL)
    remote = table1_bidirectional.run(http, cfg)
    local = table1_bidirectional.run(InProcessSamplerClient(engine, batch_rows=K), cfg)
    # the baselines are not served: over the wire only the diffusion row is measured
    assert set(remote["results"]) == {"diffusion"} and "regression" in local["results"]
    finals = {
        k: [r["final_angle"] for r in v["per_episode"]["diffusion"]]
        for k, v in (("remote", remote), ("local", local))
    }
    assert finals["remote"] == finals["local"]
    a, b = remote["results"]["diffusion"], local["results"]["diffusion"]
    assert a["mean_error"] == b["mean_error"] and a["closed_loop"] == b["closed_loop"]


def test_table2_through_zenoh_is_table2_in_process(engine, server) -> None:
    cfg = table2_guided.Table2Config(goal="half_closed", episodes=1, seed=4, protocol=PROTOCOL)
    with ZenohSamplerClient(server.settings.zenoh_listen[0], timeout=120) as zenoh:
        remote = table2_guided.run(zenoh, cfg)
    local = table2_guided.run(InProcessSamplerClient(engine, batch_rows=K), cfg)
    assert _finals(remote) == _finals(local)
