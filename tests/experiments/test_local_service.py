"""experiments/local_service.py: the service a command starts for itself does not outlive it."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("torch")

# starts the service, prints its pid, then dies as the OOM killer kills: no `finally` runs
_KILLED = """
import os, signal
from experiments.local_service import local_service
with local_service() as svc:
    print(svc.pid, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
"""


def _alive(pid: int) -> bool:
    stat = Path(f"/proc/{pid}/stat")
    try:
        return stat.read_text().split(")")[-1].split()[0] != "Z"  # a zombie has exited
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signal")
def test_the_service_stops_when_the_command_that_started_it_is_killed() -> None:
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run(
        [sys.executable, "-c", _KILLED], cwd=root, capture_output=True, text=True, timeout=240
    )
    assert out.returncode == -9, out.stderr[-2000:]
    pid = int(out.stdout.split()[-1])
    deadline = time.monotonic() + 20
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _alive(pid), f"service {pid} outlived the command that started it"
