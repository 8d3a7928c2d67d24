"""`dimsam bench cluster`: throughput and latency over Zenoh as replicas and planners grow, and
what a replica killed under load costs.

One ``LocalCluster`` (router session + replica processes on loopback) with the most replicas
asked for; the load points run from the largest replica count down, replicas beyond the
count being stopped (SIGTERM) in between, so each count is measured without restarting
anything. Each planner is its own ``ZenohSamplerClient`` (its own session, as separate
planner processes would be) sending single-trajectory DDIM forward requests in a closed
loop. Scaling efficiency at R replicas is X(R) / (R * X(1)) at the same planner count.

The failover point runs on 2 replicas (when the counts include 2 and 1): ``requests``
seeded calls from ``failover_planners`` planners, one replica SIGKILLed a third of the way
in; it reports the calls lost (errors), the slowest call against the steady p50 (the extra
latency a failover costs) and the clients' retry counts. The killed replica leaves the
cluster at 1 replica, where the last load points run.
"""

from __future__ import annotations

import os
import threading
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from experiments.closed_loop_load import closed_loop, percentiles_ms
from planner_client.clients import SamplerError, ZenohSamplerClient
from services.cluster import ClusterConfig, LocalCluster


@dataclass(frozen=True)
class ClusterBenchConfig:
    replicas: tuple[int, ...] = (1, 2, 4)
    planners: tuple[int, ...] = (1, 4, 16)
    duration_s: float = 3.0
    steps: int = 10
    checkpoints: str | None = None  # None: the repository's checkpoints/
    random_init: bool = False
    d_z: int | None = None  # latent size of a random-init bundle
    threads: int = 1  # torch threads per replica
    failover: bool = True
    failover_planners: int = 8
    failover_requests: int = 300
    deadline_s: float = 60.0  # each call's deadline, retries included
    log_dir: str | None = None
    env: dict[str, str] = field(default_factory=dict)

    def serve_args(self) -> tuple[str, ...]:
        args: list[str] = []
        if self.checkpoints:
            args += ["--checkpoints", self.checkpoints]
        if self.random_init:
            args.append("--random-init")
        if self.d_z is not None:
            args += ["--d-z", str(self.d_z)]
        return tuple(args)


def _percentiles(lat: list[float]) -> dict[str, float]:
    out = percentiles_ms(lat, (50, 99, 100))
    out["max_ms"] = out.pop("p100_ms")
    return out


def _planners(endpoint: str, n: int, want: int, deadline_s: float) -> list[ZenohSamplerClient]:
    clients = [ZenohSamplerClient(endpoint, timeout=deadline_s, seed=i) for i in range(n)]
    limit = time.monotonic() + 30
    for c in clients:  # each has seen every replica before the clock starts
        while len(c.replicas(refresh=True)) < want and time.monotonic() < limit:
            time.sleep(0.1)
    return clients


def load_point(
    endpoint: str, replicas: int, planners: int, cfg: ClusterBenchConfig, z: np.ndarray
) -> dict[str, Any]:
    """``planners`` closed-loop planners for ``duration_s``."""
    clients = _planners(endpoint, planners, replicas, cfg.deadline_s)
    served: list[Counter[str]] = [Counter() for _ in range(planners)]

    def request(i: int, c: ZenohSamplerClient, k: int) -> None:
        c.forward(z, seed=100_000 * i + k, steps=cfg.steps, sampler="ddim")
        served[i][str(c.last_reply_meta.get("replica"))] += 1

    run = closed_loop(clients, cfg.duration_s, request, cfg.deadline_s + cfg.duration_s + 30)
    retries = sum(c.stats.retries for c in clients)
    for c in clients:
        c.close()
    done = run.latencies_s
    per_replica = sum(served, Counter())
    return {
        "replicas": replicas,
        "planners": planners,
        "requests": len(done),
        "errors": len(run.errors),
        "error_samples": run.errors[:3],
        "retries": retries,
        "throughput_rps": run.throughput_rps,
        "seconds": run.seconds,
        # the busiest replica's share of the calls (1/R when the load is spread evenly)
        "max_share": max(per_replica.values()) / max(1, len(done)) if per_replica else 0.0,
        **_percentiles(done),
    }


