"""The paper-table harnesses run end to end (PyBullet + a small untrained bundle)."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("pybullet")

import numpy as np  # noqa: E402

from experiments import bench, table1_bidirectional, table2_guided  # noqa: E402
from experiments.common import cloud_clearance, pick_clear_start, start_clearance_m  # noqa: E402
from services.models.bundle import ModelBundle  # noqa: E402
from shared_schemas import ModelDims  # noqa: E402


@pytest.fixture(scope="module")
def bundle() -> ModelBundle:
    torch.set_num_threads(1)
    return ModelBundle.random_init(ModelDims(d_z=16, n_points=256), seed=0)


@pytest.mark.slow
def test_table1_runs(bundle: ModelBundle, tmp_path) -> None:
    res = table1_bidirectional.run(
        bundle, episodes=2, seed=0, steps=3, candidates=2, plots=tmp_path, n_plots=1
    )
    assert set(res["results"]) == {"diffusion", "regression", "ebm"}
    assert all(v["mean_error"] >= 0 for v in res["results"].values())
    assert list(tmp_path.glob("*.png"))
    assert "Table I" in table1_bidirectional.format_table(res)
    # the default DiffPush predicts a door frame; the harness scores it against the simulator
    assert res["door_frame_error"]["origin_m"] >= 0


@pytest.mark.slow
def test_table2_runs(bundle: ModelBundle) -> None:
    res = table2_guided.run(
        bundle, "fully_closed", episodes=2, seed=0, steps=3, sampler="ddim", retries=2
    )
    assert 0.0 <= res["success_rate"] <= 1.0 and len(res["per_episode"]) == 2
    c = res["closed_loop"]
    assert c["retries"] == 2 and 1.0 <= c["mean_attempts"] <= 3.0
    # an episode the classifier never accepted used every retry
    assert c["stopped_by_classifier"] == 1.0 or c["mean_attempts"] > 1.0
    assert "closed loop" in table2_guided.format_table([res])
    # closing goals are reachable from every start
    assert res["n_infeasible_starts"] == 0 and res["success_rate_feasible"] == res["success_rate"]


@pytest.mark.slow
def test_table1_closed_loop(bundle: ModelBundle) -> None:
    res = table1_bidirectional.run(
        bundle, episodes=3, seed=0, steps=3, sampler="ddim", methods=("diffusion",), retries=2
    )
    c = res["results"]["diffusion"]["closed_loop"]
    assert c["retries"] == 2 and 1.0 <= c["mean_attempts"] <= 3.0
    assert c["stopped_by_test"] == 1.0 or c["mean_attempts"] > 1.0
    assert "closed loop" in table1_bidirectional.format_table(res)
    with pytest.raises(ValueError, match="select"):
        table1_bidirectional.run(bundle, episodes=1, candidates=2, select="best")


def test_pick_clear_start() -> None:
    cloud = np.random.default_rng(0).uniform(-0.1, 0.1, (200, 3)) * [1, 1, 0]  # a flat patch
    q = torch.zeros(3, 4, 3)
    q[0, 0] = torch.tensor([0.0, 0.0, 0.005])  # pre-contact waypoint inside the observed surface
    q[1, 0] = torch.tensor([0.0, 0.0, 0.05])
    q[2, 0] = torch.tensor([0.0, 0.0, 0.08])
    d = cloud_clearance(q[:, 0], cloud)
    assert d[0] < start_clearance_m() < d[1] < d[2]
    assert pick_clear_start(q, cloud) == 1  # first clear candidate in seed order
    assert pick_clear_start(q, cloud, np.array([0.9, 0.1, 0.5])) == 2  # best clear score
    q[1, 0, 2], q[2, 0, 2] = 0.002, 0.012  # none clear: the one with the most clearance
    assert pick_clear_start(q, cloud) == 2


def test_open_goal_feasibility() -> None:
    rows = [
        {"theta1": 0.05, "trivial": False},  # closed door: no gap for the tool
        {"theta1": 0.5, "trivial": False},
        {"theta1": 1.5, "trivial": True},
        {"theta1": 0.0, "trivial": False, "handle": True},  # opens by the handle
    ]
    assert table2_guided._feasible("fully_open", rows).tolist() == [False, True, True, True]
    assert table2_guided._feasible("fully_closed", rows).all()


def test_bench_latency(bundle: ModelBundle) -> None:
    r = bench.latency(bundle, "ddim", 3, 2, repeats=1)
    assert r["samples_per_s"] > 0 and r["batch"] == 2


@pytest.mark.slow
def test_bench_executed_quality(bundle: ModelBundle) -> None:
    r = bench.executed_quality(bundle, "ddim", 3, episodes=2)
    assert r["episodes"] == 2 and r["mean_angle_error_rad"] >= 0 and r["steps"] == 3
