"""Sampler benchmark: the models per component (reference vs fast backend, in process), then
the service: latency / throughput, HTTP vs Zenoh, batching on vs off.

The component figures are experiments/bench_components.py. For each batching mode a real
server runs in a subprocess (``dimsam serve``); this process drives it with N concurrent
clients (threads), each sending single-trajectory DiffPush forward requests (DDIM, ``steps``)
for ``duration_s``. Then:

- transport overhead: a 32-sample bidirectional request, client latency vs the model time the
  server reports (``Server-Timing`` over HTTP, the reply attachment over Zenoh). Overhead is
  split into the batcher's fill wait (``queue``) and the rest (transport: encode, send,
  parse, reply), each as a share of the model's own time;
- the machine's matmul ceiling (GFLOP/s of a large fp32 matmul, same torch threads) vs what
  the model achieves (FLOPs counted with torch's FlopCounterMode on the same bundle).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from experiments.closed_loop_load import closed_loop, percentiles_ms
from planner_client.clients import HttpSamplerClient, SamplerError, ZenohSamplerClient
from planner_client.clients.zenoh_client import client_config

REPO = Path(__file__).resolve().parents[1]


@dataclass
class BenchConfig:
    steps: int = 10
    duration_s: float = 3.0
    concurrency: list[int] = field(default_factory=lambda: [1, 4, 16, 64])
    transports: list[str] = field(default_factory=lambda: ["http", "zenoh"])
    batching: list[bool] = field(default_factory=lambda: [True, False])
    checkpoints: str | None = None
    random_init: bool = False
    max_batch: int = 64
    max_delay_ms: float = 10.0
    overhead_reps: int = 10
    threads: int | None = None
    components: bool = True  # per-component figures, reference vs fast backend, in process
    component_reps: int = 10
    service: bool = True  # the server load points and transport overhead
    device: str = "cpu"  # of the in-process component figures (the server: cpu)


def _free_port() -> int:
    from services.server import free_port

    return free_port()


class ServerProcess:
    """`dimsam serve` in a subprocess on ephemeral loopback ports."""

    def __init__(self, cfg: BenchConfig, batching: bool) -> None:
        self.http_port, self.zenoh_port = _free_port(), _free_port()
        cmd = [
            sys.executable,
            "-m",
            "dimsam_cli.main",
            "serve",
            "--port",
            str(self.http_port),
            "--zenoh-listen",
            f"tcp/127.0.0.1:{self.zenoh_port}",
            "--log-level",
            "warning",
            "--max-batch",
            str(cfg.max_batch),
            "--max-delay-ms",
            str(cfg.max_delay_ms),
            "--max-queue",
            "1024",
            "--replica-id",
            f"bench-{os.getpid()}",
        ]
        if cfg.random_init:
            cmd += ["--random-init", "--size", "default"]
        elif cfg.checkpoints:
            cmd += ["--checkpoints", cfg.checkpoints]
        if not batching:
            cmd.append("--no-batching")
        if cfg.threads:
            cmd += ["--threads", str(cfg.threads)]
        self.proc = subprocess.Popen(
            cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        self.url = f"http://127.0.0.1:{self.http_port}"
        self.zenoh = f"tcp/127.0.0.1:{self.zenoh_port}"

    def wait_ready(self, timeout: float = 600.0) -> None:
        deadline = time.monotonic() + timeout
        with HttpSamplerClient(self.url, timeout=5) as c:
            while time.monotonic() < deadline:
                if self.proc.poll() is not None:
                    err = self.proc.stderr.read() if self.proc.stderr else ""
                    raise RuntimeError(f"server exited ({self.proc.returncode}): {err[-2000:]}")
                try:
                    c.wait_ready(timeout=2)
                    return
                except SamplerError:
                    continue
        raise RuntimeError("server did not become ready")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def _batch_counters(url: str) -> tuple[float, float]:
    """(rows, batches) of diffpush/forward so far, from the server's /metrics."""
    import httpx

    text = httpx.get(url + "/metrics", timeout=30).text
    vals = {"sum": 0.0, "count": 0.0}
    for line in text.splitlines():
        for kind in vals:
            if line.startswith(f'dimsam_batch_rows_{kind}{{operation="diffpush/forward"}}'):
                vals[kind] = float(line.split()[-1])
    return vals["sum"], vals["count"]


