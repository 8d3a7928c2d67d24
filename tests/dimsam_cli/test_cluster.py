"""`dimsam cluster up` as a user runs it: a process that starts a router and two replicas,
prints their endpoints, serves planners, and leaves nothing behind on SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

from planner_client.clients import ZenohSamplerClient


def test_cluster_up_serves_and_stops_cleanly(tmp_path) -> None:
    env = {**os.environ, "DIMSAM_WARMUP_BATCH_SIZES": "1"}
    cmd = [sys.executable, "-m", "dimsam_cli.main", "cluster", "up", "--replicas", "2",
           "--random-init", "--d-z", "32", "--json", "--log-dir", str(tmp_path)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # the one JSON line, printed once every replica is ready
        assert line, proc.stderr.read().decode() if proc.stderr else "no output"
        info = json.loads(line)
        ids = [r["id"] for r in info["replicas"]]
        assert ids == ["replica-0", "replica-1"] and info["router"] == info["connect"]
        pids = [r["pid"] for r in info["replicas"]]
        with ZenohSamplerClient(info["connect"], timeout=20) as c:
            deadline = time.monotonic() + 10
            while len(c.replicas(refresh=True)) < 2 and time.monotonic() < deadline:
                time.sleep(0.1)
            assert c.replicas() == ids
            out = c.forward(np.zeros(32, np.float32), seed=0, steps=2)
            assert out.z.shape[-1] == 32
        assert sorted(p.name for p in tmp_path.iterdir()) == ["replica-0.log", "replica-1.log"]
    finally:
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(60)
    assert rc == 0, proc.stderr.read().decode() if proc.stderr else rc
    for pid in pids:  # the replicas went with it (reaped by the cluster process)
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        raise AssertionError(f"replica pid {pid} still running")


def test_bench_cluster_and_cluster_up_are_registered() -> None:
    from typer.testing import CliRunner

    from dimsam_cli.main import app

    runner = CliRunner()
    for args, option in ((["bench", "cluster"], "--planners"), (["cluster", "up"], "--replicas")):
        result = runner.invoke(app, [*args, "--help"])
        assert result.exit_code == 0 and option in result.output, result.output