def failover_point(
    cluster: LocalCluster, victim: str, cfg: ClusterBenchConfig, z: np.ndarray
) -> dict[str, Any]:
    """``failover_requests`` seeded calls from ``failover_planners`` planners on 2 replicas;
    ``victim`` is SIGKILLed once a third of them are answered."""
    n, p = cfg.failover_requests, cfg.failover_planners
    clients = _planners(cluster.endpoint, p, 2, cfg.deadline_s)
    lock = threading.Lock()
    answered: dict[int, float] = {}  # request -> seconds
    sent_at: dict[int, float] = {}
    errors: list[str] = []
    killed_at = [float("inf")]
    third = threading.Event()
    queue = iter(range(n))

    def worker(i: int) -> None:
        c = clients[i]
        while True:
            with lock:
                k = next(queue, None)
            if k is None:
                return
            t0 = time.monotonic()
            with lock:
                sent_at[k] = t0
            try:
                c.forward(z, seed=k, steps=cfg.steps, sampler="ddim")
                with lock:
                    answered[k] = time.monotonic() - t0
                    if len(answered) >= n // 3:
                        third.set()
            except SamplerError as exc:
                with lock:
                    errors.append(str(exc))

    threads = [threading.Thread(target=worker, args=(i,), daemon=True) for i in range(p)]
    t_start = time.monotonic()
    for t in threads:
        t.start()
    third.wait(cfg.deadline_s * 2)
    killed_at[0] = time.monotonic()
    cluster.kill(victim)
    for t in threads:
        t.join(cfg.deadline_s * 2 + 30)
    elapsed = time.monotonic() - t_start
    stats = [c.stats for c in clients]
    for c in clients:
        c.close()
    before = [s for k, s in answered.items() if sent_at[k] + s < killed_at[0]]
    around = [s for k, s in answered.items() if sent_at[k] <= killed_at[0] < sent_at[k] + s]
    after = [s for k, s in answered.items() if sent_at[k] > killed_at[0]]
    steady = _percentiles(before)
    return {
        "replicas": 2,
        "planners": p,
        "requests": n,
        "answered": len(answered),
        "lost": n - len(answered),
        "errors": len(errors),
        "error_samples": errors[:3],
        "in_flight_at_kill": len(around),
        "steady_p50_ms": steady["p50_ms"],
        "in_flight_max_ms": _percentiles(around)["max_ms"],
        "extra_latency_ms": _percentiles(around)["max_ms"] - steady["p50_ms"],
        "after_p50_ms": _percentiles(after)["p50_ms"],
        "slowest_ms": _percentiles(list(answered.values()))["max_ms"],
        "deadline_ms": cfg.deadline_s * 1e3,
        "seconds": elapsed,
        "retries": sum(s.retries for s in stats),
        "vanished": sum(s.vanished for s in stats),
        "zero_replies": sum(s.zero_replies for s in stats),
    }


def _latent_size(endpoint: str, deadline_s: float) -> int:
    with ZenohSamplerClient(endpoint, timeout=deadline_s) as c:
        return int(c.models().dims.d_z)


def efficiency(points: list[dict[str, Any]]) -> None:
    """Adds ``efficiency`` = X(R) / (R * X(1)) to every load point that has an R=1 twin."""
    base = {p["planners"]: p["throughput_rps"] for p in points if p["replicas"] == 1}
    for p in points:
        x1 = base.get(p["planners"])
        p["efficiency"] = p["throughput_rps"] / (p["replicas"] * x1) if x1 else None