def load_point(
    make_client: Any, n: int, duration: float, steps: int, z: np.ndarray, seed0: int
) -> dict[str, Any]:
    """n closed-loop clients for ``duration`` s; throughput counts completed requests."""
    clients = [make_client() for _ in range(n)]

    def request(i: int, c: Any, k: int) -> None:
        c.forward(z, num_samples=1, seed=seed0 + 1000 * i + k, steps=steps, sampler="ddim")

    run = closed_loop(clients, duration, request)
    for c in clients:
        c.close()
    return {
        "clients": n,
        "requests": len(run.latencies_s),
        "errors": len(run.errors),
        "error_samples": run.errors[:3],
        "throughput_rps": run.throughput_rps,
        "seconds": run.seconds,
        **percentiles_ms(run.latencies_s, (50, 95, 99)),
    }


def _http_model_ms(client: HttpSamplerClient, payload: bytes) -> tuple[float, float, float]:
    from shared_schemas import BINARY_CONTENT_TYPE

    t0 = time.perf_counter()
    r = client._http.post(
        "/v1/diffpush/bidirectional",
        content=payload,
        headers={"Content-Type": BINARY_CONTENT_TYPE, "Accept": BINARY_CONTENT_TYPE},
    )
    total = (time.perf_counter() - t0) * 1e3
    if r.status_code != 200:
        raise SamplerError.from_envelope(r.content, r.status_code)
    timing = r.headers.get("server-timing", "")
    model = float(re.search(r"model;dur=([0-9.]+)", timing).group(1))  # type: ignore[union-attr]
    queue = float(re.search(r"queue;dur=([0-9.]+)", timing).group(1))  # type: ignore[union-attr]
    return total, model, queue


def transport_overhead(
    server: ServerProcess, cfg: BenchConfig, z: np.ndarray, transports: list[str]
) -> dict[str, Any]:
    """A 32-sample bidirectional request, alone: latency vs the server's model time."""
    from shared_schemas import DiffPushBidirectionalRequest, keys, to_wire

    req = DiffPushBidirectionalRequest(
        z1=z, zT=z, num_samples=32, seed=0, steps=cfg.steps, sampler="ddim"
    )
    payload = to_wire(req)
    out: dict[str, Any] = {}
    for transport in transports:
        rows = []
        if transport == "http":
            with HttpSamplerClient(server.url, timeout=300) as c:
                _http_model_ms(c, payload)  # warm connection
                for _ in range(cfg.overhead_reps):
                    rows.append(_http_model_ms(c, payload))
        else:
            with ZenohSamplerClient(server.zenoh, timeout=300, balance=False) as c:
                key = keys.sampler_key("diffpush/bidirectional")
                c.query(key, payload)
                for _ in range(cfg.overhead_reps):
                    t0 = time.perf_counter()
                    _, meta = c.query(key, payload)
                    rows.append(
                        (
                            (time.perf_counter() - t0) * 1e3,
                            float(meta["model_ms"]),
                            float(meta["queue_ms"]),
                        )
                    )
        a = np.asarray(rows)
        total, model, queue = (float(np.median(a[:, i])) for i in range(3))
        rest = total - model - queue
        out[transport] = {
            "latency_ms": total,
            "model_ms": model,
            "batch_wait_ms": queue,
            "transport_ms": rest,
            "transport_share": rest / model,
            "end_to_end_overhead_share": (total - model) / model,
        }
    return out


def matmul_ceiling(threads: int | None, n: int = 1024, seconds: float = 1.0) -> float:
    import torch

    if threads:
        torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    reps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        a @ b
        reps += 1
    return 2 * n**3 * reps / (time.perf_counter() - t0) / 1e9


def load_bundle(cfg: BenchConfig, device: str = "cpu") -> Any:
    """The bundle the server runs (its default backend), loaded in this process."""
    from services.config import ServiceSettings
    from services.engine.loading import load_bundles

    settings = ServiceSettings(
        random_init=cfg.random_init,
        random_size="default",
        device=device,  # type: ignore[arg-type]
        **({"checkpoints": Path(cfg.checkpoints)} if cfg.checkpoints else {}),
    )
    bundles, _ = load_bundles(settings)
    return next(iter(bundles.values()))


