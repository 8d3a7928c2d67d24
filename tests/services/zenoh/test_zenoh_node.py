"""The Zenoh front over real sessions on tcp/127.0.0.1 (ephemeral ports, scouting off)."""

from __future__ import annotations

import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import pytest
import zenoh

from planner_client.clients import SamplerError, ZenohSamplerClient
from planner_client.clients.zenoh_client import client_config
from services.server import SamplerServer
from shared_schemas import (
    OPERATIONS,
    EncodeRequest,
    LatentMessage,
    ModelsResponse,
    Operation,
    PointCloudObservation,
    from_wire,
    keys,
    pack_message,
    to_wire,
)
from tests.service_fixtures import DIMS, TOKEN, HeldOperation

Z = np.full(DIMS.d_z, 0.1, np.float32)


def endpoint(srv: SamplerServer) -> str:
    return srv.settings.zenoh_listen[0]


@pytest.fixture(scope="module")
def session(server: SamplerServer) -> zenoh.Session:
    s = zenoh.open(client_config(endpoint(server)))
    yield s
    s.close()


@pytest.fixture(scope="module")
def client(server: SamplerServer, session: zenoh.Session) -> ZenohSamplerClient:
    c = ZenohSamplerClient(endpoint(server), timeout=30, session=session)
    c.wait_ready(10)
    return c


def raw_get(
    session: zenoh.Session,
    key: str,
    payload: bytes | None,
    attachment: bytes | None = None,
    timeout: float = 10,
) -> list[Any]:
    return list(session.get(key, payload=payload, attachment=attachment, timeout=timeout))


def err_of(replies: list[Any]) -> dict:
    assert len(replies) == 1, replies
    assert replies[0].err is not None, "expected an error reply"
    env = json.loads(replies[0].err.payload.to_bytes())
    assert set(env) == {"error"} and set(env["error"]) == {"code", "message", "field"}
    return env["error"]


def test_every_operation(client: ZenohSamplerClient) -> None:
    assert client.encode(np.random.default_rng(0).random((2, 40, 3))).latents.shape == (2, DIMS.d_z)
    assert client.decode(Z, num_points=12, seed=0).points.shape == (1, 12, 3)
    for out in (
        client.forward(Z, 2, seed=0, steps=3),
        client.backward(Z, 2, seed=0, steps=3),
        client.bidirectional(Z, Z, 2, seed=0, steps=3, sampler="ddim"),
        client.guided(Z, [("fully_open", 1.0)], 2, seed=0, steps=3),
    ):
        assert out.z.shape == (2, DIMS.horizon, DIMS.d_z)
    assert len(client.classify(np.stack([Z, Z])).labels["fully_open"]) == 2
    assert len(client.collision(Z, [0.5, 0, 0.3, 0], [0.1, 0.1, 0.1]).probability) == 1
    assert client.last_reply_meta["batch_rows"] == 1 and client.last_reply_meta["model_ms"] > 0
    assert client.models().dims == DIMS
    assert client.health().ready


def test_shared_key_and_replica_key_both_answer(
    server: SamplerServer, session: zenoh.Session
) -> None:
    for key in (
        keys.sampler_key("models"),
        keys.replica_sampler_key(server.settings.replica_id, "models"),
    ):
        (reply,) = raw_get(session, key, None)
        assert from_wire(ModelsResponse, reply.ok.payload.to_bytes()).dims == DIMS


def test_liveliness_token_announces_the_replica(
    server: SamplerServer, session: zenoh.Session
) -> None:
    want = keys.replica_key(server.settings.replica_id)
    found: list[str] = []
    deadline = time.monotonic() + 10  # bounded: one get came back empty under heavy CPU load
    while want not in found and time.monotonic() < deadline:
        replies = session.liveliness().get(keys.REPLICA_WILDCARD, timeout=2)
        found = [str(r.ok.key_expr) for r in replies if r.ok is not None]
    assert want in found


def test_bad_payloads_get_error_replies(session: zenoh.Session) -> None:
    key = keys.sampler_key("encode")
    good = to_wire(EncodeRequest(points=np.random.default_rng(0).random((10, 3))))
    cases = [
        (None, "malformed_payload"),
        (b"garbage", "malformed_payload"),
        (good[:25], "malformed_payload"),
        (good[:-16], "malformed_payload"),
        (pack_message({}, {"points": np.zeros((4, 2), np.float32)}), "invalid_argument"),
        (pack_message({}, {"points": np.full((4, 3), np.nan, np.float32)}), "invalid_argument"),
        (
            pack_message({"object_type": "fridge"}, {"points": np.zeros((4, 3), np.float32)}),
            "not_found",
        ),
        (b"x" * (2 << 20), "payload_too_large"),
    ]
    for payload, code in cases:
        assert err_of(raw_get(session, key, payload))["code"] == code
    e = err_of(
        raw_get(
            session,
            keys.sampler_key("classify"),
            pack_message({"classifiers": ["ajar"]}, {"latents": Z}),
        )
    )
    assert (e["code"], e["field"]) == ("invalid_argument", "classifiers.0")
    e = err_of(raw_get(session, key, good, attachment=b"not json"))
    assert e["code"] == "malformed_payload" and e["field"] == "attachment"
    (ok,) = raw_get(session, key, good)  # the node still serves
    assert ok.ok is not None


