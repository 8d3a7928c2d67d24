"""The demo's whole loop: a real service process on the committed checkpoints, a planner-side
client over HTTP and Zenoh, sampled waypoints executed in PyBullet."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from experiments.demo import DemoConfig, run_demo


def test_demo_runs_end_to_end(tmp_path: Path) -> None:
    cfg = DemoConfig(episodes=1, num_samples=2, steps=4, out=tmp_path, seed=3)
    result = run_demo(cfg)
    kinds = [e.kind for e in result.episodes]
    assert kinds == ["guided", "bidirectional"]
    for e in result.episodes:
        assert np.isfinite(e.final_angle) and -0.2 < e.final_angle < 2.0
    assert result.transport_check["http_vs_zenoh_max_abs_diff"] < 1e-5
    assert len(result.transport_check["replicas"]) == 1
    # the committed checkpoint declares its mirror plane: half of each request's samples come
    # from the mirrored reading (num_samples 2: one each)
    assert result.transport_check["mirror_plane_x"] == 0.0
    assert all(e.chosen_branch in ("observed", "mirrored") for e in result.episodes)
    # the bidirectional start test read the surface the service decoded; the guided one not
    guided, bidir = result.episodes
    assert guided.start_surface_clearance is None
    assert bidir.start_surface_clearance is not None and bidir.start_surface_clearance >= 0.0
    gif = Path(result.renders[0])
    assert gif.exists() and gif.stat().st_size > 10_000
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["bidirectional_mean_abs_error_rad"] == pytest.approx(result.episodes[1].error)
