"""experiments.bench_cluster: the scaling arithmetic, the table, and (slow) one tiny run."""

from __future__ import annotations

import pytest

from experiments.bench_cluster import ClusterBenchConfig, efficiency, format_report, run_bench


def _point(replicas: int, planners: int, rps: float) -> dict:
    return {"replicas": replicas, "planners": planners, "throughput_rps": rps, "p50_ms": 1.0,
            "p99_ms": 2.0, "requests": 10, "errors": 0, "retries": 0, "max_share": 0.5}  # fmt: skip


def test_efficiency_is_throughput_over_replicas_times_the_single_replica() -> None:
    points = [_point(1, 4, 40.0), _point(2, 4, 60.0), _point(4, 4, 80.0), _point(2, 1, 9.0)]
    efficiency(points)
    assert [p["efficiency"] for p in points] == [1.0, 0.75, 0.5, None]  # no R=1 at 1 planner
    report = {"config": {"steps": 10, "duration_s": 3.0, "threads": 1}, "cpu_count": 2,
              "load_avg_start": [1.0], "load_avg_end": [2.0], "startup_s": 9.0,
              "points": points}  # fmt: skip
    table = format_report(report)
    assert "0.75" in table and "failover" not in table


@pytest.mark.slow
def test_a_tiny_run_reports_scaling_and_a_lossless_failover() -> None:
    cfg = ClusterBenchConfig(
        replicas=(1, 2), planners=(2,), duration_s=0.5, steps=2, random_init=True, d_z=32,
        failover_planners=4, failover_requests=60, deadline_s=20.0,
        env={"DIMSAM_WARMUP_BATCH_SIZES": "1"},
    )  # fmt: skip
    report = run_bench(cfg, progress=False)
    assert [(p["replicas"], p["planners"]) for p in report["points"]] == [(1, 2), (2, 2)]
    assert report["verdict"]["zero_errors"] and all(p["requests"] > 0 for p in report["points"])
    f = report["failover"]
    assert f["lost"] == 0 and f["answered"] == 60 and f["slowest_ms"] < f["deadline_ms"]
    assert "failover" in format_report(report)
