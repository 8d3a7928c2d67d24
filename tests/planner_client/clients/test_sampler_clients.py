"""HTTP and Zenoh clients against one real server: same answers, typed errors, timeouts."""

from __future__ import annotations

import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import pytest

from planner_client.clients import HttpSamplerClient, SamplerError, ZenohSamplerClient
from services.server import SamplerServer, free_port
from shared_schemas import Operation, TrajectorySamples
from tests.service_fixtures import DIMS, HeldOperation

Z1 = np.random.default_rng(0).normal(size=DIMS.d_z).astype(np.float32)
ZT = np.random.default_rng(1).normal(size=DIMS.d_z).astype(np.float32)
# Not bitwise when batched (see tests/services/engine/test_engine.py): ~1e-3 at 5 steps.
ATOL = 5e-3


@pytest.fixture(scope="module")
def clients(server: SamplerServer) -> dict[str, Any]:
    out = {
        "http-binary": HttpSamplerClient(server.http_url, timeout=30),
        "http-json": HttpSamplerClient(server.http_url, timeout=30, binary=False),
        "zenoh": ZenohSamplerClient(server.settings.zenoh_listen[0], timeout=30),
    }
    out["zenoh"].wait_ready(10)
    yield out
    for c in out.values():
        c.close()


def test_same_seeded_samples_over_every_transport(clients: dict[str, Any]) -> None:
    cloud = np.random.default_rng(2).random((30, 3))
    outs = {
        name: (
            c.bidirectional(Z1, ZT, num_samples=4, seed=7, steps=3),
            c.guided(Z1, [("fully_closed", 2.0)], num_samples=2, seed=3, steps=2),
            c.decode(Z1, num_points=16, seed=5),
            c.encode(cloud),
        )
        for name, c in clients.items()
    }
    bid, gui, dec, enc = outs["http-binary"]
    assert bid.seed == 7 and gui.final_probabilities is not None
    for name, (b, g, d, e) in outs.items():  # same batch shapes: bitwise equal
        np.testing.assert_array_equal(b.z, bid.z, err_msg=name)
        np.testing.assert_array_equal(b.q, bid.q, err_msg=name)
        np.testing.assert_array_equal(g.z, gui.z, err_msg=name)
        np.testing.assert_array_equal(d.points, dec.points, err_msg=name)
        np.testing.assert_allclose(e.latents, enc.latents, atol=1e-6, err_msg=name)


def test_same_seeded_samples_alone_or_dynamically_batched(
    clients: dict[str, Any], server: SamplerServer
) -> None:
    alone = {
        s: clients["http-binary"].forward(Z1, num_samples=2, seed=s, steps=5) for s in range(8)
    }
    batches_before = _batches(server)

    def one(args: tuple[str, int]) -> TrajectorySamples:
        name, s = args
        return clients[name].forward(Z1, num_samples=2, seed=s, steps=5)

    barrier_jobs = [("zenoh" if s % 2 else "http-binary", s) for s in range(8)]
    with ThreadPoolExecutor(8) as pool:
        merged = list(pool.map(one, barrier_jobs))
    worst = 0.0
    for (_, s), out in zip(barrier_jobs, merged, strict=True):
        np.testing.assert_allclose(out.z, alone[s].z, atol=ATOL, rtol=1e-4)
        np.testing.assert_allclose(out.q, alone[s].q, atol=ATOL, rtol=1e-4)
        worst = max(worst, float(np.abs(out.z - alone[s].z).max()))
    # 8 requests ran in fewer than 8 forward passes: they really were merged
    assert _batches(server) - batches_before < 8
    print(f"max |batched - alone| = {worst:.3g}")


def _batches(server: SamplerServer) -> float:
    h = server.service.metrics.batch_rows.labels("diffpush/forward")
    return float(sum(s.value for s in h.collect()[0].samples if s.name.endswith("_count")))


def test_typed_errors_and_local_validation(clients: dict[str, Any]) -> None:
    for name, c in clients.items():
        with pytest.raises(SamplerError) as info:
            c.classify(Z1, classifiers=["ajar"])
        assert (info.value.code, info.value.field) == ("invalid_argument", "classifiers.0"), name
        with pytest.raises(SamplerError) as info:
            c.encode(np.zeros((0, 3)))  # caught by the client before sending
        assert info.value.field == "points"
        with pytest.raises(SamplerError) as info:
            c.forward(Z1, object_type="fridge")
        assert info.value.code == "not_found" and not info.value.retryable
        assert c.classify(Z1).model_version  # still fine afterwards
        # the random-init test model declares no mirror plane: mirrored work is refused
        with pytest.raises(SamplerError) as info:
            c.encode(np.random.default_rng(0).random((8, 3)), mirror=True)
        assert (info.value.code, info.value.field) == ("invalid_argument", "mirror"), name
        with pytest.raises(SamplerError) as info:
            c.guided(Z1, ["fully_closed"], z1_mirrored=ZT)
        assert info.value.field == "z1_mirrored", name
        with pytest.raises(SamplerError) as info:  # half a pair
            c.bidirectional(Z1, ZT, zT_mirrored=ZT)
        assert info.value.field == "z1_mirrored", name


def test_unreachable_services_raise(clients: dict[str, Any]) -> None:
    port = free_port()
    with HttpSamplerClient(f"http://127.0.0.1:{port}", timeout=2) as c:
        with pytest.raises(SamplerError) as info:
            c.models()
        assert info.value.code == "not_ready" and info.value.retryable
    with pytest.raises(SamplerError) as info:  # client mode: opening fails when nothing listens
        ZenohSamplerClient(f"tcp/127.0.0.1:{free_port()}", timeout=1)
    assert info.value.code == "not_ready"


def test_client_timeouts(server_factory: Any) -> None:
    srv = server_factory(batching=False)
    held = HeldOperation(srv, Operation.DIFFPUSH_BIDIRECTIONAL)
    blocker = threading.Thread(
        target=lambda: HttpSamplerClient(srv.http_url, timeout=60).bidirectional(
            Z1, ZT, num_samples=2, steps=3
        )
    )
    blocker.start()
    assert held.entered.wait(30)  # the model thread is busy: the next calls queue
    with HttpSamplerClient(srv.http_url, timeout=0.05) as h:
        with pytest.raises(SamplerError) as info:
            h.forward(Z1, steps=3)
        assert info.value.code == "timeout"
    with ZenohSamplerClient(srv.settings.zenoh_listen[0], timeout=0.05) as z:
        z.wait_ready(5)
        with pytest.raises(SamplerError) as info:
            z.forward(Z1, steps=3)
        assert info.value.code == "timeout"
    held.release.set()
    blocker.join(60)


def test_clients_never_import_torch_or_services() -> None:
    code = (
        "import sys, planner_client.clients as c; "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('torch', 'services')]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
