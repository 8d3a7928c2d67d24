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


def test_guided_choice_ranks_by_log_probability() -> None:
    """Probabilities tied at 1.0 are told apart by their logs; a start inside the observed
    cloud is never picked; without an outcome model the classifier's probability ranks."""
    from experiments.demo import _guided_choice
    from shared_schemas import TrajectorySamples

    q = np.zeros((3, 8, 3), dtype=np.float32)
    q[:, 0, 0] = [0.0, 1.0, 2.0]  # sample 0 starts on the cloud, 1 and 2 well clear of it
    cloud = np.zeros((4, 3))
    base = dict(z=np.zeros((3, 8, 4), np.float32), q=q, model_version="m", sampler="ddim")
    s = TrajectorySamples(
        **base,
        steps=2,
        seed=0,
        outcome_probabilities={"fully_closed": [1.0, 1.0, 1.0]},
        outcome_log_probabilities={"fully_closed": [-1e-12, -1e-9, -1e-11]},
    )
    assert _guided_choice(s, "fully_closed", cloud) == (2, 1.0)
    old = TrajectorySamples(
        **base, steps=2, seed=0, final_probabilities={"fully_closed": [0.9, 0.2, 0.7]}
    )
    assert _guided_choice(old, "fully_closed", cloud) == (2, 0.7)
