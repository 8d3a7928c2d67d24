"""The sampler service in its own process on loopback, for commands that plan against a
service without being given one (`dimsam plan`, `dimsam demo`): started, waited for until
ready, and stopped however the block ends."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

STARTUP_TIMEOUT_S = 180.0  # loading and warming the models on a busy 2-core machine
PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _dies_with_parent() -> None:
    """Run in the child before exec (Linux): it is sent SIGTERM when the thread that started
    it ends, however that ends. A Table III run killed by the OOM killer (SIGKILL, no
    `finally`) left its service running and holding a core."""
    import ctypes
    import signal

    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))


@dataclass(frozen=True)
class LocalService:
    http: str  # http://127.0.0.1:PORT
    zenoh: str  # zenoh/tcp/127.0.0.1:PORT (the form --service takes)
    log_path: Path
    pid: int


@contextmanager
def local_service(
    checkpoints: Path | None = None,
    log_path: Path | None = None,
    startup_timeout_s: float = STARTUP_TIMEOUT_S,
    threads: int = 1,
) -> Iterator[LocalService]:
    """`dimsam serve` on free loopback ports (HTTP and a Zenoh listener); yields once the
    service reports ready, terminates it on exit (RuntimeError with its log's tail if it
    dies or never gets ready). `threads`: the service's torch threads; the planner shares
    the machine, and two torch threads on cores another process keeps busy ran guided
    requests about 30x slower than one (23 s against 0.6-0.9 s for 8 DDIM-50 candidates)."""
    from planner_client.clients import HttpSamplerClient
    from services.server import free_port

    http_port, zenoh_port = free_port(), free_port()
    if log_path is None:
        log_path = Path(tempfile.mkdtemp(prefix="dimsam-service-")) / "service.log"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "dimsam_cli.main", "serve", "--port", str(http_port),
           "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}", "--log-level", "warning",
           "--threads", str(threads)]  # fmt: skip
    if checkpoints is not None:
        cmd += ["--checkpoints", str(checkpoints)]
    env = {k: v for k, v in os.environ.items() if k != "DIMSAM_API_TOKEN"}
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
            preexec_fn=_dies_with_parent if sys.platform.startswith("linux") else None,
        )  # fmt: skip
    try:
        http = HttpSamplerClient(f"http://127.0.0.1:{http_port}", timeout=60.0)
        deadline = time.monotonic() + startup_timeout_s
        ready = False
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                http.wait_ready(timeout=2.0)
                ready = True
                break
            except Exception:  # noqa: BLE001 - not up yet; the loop bounds the wait
                continue
        http.close()
        if not ready:
            why = (
                f"exited with {proc.returncode}"
                if proc.poll() is not None
                else f"not ready after {startup_timeout_s:.0f} s"
            )
            raise RuntimeError(
                f"sampler service {why}; see {log_path}:\n" + log_path.read_text()[-2000:]
            )
        yield LocalService(
            f"http://127.0.0.1:{http_port}", f"zenoh/tcp/127.0.0.1:{zenoh_port}", log_path,
            proc.pid,
        )  # fmt: skip
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
