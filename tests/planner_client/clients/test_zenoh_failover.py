"""The Zenoh client's failover and balancing against real replicas behind a router.

Replica processes (`dimsam serve`, started by services.cluster.LocalCluster) for the faults
that need a process (SIGKILL, SIGSTOP); in-process servers, client mode behind an in-process
router session, where a fault can be made without one (a slow replica, a restarted replica,
a restarted router)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import pytest
import zenoh

from planner_client.clients import SamplerError, ZenohSamplerClient
from planner_client.clients.zenoh_client import FailoverPolicy
from services.batching import Overloaded
from services.cluster import ClusterConfig, LocalCluster
from services.server import SamplerServer, free_port
from services.zenoh.node import zenoh_config
from shared_schemas import Operation
from tests.service_fixtures import DIMS, HeldOperation, make_settings

Z = np.random.default_rng(0).normal(size=DIMS.d_z).astype(np.float32)
# seeded samples agree across replicas and batchings to this (tests/services/engine)
ATOL = 5e-3
CLUSTER_ENV = {"DIMSAM_WARMUP_BATCH_SIZES": "1", "DIMSAM_MAX_DELAY_MS": "2"}


@pytest.fixture(scope="module")
def processes() -> Iterator[LocalCluster]:
    """Two replica processes behind a router (`cluster` restores them before each test)."""
    config = ClusterConfig(
        replicas=2, serve_args=("--random-init", "--d-z", str(DIMS.d_z)), env=CLUSTER_ENV
    )
    with LocalCluster(config) as c:
        yield c


@pytest.fixture
def cluster(processes: LocalCluster) -> LocalCluster:
    """The module's cluster with both replicas running (a failed test may have left one
    killed or paused)."""
    cluster = processes
    for rep in cluster.replicas:
        if rep.alive:
            cluster.resume(rep.replica_id)
        else:
            cluster.restart_replica(rep.replica_id)
    cluster.wait_ready()
    return cluster


def _client(endpoint: str, want: int = 2, **kw: Any) -> ZenohSamplerClient:
    """A client that has discovered `want` replicas (bounded wait)."""
    c = ZenohSamplerClient(endpoint, **kw)
    deadline = time.monotonic() + 20
    while len(c.replicas(refresh=True)) < want and time.monotonic() < deadline:
        time.sleep(0.1)
    return c


def test_sigkill_one_of_two_under_load_loses_nothing(cluster: LocalCluster) -> None:
    """320 seeded requests from 8 threads; one replica is SIGKILLed after about 60 of them."""
    deadline_s = 10.0
    with _client(cluster.endpoint, timeout=deadline_s, seed=0) as c:
        assert c.replicas() == ["replica-0", "replica-1"]
        reference = {s: c.forward(Z, seed=s, steps=2) for s in range(8)}
        done: list[tuple[int, int, float]] = []  # (request, seed, seconds)
        results: dict[int, Any] = {}
        lock = threading.Lock()
        started = threading.Event()

        def one(i: int) -> None:
            t0 = time.monotonic()
            out = c.forward(Z, seed=i % 8, steps=2)
            with lock:
                assert i not in results, f"request {i} answered twice"
                results[i] = out
                done.append((i, i % 8, time.monotonic() - t0))
                if len(done) >= 60:
                    started.set()

        with ThreadPoolExecutor(8) as pool:
            futures = [pool.submit(one, i) for i in range(320)]
            assert started.wait(60)
            cluster.kill("replica-0")
            for f in futures:
                f.result(timeout=60)  # every call returns (a SamplerError would raise here)
        assert sorted(results) == list(range(320))
        for i, seed, _ in done:
            np.testing.assert_allclose(results[i].z, reference[seed].z, atol=ATOL)
        worst = max(s for *_, s in done)
        assert worst < deadline_s, worst
        # the kill was seen (a cancelled or unroutable attempt), and nothing waited it out
        assert c.stats.vanished + c.stats.zero_replies >= 1, c.stats
        assert c.stats.hung == 0, c.stats
        assert c.replicas() == ["replica-1"]
        print(f"slowest of 320 with a SIGKILL: {worst:.3f} s; {c.stats}")


def test_sigstop_replica_is_skipped_after_its_deadline(cluster: LocalCluster) -> None:
    """A hung replica (SIGSTOP, connection and token still up): its attempts time out after
    attempt_timeout_s, go to the other replica, and it is marked unhealthy."""
    policy = FailoverPolicy(attempt_timeout_s=1.0, unhealthy_s=30.0)
    with _client(cluster.endpoint, timeout=8.0, policy=policy, seed=1) as c:
        cluster.pause("replica-1")
        try:
            times: list[float] = []

            def one(s: int) -> None:
                t0 = time.monotonic()
                c.forward(Z, seed=s, steps=2)
                times.append(time.monotonic() - t0)

            # 4 at once: unknown latencies and least outstanding send some to replica-1
            with ThreadPoolExecutor(4) as pool:
                list(pool.map(one, range(4)))
            served_after = []
            for s in range(6):
                c.forward(Z, seed=s, steps=2)
                served_after.append(c.last_reply_meta["replica"])
        finally:
            cluster.resume("replica-1")
        assert c.stats.hung >= 1, c.stats
        assert c.unhealthy() == ["replica-1"]
        assert served_after == ["replica-0"] * 6  # skipped while unhealthy
        assert max(times) < 8.0 and max(times) >= 1.0, times


# --- in-process replicas behind an in-process router ----------------------------------------


class Router:
    """A router-mode session on a fixed loopback port that can be restarted."""

    def __init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.session: zenoh.Session | None = None
        self.open()

    def open(self) -> None:
        self.session = zenoh.open(zenoh_config("router", [self.endpoint], []))

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None


@pytest.fixture
def router() -> Iterator[Router]:
    r = Router()
    yield r
    r.close()


Spawn = Callable[..., SamplerServer]


@pytest.fixture
def spawn(router: Router) -> Iterator[Spawn]:
    """In-process replicas in client mode behind `router`, stopped after the test."""
    started: list[SamplerServer] = []

    def make(rid: str, **kw: Any) -> SamplerServer:
        settings = make_settings(
            http_enabled=False,
            zenoh_mode="client",
            zenoh_listen=None,  # client mode: listens nowhere unless told
            zenoh_connect=[router.endpoint],
            replica_id=rid,
            **kw,
        )
        srv = SamplerServer(settings).start()
        started.append(srv)
        return srv

    yield make
    for srv in started:
        if srv.service.batcher is not None and srv.zenoh is not None:
            srv.stop()


def _served(srv: SamplerServer, op: str = "diffpush/forward") -> float:
    return float(srv.service.metrics.requests.labels(op, "zenoh", "ok")._value.get())


def test_a_slow_replica_gets_less_work(router: Router, spawn: Spawn) -> None:
    fast, slow = spawn("fast"), spawn("slow", batching=False)
    real = slow.service.engine.execute

    def sluggish(op: Any, reqs: Any) -> Any:
        time.sleep(0.15)  # 150 ms more per forward pass
        return real(op, reqs)

    slow.service.engine.execute = sluggish
    with _client(router.endpoint, timeout=30, seed=2) as c:
        assert c.replicas() == ["fast", "slow"]
        with ThreadPoolExecutor(4) as pool:
            list(pool.map(lambda s: c.forward(Z, seed=s, steps=2), range(120)))
    deadline = time.monotonic() + 10  # a replica counts just after replying
    while _served(fast) + _served(slow) < 120 and time.monotonic() < deadline:
        time.sleep(0.05)
    n_fast, n_slow = _served(fast), _served(slow)
    assert n_fast + n_slow == 120
    # round robin would give each 60; odds of 1 / expected wait send most to the fast one
    # (about 1 in 10 to the slow one on a quiet machine; less contrast under CPU load)
    assert n_slow <= 30, (n_fast, n_slow)
    print(f"fast {n_fast:.0f}, slow {n_slow:.0f}")


def test_only_replica_restarted_mid_sequence(router: Router, spawn: Spawn) -> None:
    """A planner's stand-in stream sequence (encode, guided pushes, classify, collision) while
    its only replica stops and a new one with the same id starts a second later."""
    first = spawn("solo")
    restarted: list[SamplerServer] = []

    def restart() -> None:
        time.sleep(0.5)
        first.stop()
        time.sleep(1.0)
        restarted.append(spawn("solo"))

    cloud = np.random.default_rng(3).random((64, 3)).astype(np.float32)
    with _client(router.endpoint, timeout=30, seed=3, want=1) as c:
        expected = c.guided(Z, [("fully_closed", 1.0)], 4, seed=11, steps=2)
        t = threading.Thread(target=restart)
        t.start()
        t_end = time.monotonic() + 4.0  # the loop runs across the restart
        cap = time.monotonic() + 40.0
        steps = 0
        while (time.monotonic() < t_end or not restarted) and time.monotonic() < cap:
            (z,) = c.encode(cloud).latents
            pushes = c.guided(z, [("fully_closed", 1.0)], 4, seed=11, steps=2)
            c.classify(pushes.z[:, -1])
            c.collision(z, [0.5, 0.0, 0.3, 0.0], [0.1, 0.1, 0.1])
            steps += 1
        t.join(30)
        again = c.guided(Z, [("fully_closed", 1.0)], 4, seed=11, steps=2)
        assert c.last_reply_meta["replica"] == "solo"
    # the new replica is the same model (random_seed 0): the seeded answer is unchanged
    np.testing.assert_allclose(again.z, expected.z, atol=ATOL)
    assert steps >= 1 and restarted and _served(restarted[0], "classify") >= 1
    assert c.stats.retries >= 1, c.stats
    print(f"{steps} stream steps across the restart; {c.stats}")


def test_router_restart_needs_no_manual_step(router: Router, spawn: Spawn) -> None:
    reps = [spawn(f"r{i}") for i in range(2)]
    with _client(router.endpoint, timeout=20, seed=4) as c:
        before = c.forward(Z, seed=9, steps=2)
        router.close()
        t0 = time.monotonic()
        result: list[Any] = []
        # a call made while the router is down waits for it, within its deadline
        caller = threading.Thread(target=lambda: result.append(c.forward(Z, seed=9, steps=2)))
        caller.start()
        time.sleep(1.0)
        router.open()
        caller.join(20)
        assert result, "the call made during the outage did not finish"
        np.testing.assert_allclose(result[0].z, before.z, atol=ATOL)
        print(f"answered {time.monotonic() - t0:.2f} s after the router went down")
        deadline = time.monotonic() + 15
        while len(c.replicas()) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert c.replicas() == ["r0", "r1"]  # both replicas are back, found by liveliness
        for s in range(4):
            c.forward(Z, seed=s, steps=2)
    deadline = time.monotonic() + 10  # a replica counts just after replying
    while sum(_served(r) for r in reps) < 6 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert sum(_served(r) for r in reps) == 6


def test_a_non_retryable_error_is_raised_at_once(router: Router, spawn: Spawn) -> None:
    spawn("strict")
    with _client(router.endpoint, timeout=20, want=1) as c:
        t0 = time.monotonic()
        with pytest.raises(SamplerError) as info:
            c.forward(Z, object_type="fridge")
        assert info.value.code == "not_found" and time.monotonic() - t0 < 5
        assert c.stats.retries == 0


def test_unseeded_requests_are_seeded_once_so_a_retry_cannot_change_them(
    router: Router, spawn: Spawn
) -> None:
    """An `overloaded` reply is retried after its hint (0.6 s here, not the 0.25 s default)
    with the seed the client drew for the first attempt."""
    srv = spawn("seeds")
    seen: list[tuple[int, float]] = []
    real = srv.service.submit

    def submit(op: Operation, req: Any, timeout: Any = None) -> Any:
        seen.append((req.seed, time.monotonic()))
        if len(seen) == 1:
            raise Overloaded(1, 0.6)
        return real(op, req, timeout)

    srv.service.submit = submit
    with _client(router.endpoint, timeout=20, want=1) as c:
        out = c.forward(Z, steps=2)  # no seed given
    (seed0, t0), (seed1, t1) = seen
    assert seed0 is not None and seed0 == seed1 == out.seed
    assert t1 - t0 >= 0.55, t1 - t0
    assert c.stats.backoffs == 1 and c.stats.retries == 1


def test_a_deleted_token_cancels_the_queries_in_flight_to_it(router: Router, spawn: Spawn) -> None:
    """The liveliness path alone: replica `a` holds a query (its model thread is busy) and
    then withdraws its token while its queryables stay up, so Zenoh never ends that query by
    itself; the client cancels it and resends to `b` at once, not after the 10 s attempt
    timeout nor the 30 s deadline."""
    a = spawn("a")
    held = HeldOperation(a, Operation.DIFFPUSH_FORWARD)
    try:
        with _client(router.endpoint, timeout=30, seed=6, want=1) as c:
            got: list[Any] = []
            caller = threading.Thread(target=lambda: got.append(c.forward(Z, seed=3, steps=2)))
            caller.start()
            assert held.entered.wait(20)  # the call is in flight on `a`
            spawn("b")
            deadline = time.monotonic() + 20
            while c.replicas() != ["a", "b"] and time.monotonic() < deadline:
                time.sleep(0.05)
            assert c.replicas() == ["a", "b"]
            assert a.zenoh is not None and a.zenoh._token is not None
            t0 = time.monotonic()
            a.zenoh._token.undeclare()
            caller.join(20)
            took = time.monotonic() - t0
            assert got and c.last_reply_meta["replica"] == "b"
            assert took < 2.0, took
            assert c.stats.vanished == 1 and c.stats.hung == 0, c.stats
            print(f"resent to b {took * 1e3:.0f} ms after a's token was deleted")
    finally:
        held.release.set()


def test_a_deletion_during_rediscovery_is_not_undone_by_the_stale_answer() -> None:
    """A token deleted while a liveliness get is under way stays deleted, though the get's
    answer (older than the deletion) still lists it; a put during the get stays too."""
    from types import SimpleNamespace

    from shared_schemas import keys

    def sample(rid: str, put: bool) -> Any:
        kind = zenoh.SampleKind.PUT if put else zenoh.SampleKind.DELETE
        return SimpleNamespace(key_expr=keys.replica_key(rid), kind=kind)

    class FakeLiveliness:
        callback: Any = None

        def declare_subscriber(self, key: str, callback: Any, history: bool) -> Any:
            FakeLiveliness.callback = callback
            return SimpleNamespace(undeclare=lambda: None)

        def get(self, key: str, timeout: float) -> list[Any]:
            stale = [SimpleNamespace(ok=SimpleNamespace(key_expr=keys.replica_key(r)))
                     for r in ("a", "b")]  # fmt: skip
            FakeLiveliness.callback(sample("a", put=False))  # while the get is out
            FakeLiveliness.callback(sample("c", put=True))
            return stale

    fake = SimpleNamespace(liveliness=FakeLiveliness)
    c = ZenohSamplerClient(session=fake)  # type: ignore[arg-type]
    FakeLiveliness.callback(sample("a", put=True))
    FakeLiveliness.callback(sample("b", put=True))
    assert c.replicas() == ["a", "b"]
    assert c.replicas(refresh=True) == ["b", "c"]
    c.close()