def test_client_raises_typed_errors(client: ZenohSamplerClient) -> None:
    with pytest.raises(SamplerError) as info:
        client.classify(Z[:5])
    assert info.value.code == "invalid_argument" and info.value.field == "latents"
    with pytest.raises(SamplerError) as info:
        client.guided(Z, ["ajar"])
    assert info.value.field == "guidance.0.classifier"


def test_zero_replies_is_an_error_not_silence(server: SamplerServer) -> None:
    with ZenohSamplerClient(endpoint(server), timeout=2, balance=False) as c:
        with pytest.raises(SamplerError) as info:
            c.query("dimsam/sampler/v1/no-such-op", b"")
        assert info.value.code == "not_ready" and "zero replies" in info.value.message


def test_token_in_the_attachment(server_factory: Any) -> None:
    srv = server_factory(api_token=TOKEN, http_enabled=False)
    with ZenohSamplerClient(endpoint(srv), timeout=10) as anon:
        anon.wait_ready(10)
        with pytest.raises(SamplerError) as info:
            anon.classify(Z)
        assert info.value.code == "unauthenticated"
    with ZenohSamplerClient(endpoint(srv), token="wrong", timeout=10) as bad:
        with pytest.raises(SamplerError):
            bad.models()
    with ZenohSamplerClient(endpoint(srv), token=TOKEN, timeout=10) as good:
        assert len(good.classify(Z).probabilities) == 4


def test_overload_replies_with_a_retry_hint_then_recovers(server_factory: Any) -> None:
    """A burst past max_queue gets `overloaded` error replies that say when to come back
    (the error encoding's retry_after_ms); clients honour it, all of them finish, and the
    queue is empty again after."""
    srv = server_factory(max_queue=1, batching=False, http_enabled=False)
    held = HeldOperation(srv, Operation.DIFFPUSH_BIDIRECTIONAL)
    ep = endpoint(srv)
    with ZenohSamplerClient(ep, timeout=60, seed=0) as c:
        c.wait_ready(10)
        first, second = (
            threading.Thread(target=lambda i=i: c.bidirectional(Z, Z, 2, seed=i, steps=2))
            for i in (100, 101)
        )
        first.start()
        assert held.entered.wait(30)  # the first holds the model thread
        second.start()
        batcher = srv.service.batcher
        assert batcher is not None
        deadline = time.monotonic() + 20
        while batcher.queue_depth < 1 and time.monotonic() < deadline:
            time.sleep(0.01)  # the second takes the one queue slot
        s = zenoh.open(client_config(ep))
        try:
            req = to_wire(c._request(Operation.DIFFPUSH_BIDIRECTIONAL, {"z1": Z, "zT": Z}))
            (reply,) = raw_get(s, keys.sampler_key("diffpush/bidirectional"), req)
            assert json.loads(reply.err.payload.to_bytes())["error"]["code"] == "overloaded"
            hint = keys.retry_after_from_encoding(str(reply.err.encoding))
            assert hint is not None and hint > 0
        finally:
            s.close()
        outs: list[Any] = []
        burst = [
            threading.Thread(
                target=lambda i=i: outs.append(c.bidirectional(Z, Z, 2, seed=i, steps=2))
            )
            for i in range(6)
        ]
        for t in burst:
            t.start()
        refused = srv.service.metrics.requests.labels(
            "diffpush/bidirectional", "zenoh", "overloaded"
        )
        deadline = time.monotonic() + 20
        while refused._value.get() < 3 and time.monotonic() < deadline:
            time.sleep(0.05)  # the burst is being turned away while the model is held
        held.release.set()
        for t in [first, second, *burst]:
            t.join(60)
        assert len(outs) == 6  # every one of the burst finished after backing off
        assert refused._value.get() >= 3 and c.stats.backoffs >= 2, c.stats
    assert batcher.queue_depth == 0
    with ZenohSamplerClient(ep, timeout=10) as after:
        assert after.forward(Z, seed=0, steps=2).z.shape == (1, DIMS.horizon, DIMS.d_z)


