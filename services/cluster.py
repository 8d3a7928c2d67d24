"""A local sampler cluster on loopback: a Zenoh router session and N `dimsam serve` replicas.

``LocalCluster(ClusterConfig(replicas=2)).start()`` opens a router-mode session in this
process (``zenohd`` is not needed: the Python package routes too) and starts each replica
as its own process in client mode connected to it, with a distinct replica id and either no
HTTP or its own free port; ``start`` returns once every replica's liveliness token is seen.
Planners connect to ``cluster.endpoint``. The fault hooks (``kill``, ``pause``, ``resume``,
``restart_replica``, ``restart_router``) are what the failover tests and
``dimsam bench cluster`` use; ``stop`` ends everything. ``dimsam cluster up`` is the CLI.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import zenoh

from services.zenoh.config import zenoh_config
from shared_schemas import keys

log = logging.getLogger("dimsam.cluster")


@dataclass(frozen=True)
class ClusterConfig:
    """What ``LocalCluster`` starts; the defaults are `dimsam cluster up`'s."""

    replicas: int = 2
    # True: a router session in this process; False: replicas join `connect` (a router
    # already running, e.g. zenohd on another host)
    router: bool = True
    connect: str | None = None
    host: str = "127.0.0.1"
    router_port: int = 0  # 0: a free port
    http: bool = False  # each replica also serves HTTP on its own free port
    replica_prefix: str = "replica"
    threads: int = 1  # torch threads per replica (1 is steady on shared cores)
    # more `dimsam serve` options, e.g. ("--random-init", "--d-z", "32") for an untrained bundle
    serve_args: tuple[str, ...] = ()
    env: Mapping[str, str] = field(default_factory=dict)  # extra DIMSAM_* settings
    log_dir: Path | None = None
    startup_timeout_s: float = 180.0
    stop_timeout_s: float = 15.0

    def __post_init__(self) -> None:
        if self.replicas < 1:
            raise ValueError("replicas must be >= 1")
        if not self.router and not self.connect:
            raise ValueError("without a router of its own the cluster needs `connect`")


@dataclass
class Replica:
    """One `dimsam serve` process of the cluster."""

    replica_id: str
    http_url: str | None
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