def model_flops(cfg: BenchConfig, num_samples: int = 32) -> tuple[float, dict[str, Any]]:
    """FLOPs of one 32-sample bidirectional request on the bundle the server runs."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    bundle = load_bundle(cfg)
    z = torch.zeros(num_samples, bundle.dims.d_z)

    def request() -> None:
        gens = [torch.Generator().manual_seed(i) for i in range(num_samples)]
        bundle.sample_trajectories("bidirectional", z, z, gens, steps=cfg.steps, sampler="ddim")

    request()  # the fast backend builds its dense maps on first use: not the request's work
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        request()
    params = sum(p.numel() for p in bundle.diffpush.parameters())
    info = {
        "dims": bundle.dims.model_dump(),
        "diffpush_parameters": params,
        "trained": bool(bundle.metrics.get("trained", True)),
        "version": bundle.version,
        "backend": bundle.backend,
    }
    return float(counter.get_total_flops()), info


def run_bench(cfg: BenchConfig, progress: bool = True) -> dict[str, Any]:
    def say(msg: str) -> None:
        if progress:
            print(msg, file=sys.stderr, flush=True)

    if not cfg.random_init and cfg.checkpoints is None:
        from services.engine.loading import CheckpointNotFound, find_bundle_dirs

        try:
            find_bundle_dirs(REPO / "checkpoints")
        except CheckpointNotFound:
            say("no checkpoints/ found: benchmarking an untrained training-size bundle")
            cfg.random_init = True
    report: dict[str, Any] = {
        "config": asdict(cfg),
        "cpu_count": os.cpu_count(),
        "load_avg_start": os.getloadavg(),
        "points": [],
        "overhead": {},
    }
    flops, info = model_flops(cfg)
    report["model"] = info
    report["matmul_gflops"] = matmul_ceiling(cfg.threads)
    say(f"model: {info}; matmul ceiling {report['matmul_gflops']:.1f} GFLOP/s")
    if cfg.components:
        from experiments.bench_components import component_figures

        say("per-component figures, reference vs fast backend ...")
        report["components"] = component_figures(
            load_bundle(cfg, cfg.device),
            report["matmul_gflops"],
            reps=cfg.component_reps,
            steps=cfg.steps,
        )
        report["components_device"] = cfg.device
    for batching in cfg.batching if cfg.service else []:
        mode = "on" if batching else "off"
        say(f"starting server (batching {mode}) ...")
        server = ServerProcess(cfg, batching)
        try:
            server.wait_ready()
            with HttpSamplerClient(server.url) as c:
                d_z = c.models().dims.d_z
            z = np.random.default_rng(0).normal(size=d_z).astype(np.float32)
            zsession = None
            if "zenoh" in cfg.transports:
                import zenoh

                zsession = zenoh.open(client_config(server.zenoh))
            for transport in cfg.transports:
                for n in cfg.concurrency:
                    make = _client_factory(transport, server, zsession)
                    say(f"  {transport:5s} batching {mode:3s} clients {n:3d} ...")
                    before = _batch_counters(server.url)
                    point = load_point(make, n, cfg.duration_s, cfg.steps, z, seed0=n)
                    after = _batch_counters(server.url)
                    batches = after[1] - before[1]
                    point.update(
                        transport=transport,
                        batching=mode,
                        mean_batch_rows=(after[0] - before[0]) / batches if batches else 0.0,
                    )
                    report["points"].append(point)
            if batching or "on" not in [("on" if b else "off") for b in cfg.batching]:
                say("  transport overhead (32-sample bidirectional) ...")
                report["overhead"] = transport_overhead(server, cfg, z, cfg.transports)
            if zsession is not None:
                zsession.close()
        finally:
            server.stop()
    for o in report["overhead"].values():
        o["achieved_gflops"] = flops / (o["model_ms"] / 1e3) / 1e9
        o["share_of_matmul_ceiling"] = o["achieved_gflops"] / report["matmul_gflops"]
    report["model"]["flops_32_sample_request"] = flops
    report["load_avg_end"] = os.getloadavg()
    report["verdict"] = verdict(report)
    return report


def _client_factory(transport: str, server: ServerProcess, zsession: Any) -> Any:
    if transport == "http":
        return lambda: HttpSamplerClient(server.url, timeout=600)
    return lambda: _SharedSessionClient(server.zenoh, zsession)


class _SharedSessionClient(ZenohSamplerClient):
    """Zenoh client threads share one session (as one planner process would)."""

    def __init__(self, endpoint: str, session: Any) -> None:
        super().__init__(endpoint, timeout=600, session=session)


def verdict(report: dict[str, Any]) -> dict[str, Any]:
    pts = report["points"]
    out: dict[str, Any] = {"zero_errors": all(p["errors"] == 0 for p in pts)}
    rows = report.get("components", [])
    req = [r for r in rows if r["component"].startswith("request")]
    if req:
        out["request_speedup"] = req[0]["speedup"]
        out["request_speedup_target_5x"] = req[0]["speedup"] >= 5.0
        out["request_fast_share_of_ceiling"] = req[0]["fast"]["share_of_ceiling"]
        out["request_ceiling_target_50pct"] = req[0]["fast"]["share_of_ceiling"] >= 0.5
    enc = [r for r in rows if r["component"] == "encoder" and r["batch"] == 1]
    if enc:
        out["encoder_b1_ms"] = enc[0]["fast"]["ms"]
        out["encoder_b1_target_20ms"] = enc[0]["fast"]["ms"] < 20.0
    if rows:
        out["components_max_abs_diff"] = max(r["max_abs_diff"] for r in rows)
    for t in ("http", "zenoh"):
        on = [
            p for p in pts if p["transport"] == t and p["batching"] == "on" and p["clients"] == 16
        ]
        off = [
            p for p in pts if p["transport"] == t and p["batching"] == "off" and p["clients"] == 16
        ]
        if on and off and off[0]["throughput_rps"] > 0:
            ratio = on[0]["throughput_rps"] / off[0]["throughput_rps"]
            out[f"{t}_batching_speedup_at_16"] = ratio
            out[f"{t}_batching_target_4x"] = ratio >= 4.0
        o = report["overhead"].get(t)
        if o:
            out[f"{t}_transport_share"] = o["transport_share"]
            out[f"{t}_transport_target_10pct"] = o["transport_share"] <= 0.10
    return out


def format_report(report: dict[str, Any]) -> str:
    lines = []
    m = report["model"]
    lines.append(
        f"model {m['version']} (trained={m['trained']}, "
        f"diffpush params {m['diffpush_parameters']:,}, "
        f"d_z={m['dims']['d_z']}), steps={report['config']['steps']} DDIM, "
        f"{report['cpu_count']} CPUs, load avg {report['load_avg_start'][0]:.1f} -> "
        f"{report['load_avg_end'][0]:.1f}"
    )
    if "components" in report:
        from experiments.bench_components import format_components

        lines.append("")
        lines.append(
            f"device {report['components_device']}, torch threads {report['config']['threads']}"
        )
        lines += format_components(report["components"], report["matmul_gflops"])
    if not report["points"]:
        lines.append("")
        lines.append("verdict: " + json.dumps(report["verdict"]))
        return "\n".join(lines)
    lines.append("")
    lines.append("single-trajectory forward requests, closed loop")
    head = (
        f"{'transport':9s} {'batching':8s} {'clients':>7s} {'req/s':>8s} {'p50 ms':>8s} "
        f"{'p95 ms':>8s} {'p99 ms':>8s} {'n':>6s} {'errors':>6s} {'rows/batch':>10s}"
    )
    lines.append(head)
    lines.append("-" * len(head))
    for p in report["points"]:
        lines.append(
            f"{p['transport']:9s} {p['batching']:8s} {p['clients']:7d} {p['throughput_rps']:8.1f} "
            f"{p['p50_ms']:8.1f} {p['p95_ms']:8.1f} {p['p99_ms']:8.1f} {p['requests']:6d} "
            f"{p['errors']:6d} {p.get('mean_batch_rows', 0.0):10.1f}"
        )
    lines.append("")
    lines.append("32-sample bidirectional request, alone (medians)")
    head = (
        f"{'transport':9s} {'latency':>9s} {'model':>9s} {'batch wait':>10s} {'transport':>10s} "
        f"{'share':>7s} {'GFLOP/s':>8s} {'of ceiling':>10s}"
    )
    lines.append(head)
    lines.append("-" * len(head))
    for t, o in report["overhead"].items():
        lines.append(
            f"{t:9s} {o['latency_ms']:8.1f}ms {o['model_ms']:8.1f}ms {o['batch_wait_ms']:8.1f}ms "
            f"{o['transport_ms']:8.2f}ms {100 * o['transport_share']:6.1f}% "
            f"{o['achieved_gflops']:8.2f} {100 * o['share_of_matmul_ceiling']:9.1f}%"
        )
    lines.append(
        f"matmul ceiling (1024^2 fp32): {report['matmul_gflops']:.1f} GFLOP/s; model "
        f"FLOPs per request {m['flops_32_sample_request'] / 1e9:.2f} GFLOP"
    )
    lines.append("")
    lines.append("verdict: " + json.dumps(report["verdict"]))
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    r = run_bench(BenchConfig(steps=5, duration_s=2.0))
    print(format_report(r))