def run_bench(cfg: ClusterBenchConfig, progress: bool = True) -> dict[str, Any]:
    counts = sorted(set(cfg.replicas), reverse=True)
    do_failover = cfg.failover and 2 in counts and 1 in counts
    total = len(counts) * len(cfg.planners) + int(do_failover)
    cluster_cfg = ClusterConfig(
        replicas=counts[0],
        threads=cfg.threads,
        serve_args=cfg.serve_args(),
        env=cfg.env,
        log_dir=Path(cfg.log_dir) if cfg.log_dir else None,
    )
    report: dict[str, Any] = {
        "config": asdict(cfg),
        "cpu_count": os.cpu_count(),
        "load_avg_start": list(os.getloadavg()),
    }
    points: list[dict[str, Any]] = []
    from tqdm import tqdm

    bar = tqdm(total=total, disable=not progress, desc="bench cluster", unit="point")
    t0 = time.monotonic()
    with LocalCluster(cluster_cfg) as cluster:
        report["startup_s"] = time.monotonic() - t0
        z = np.random.default_rng(0).normal(size=_latent_size(cluster.endpoint, 60.0))
        z = z.astype(np.float32)
        running = counts[0]
        for r in counts:
            if r == 1 and do_failover:  # from 2 replicas to 1 by a SIGKILL under load
                bar.set_postfix_str("failover: 2 replicas, one SIGKILLed")
                report["failover"] = failover_point(cluster, cluster.replicas[1].replica_id, cfg, z)
                bar.update()
            for rep in cluster.replicas[r:running]:  # fewer replicas: stop the extra ones
                if rep.alive:
                    assert rep.proc is not None
                    rep.proc.terminate()
                    rep.proc.wait(30)
            running = r
            for p in cfg.planners:
                bar.set_postfix_str(f"{r} replica(s), {p} planner(s)")
                points.append(load_point(cluster.endpoint, r, p, cfg, z))
                bar.update()
    bar.close()
    efficiency(points)
    points.sort(key=lambda p: (p["planners"], p["replicas"]))
    report["points"] = points
    report["load_avg_end"] = list(os.getloadavg())
    report["verdict"] = {
        "zero_errors": all(p["errors"] == 0 for p in points),
        "failover_lost": report["failover"]["lost"] if "failover" in report else None,
    }
    return report


def format_report(report: dict[str, Any]) -> str:
    c = report["config"]
    lines = [
        f"Zenoh cluster on loopback: single-trajectory DDIM-{c['steps']} forward requests, "
        f"{c['duration_s']:.0f} s per point; {report['cpu_count']} CPUs, load avg "
        f"{report['load_avg_start'][0]:.1f} -> {report['load_avg_end'][0]:.1f}; "
        f"{c['threads']} torch thread(s) per replica; cluster up in {report['startup_s']:.0f} s",
        "",
    ]
    head = (
        f"{'planners':>8s} {'replicas':>8s} {'req/s':>8s} {'efficiency':>10s} {'p50 ms':>8s} "
        f"{'p99 ms':>8s} {'n':>6s} {'errors':>6s} {'retries':>7s} {'busiest':>7s}"
    )
    lines += [head, "-" * len(head)]
    for p in report["points"]:
        eff = f"{p['efficiency']:10.2f}" if p.get("efficiency") is not None else f"{'-':>10s}"
        lines.append(
            f"{p['planners']:8d} {p['replicas']:8d} {p['throughput_rps']:8.1f} {eff} "
            f"{p['p50_ms']:8.1f} {p['p99_ms']:8.1f} {p['requests']:6d} {p['errors']:6d} "
            f"{p['retries']:7d} {p['max_share']:7.0%}"
        )
    f = report.get("failover")
    if f:
        lines += [
            "",
            f"failover: {f['requests']} seeded calls from {f['planners']} planners on 2 replicas,"
            f" one SIGKILLed a third of the way in",
            f"  lost {f['lost']} (errors {f['errors']}); {f['in_flight_at_kill']} in flight at the "
            f"kill, the slowest of them {f['in_flight_max_ms']:.0f} ms against a steady p50 of "
            f"{f['steady_p50_ms']:.1f} ms (+{f['extra_latency_ms']:.0f} ms); slowest call "
            f"{f['slowest_ms']:.0f} ms (deadline {f['deadline_ms']:.0f} ms)",
            f"  client retries {f['retries']} (cancelled by liveliness {f['vanished']}, "
            f"zero replies {f['zero_replies']}); p50 after the kill {f['after_p50_ms']:.1f} ms",
        ]
    return "\n".join(lines)