def free_port(host: str = "127.0.0.1") -> int:
    """An ephemeral port that was free a moment ago (services.server has the same; this
    module stays clear of its uvicorn and torch imports)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _die_with_parent() -> None:
    # Linux: a replica whose cluster process is killed outright (SIGKILL) goes too, instead
    # of serving on as an orphan nobody stops.
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class LocalCluster:
    def __init__(self, config: ClusterConfig | None = None) -> None:
        self.config = config or ClusterConfig()
        c = self.config
        port = c.router_port or free_port(c.host)
        self.endpoint = f"tcp/{c.host}:{port}" if c.router else str(c.connect)
        self.log_dir = c.log_dir or Path(tempfile.mkdtemp(prefix="dimsam-cluster-"))
        self.router: zenoh.Session | None = None
        self.replicas = [
            Replica(
                f"{c.replica_prefix}-{i}",
                f"http://{c.host}:{free_port(c.host)}" if c.http else None,
                self.log_dir / f"{c.replica_prefix}-{i}.log",
            )
            for i in range(c.replicas)
        ]
        # a session of our own that watches the replicas' liveliness tokens
        self._watch: zenoh.Session | None = None
        self._spawner: ThreadPoolExecutor | None = None

    # --- lifecycle --------------------------------------------------------------------------

    def start(self, wait: bool = True) -> LocalCluster:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        try:
            if self.config.router:
                self.start_router()
            for rep in self.replicas:
                self._spawn(rep)
            if wait:
                self.wait_ready()
        except BaseException:
            self.stop()
            raise
        return self

    def start_router(self) -> None:
        conf = zenoh_config("router", [self.endpoint], [])
        # the port was free a moment ago; a restart may find it in TIME_WAIT briefly
        deadline = time.monotonic() + 10
        while True:
            try:
                self.router = zenoh.open(conf)
                return
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)

    def _command(self, rep: Replica) -> list[str]:
        c = self.config
        cmd = [sys.executable, "-m", "dimsam_cli.main", "serve", "--zenoh-mode", "client",
               "--zenoh-connect", self.endpoint, "--replica-id", rep.replica_id,
               "--threads", str(c.threads), "--log-level", "warning"]  # fmt: skip
        if rep.http_url is None:
            cmd.append("--no-http")
        else:
            host, port = rep.http_url.removeprefix("http://").rsplit(":", 1)
            cmd += ["--host", host, "--port", port]
        return cmd + list(c.serve_args)

    def _spawn(self, rep: Replica) -> None:
        # PR_SET_PDEATHSIG fires when the *thread* that forked the child ends, so every
        # replica is forked by the one spawner thread that lives as long as the cluster: a
        # replica restarted from a short-lived thread died with that thread
        if self._spawner is None:
            self._spawner = ThreadPoolExecutor(1, thread_name_prefix="dimsam-cluster-spawn")
        self._spawner.submit(self._popen, rep).result()
        assert rep.proc is not None
        log.info("replica %s: pid %d, log %s", rep.replica_id, rep.proc.pid, rep.log_path)

    def _popen(self, rep: Replica) -> None:
        env = {**os.environ, **self.config.env}
        with rep.log_path.open("ab") as logf:
            rep.proc = subprocess.Popen(
                self._command(rep),
                stdout=logf,
                stderr=subprocess.STDOUT,
                env=env,
                preexec_fn=_die_with_parent if sys.platform == "linux" else None,
            )

    def ready_ids(self, timeout: float = 1.0) -> list[str]:
        """The replicas whose liveliness tokens are visible from the router now."""
        if self._watch is None:
            self._watch = zenoh.open(zenoh_config("client", [], [self.endpoint]))
        return sorted(keys.live_replica_ids(self._watch, timeout))

    def wait_ready(self, ids: list[str] | None = None, timeout: float | None = None) -> None:
        """Until every replica (or those of ``ids``) announced itself; RuntimeError with the
        log's tail if one exits or the wait runs out."""
        want = set(ids if ids is not None else [r.replica_id for r in self.replicas])
        limit = self.config.startup_timeout_s if timeout is None else timeout
        deadline = time.monotonic() + limit
        while True:
            for rep in self.replicas:
                if rep.replica_id in want and not rep.alive:
                    raise RuntimeError(self._why(rep, "exited"))
            if want <= set(self.ready_ids(timeout=1.0)):
                return
            if time.monotonic() > deadline:
                missing = sorted(want - set(self.ready_ids()))
                rep = next(r for r in self.replicas if r.replica_id == missing[0])
                raise RuntimeError(self._why(rep, f"not ready after {limit:.0f} s"))
            time.sleep(0.2)

    def _why(self, rep: Replica, what: str) -> str:
        tail = rep.log_path.read_text(errors="replace")[-2000:] if rep.log_path.exists() else ""
        return f"replica {rep.replica_id} {what}; see {rep.log_path}:\n{tail}"

    def stop(self) -> None:
        """SIGTERM every replica (a graceful stop), SIGKILL what outlives stop_timeout_s,
        then close the router."""
        for rep in self.replicas:
            if rep.alive:
                assert rep.proc is not None
                os.kill(rep.proc.pid, signal.SIGCONT)  # a paused replica cannot act on TERM
                rep.proc.terminate()
        deadline = time.monotonic() + self.config.stop_timeout_s
        for rep in self.replicas:
            if rep.proc is None:
                continue
            try:
                rep.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                rep.proc.kill()
                rep.proc.wait(5)
        for s in (self._watch, self.router):
            if s is not None:
                s.close()
        self._watch = self.router = None
        if self._spawner is not None:
            self._spawner.shutdown()
            self._spawner = None

    def __enter__(self) -> LocalCluster:
        return self.start()

    def __exit__(
        self, tp: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    # --- faults -----------------------------------------------------------------------------

    def replica(self, which: int | str) -> Replica:
        if isinstance(which, int):
            return self.replicas[which]
        return next(r for r in self.replicas if r.replica_id == which)

    def _signal(self, which: int | str, sig: signal.Signals) -> Replica:
        rep = self.replica(which)
        if not rep.alive:
            raise RuntimeError(f"replica {rep.replica_id} is not running")
        assert rep.proc is not None
        os.kill(rep.proc.pid, sig)
        return rep

    def kill(self, which: int | str) -> None:
        """SIGKILL: the replica dies without a word (its liveliness token goes with it)."""
        rep = self._signal(which, signal.SIGKILL)
        assert rep.proc is not None
        rep.proc.wait(10)

    def pause(self, which: int | str) -> None:
        """SIGSTOP: hung, not dead (its connection and token stay up until Zenoh's lease)."""
        self._signal(which, signal.SIGSTOP)

    def resume(self, which: int | str) -> None:
        self._signal(which, signal.SIGCONT)

    def restart_replica(self, which: int | str, wait: bool = True) -> None:
        """Start a stopped (or killed) replica again, under the same id."""
        rep = self.replica(which)
        if rep.alive:
            assert rep.proc is not None
            os.kill(rep.proc.pid, signal.SIGCONT)
            rep.proc.terminate()
            rep.proc.wait(self.config.stop_timeout_s)
        self._spawn(rep)
        if wait:
            self.wait_ready([rep.replica_id])

    def restart_router(self, down_s: float = 0.5) -> None:
        """Close the router session and open it again on the same endpoint after ``down_s``;
        replicas and planners reconnect by themselves."""
        if not self.config.router:
            raise RuntimeError("this cluster uses a router it did not start")
        if self._watch is not None:
            self._watch.close()
            self._watch = None
        if self.router is not None:
            self.router.close()
            self.router = None
        time.sleep(down_s)
        self.start_router()

    def describe(self) -> dict[str, Any]:
        """Endpoints and processes, as `dimsam cluster up` prints them."""
        return {
            "router": self.endpoint if self.config.router else None,
            "connect": self.endpoint,
            "replicas": [
                {"id": r.replica_id, "pid": r.pid, "http": r.http_url, "log": str(r.log_path)}
                for r in self.replicas
            ],
        }
