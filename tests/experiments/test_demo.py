"""The demo's whole loop: a real service process on the committed checkpoints, a planner-side
client over HTTP and Zenoh, sampled waypoints executed in PyBullet."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from experiments.demo import DemoConfig, run_demo
from planner_client.samplers import HEADLINE, PROTOCOLS, PushSampler, Reading, overridden
from services.engine.engine import SamplerEngine
from services.inprocess import InProcessSamplerClient
from services.models.bundle import ModelBundle
from services.models.classifiers import DOOR_RULES
from shared_schemas import ModelDims

GOAL = "fully_closed"


def _tiny_headline():
    """The headline protocol with 2 candidates of 4 DDIM steps (mirror reading, start test)."""
    both = dict(candidates=2, steps=4)
    return HEADLINE.model_copy(
        update={
            "name": "tiny",
            "bidirectional": overridden(HEADLINE.bidirectional, **both),
            "guided": overridden(HEADLINE.guided, **both),
        }
    )


def test_demo_runs_end_to_end(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setitem(PROTOCOLS, "tiny", _tiny_headline())
    cfg = DemoConfig(episodes=1, seed=3, protocol="tiny", out=tmp_path)
    result = run_demo(cfg)
    kinds = [e.kind for e in result.episodes]
    assert kinds == ["guided", "bidirectional"]
    for e in result.episodes:
        assert np.isfinite(e.final_angle) and -0.2 < e.final_angle < 2.0
    assert result.transport_check["protocol"] == "tiny"
    assert result.transport_check["http_vs_zenoh_max_abs_diff"] < 1e-5
    assert len(result.transport_check["replicas"]) == 1
    # the committed checkpoint declares its mirror plane: half of each request's samples come
    # from the mirrored reading (2 candidates: one each)
    assert result.transport_check["mirror_plane_x"] == 0.0
    assert all(e.chosen_branch in ("observed", "mirrored") for e in result.episodes)
    # the bidirectional start test read the surface the service decoded; the guided one not
    guided, bidir = result.episodes
    assert guided.start_surface_clearance is None and guided.chosen_prob is not None
    assert bidir.start_surface_clearance is not None and bidir.start_surface_clearance >= 0.0
    gif = Path(result.renders[0])
    assert gif.exists() and gif.stat().st_size > 10_000
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["bidirectional_mean_abs_error_rad"] == pytest.approx(result.episodes[1].error)
    assert summary["guided_success_rate"] == float(guided.success)


def _starts_on_and_off_the_cloud(monkeypatch, bundle: ModelBundle) -> None:
    """Sample 0 of a 3-sample request starts on the cloud at the origin, 1 and 2 well clear."""
    real = bundle.sample_trajectories

    def placed(*a, **kw):
        z, q = real(*a, **kw)
        q = q.detach().clone()
        q[:, 0] = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
        return z, q

    monkeypatch.setattr(bundle, "sample_trajectories", placed)


def test_guided_choice_ranks_by_log_probability(monkeypatch) -> None:
    """The demo's guided choice (PushSampler.toward_goal, then the best): probabilities tied
    at 1.0 are told apart by their logs; a start inside the observed cloud is never picked;
    without an outcome model the classifier's probability ranks."""
    torch.set_num_threads(1)
    b = ModelBundle.random_init(ModelDims(d_z=16, n_points=64), seed=0)
    _starts_on_and_off_the_cloud(monkeypatch, b)
    # P(fully_closed) rounds to 1.0 for every sample; sample 0 has the widest margin, then 2
    std, thr = 0.1, DOOR_RULES[GOAL][1]
    mu = thr - torch.tensor([9.0, 6.0, 7.0]) * std
    monkeypatch.setattr(b, "predict_outcome", lambda z, q, *v: (mu, torch.full_like(mu, std)))
    r1 = Reading((np.zeros((4, 3), np.float32),), np.zeros((1, 16), np.float32))
    p = HEADLINE.model_copy(
        update={"guided": overridden(HEADLINE.guided, candidates=3, steps=2, mirror=False)}
    )

    def choice(bundle: ModelBundle) -> tuple[int, float]:
        client = InProcessSamplerClient(SamplerEngine({"microwave": bundle}))
        (c,) = PushSampler(client, p).toward_goal([r1], GOAL, [0])
        return c.best, float(c.p_goal[c.best])

    assert choice(b) == (2, 1.0)
    old = ModelBundle(b.dims, {k: v for k, v in b.models.items() if k != "outcome"})
    _starts_on_and_off_the_cloud(monkeypatch, old)
    ps = torch.tensor([0.9, 0.2, 0.7])
    monkeypatch.setattr(old, "classify", lambda z, names=None: {n: ps for n in names})
    assert choice(old) == (2, pytest.approx(0.7))
