"""`dimsam serve` as a real subprocess: ready, serving both transports, clean shutdown."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from planner_client.clients import HttpSamplerClient, ZenohSamplerClient
from services.server import free_port

ROOT = Path(__file__).resolve().parents[3]


def test_serve_random_init_end_to_end(tmp_path: Path) -> None:
    http_port, zenoh_port = free_port(), free_port()
    token = "cli-token"
    (tmp_path / "token").write_text(token + "\n")
    cmd = [
        sys.executable,
        "-m",
        "dimsam_cli.main",
        "serve",
        "--random-init",
        "--d-z",
        "16",
        "--port",
        str(http_port),
        "--zenoh-listen",
        f"tcp/127.0.0.1:{zenoh_port}",
        "--token-file",
        str(tmp_path / "token"),
        "--log-level",
        "warning",
        "--threads",
        "1",
    ]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        with HttpSamplerClient(f"http://127.0.0.1:{http_port}", token=token, timeout=10) as h:
            deadline = time.monotonic() + 120
            while True:
                assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
                try:
                    h.wait_ready(timeout=1)
                    break
                except Exception:
                    assert time.monotonic() < deadline, "server never became ready"
            assert h.models().dims.d_z == 16
            z = np.zeros(16, np.float32)
            a = h.forward(z, num_samples=2, seed=1, steps=2)
        with ZenohSamplerClient(f"tcp/127.0.0.1:{zenoh_port}", token=token, timeout=10) as zc:
            zc.wait_ready(10)
            b = zc.forward(z, num_samples=2, seed=1, steps=2)
        np.testing.assert_array_equal(a.z, b.z)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert proc.returncode == 0, proc.stdout.read() if proc.stdout else ""


def test_serve_without_checkpoint_is_a_clear_error(tmp_path: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "dimsam_cli.main", "serve", "--checkpoints", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "--random-init" in r.stderr