def test_client_mode_listens_nowhere_so_replicas_share_a_host(server_factory: Any) -> None:
    """Two client-mode replicas with the default listen setting on one host (the second used
    to fail binding tcp/127.0.0.1:7447), both reachable through the router."""
    from services.config import ServiceSettings
    from services.server import free_port
    from services.zenoh.node import zenoh_config

    assert ServiceSettings(zenoh_mode="client").zenoh_listen_endpoints == []
    assert ServiceSettings().zenoh_listen_endpoints == ["tcp/127.0.0.1:7447"]
    assert ServiceSettings(
        zenoh_mode="client", zenoh_listen=["tcp/127.0.0.1:1"]
    ).zenoh_listen_endpoints == ["tcp/127.0.0.1:1"]
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(zenoh_config("router", [ep], []))
    try:
        for i in range(2):
            server_factory(http_enabled=False, zenoh_mode="client", zenoh_listen=None,
                           zenoh_connect=[ep], replica_id=f"host-{i}")  # fmt: skip
        with ZenohSamplerClient(ep, timeout=10) as c:
            deadline = time.monotonic() + 10
            while len(c.replicas(refresh=True)) < 2 and time.monotonic() < deadline:
                time.sleep(0.1)
            assert c.replicas() == ["host-0", "host-1"]
    finally:
        router.close()


def test_pointcloud_in_latent_out(
    server: SamplerServer, session: zenoh.Session, client: ZenohSamplerClient
) -> None:
    got: list[LatentMessage] = []
    done = threading.Event()

    def on_latent(msg: LatentMessage) -> None:
        got.append(msg)
        done.set()

    client.subscribe_latents(on_latent, object_id="mw-1")
    pts = np.random.default_rng(1).random((64, 3)).astype(np.float32)
    # pub/sub drops what is sent before the subscriptions have propagated: resend, bounded
    deadline = time.monotonic() + 10
    while not done.is_set() and time.monotonic() < deadline:
        client.publish_observation(PointCloudObservation(object_id="mw-1", points=pts, stamp=1.5))
        done.wait(0.5)
    assert done.is_set(), "no latent published"
    msg = got[0]
    assert msg.object_id == "mw-1" and msg.stamp == 1.5 and msg.latent.shape == (DIMS.d_z,)
    direct = client.encode(pts).latents[0]
    np.testing.assert_allclose(msg.latent, direct, atol=1e-5)
    # a broken observation is dropped (counted), the node keeps going
    malformed = server.service.metrics.observations.labels("malformed_payload")
    deadline = time.monotonic() + 10
    while malformed._value.get() < 1 and time.monotonic() < deadline:
        session.put(keys.obs_key("mw-2"), b"junk")
        time.sleep(0.2)
    assert OPERATIONS[Operation.ENCODE]
    assert malformed._value.get() >= 1


def test_replicas_behind_a_router_share_the_load(server_factory: Any) -> None:
    """Two client-mode replicas behind a router-mode session; the client spreads concurrent
    calls (least outstanding first; tests/planner_client/clients/test_zenoh_failover.py has
    the slow-replica and fault cases)."""
    from services.server import free_port
    from services.zenoh.node import zenoh_config

    port = free_port()
    router = zenoh.open(zenoh_config("router", [f"tcp/127.0.0.1:{port}"], []))
    try:
        ep = [f"tcp/127.0.0.1:{port}"]
        reps = [
            server_factory(
                http_enabled=False,
                zenoh_mode="client",
                zenoh_listen=[],
                zenoh_connect=ep,
                replica_id=f"rep-{i}",
            )
            for i in range(2)
        ]
        with ZenohSamplerClient(ep[0], timeout=30) as c:
            deadline = time.monotonic() + 10
            while len(c.replicas(refresh=True)) < 2 and time.monotonic() < deadline:
                time.sleep(0.1)
            assert c.replicas() == ["rep-0", "rep-1"]
            with ThreadPoolExecutor(3) as pool:  # 3 at once: neither replica can take all
                outs = list(pool.map(lambda _: c.forward(Z, seed=5, steps=2), range(12)))
            for out in outs[1:]:
                # same model, same seed (batched rows agree to ~1e-3, tests/services/engine)
                np.testing.assert_allclose(out.z, outs[0].z, atol=5e-3)

        def served() -> list[float]:
            return [
                srv.service.metrics.requests.labels("diffpush/forward", "zenoh", "ok")._value.get()
                for srv in reps
            ]

        # a replica counts a request just after sending its reply, so under CPU load the
        # last count can trail the client's answer by a moment: wait for it, bounded
        deadline = time.monotonic() + 10
        while sum(served()) < 12 and time.monotonic() < deadline:
            time.sleep(0.05)
        counts = served()
        assert sum(counts) == 12 and min(counts) >= 3, counts
    finally:
        router.close()


def test_replica_key_helpers() -> None:
    assert keys.replica_sampler_key("r-1", "diffpush/forward") == (
        "dimsam/replicas/v1/r-1/sampler/diffpush/forward"
    )
    assert keys.replica_id_from_key(keys.replica_key("r-1")) == "r-1"
    for bad in ("dimsam/replicas/v1/r-1/sampler/encode", "other/r-1", "dimsam/replicas/v1/a*b"):
        with pytest.raises(ValueError):
            keys.replica_id_from_key(bad)
