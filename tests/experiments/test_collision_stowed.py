"""experiments/collision_stowed.py: the learned check against stowed boxes, beside the truth."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("pybullet")

from experiments.collision_stowed import CollisionStowedConfig, format_table, run, truth  # noqa: E402
from services.inprocess import InProcessSamplerClient  # noqa: E402
from sim.tasks import sample_task  # noqa: E402


def test_the_truth_tells_a_box_around_the_object_from_one_above_it() -> None:
    task = sample_task("stow-close", 1)
    centre = np.asarray(task.scene.object_pose[:3])
    through = np.array([*centre, 0.0, 0.0, 0.0, 1.0])
    away = np.array([*(centre + [0.0, 0.0, 3.0]), 0.0, 0.0, 0.0, 1.0])
    t = truth(task, [through, away], np.array([2.0, 2.0, 2.0]))
    assert t[0]["hit"] and not t[0]["inside"]
    assert not t[1]["hit"] and not t[1]["inside"]


def test_stowed_poses_are_scored_against_encoded_and_sampled_states() -> None:
    torch.set_num_threads(1)
    client = InProcessSamplerClient.from_pretrained()
    cfg = CollisionStowedConfig(seeds=(1,), stows=2, pushes=1, angles=(0.0, 1.2))
    res = run(client, cfg, progress=False)
    (row,) = res["seeds"]
    assert row["poses"] >= 1, "no stow pose at the observed state of Stow-Close seed 1"
    # the cavity sampler's poses lie inside the object and clear of its door everywhere
    assert all(t["inside"] and not t["hit"] for t in row["truth"])
    assert row["encoded"]["pairs"] == 2 * row["poses"]
    for kind in ("guided", "forward"):
        got = row[kind]
        assert got["pairs"] == got["pushes"] * row["poses"]
        assert got["flagged"] <= got["pairs"] and got["states_flagged"] <= got["states"]
    assert res["total"]["poses"] == row["poses"]
    assert "all" in format_table(res)


def test_a_config_without_pushes_is_refused() -> None:
    with pytest.raises(ValueError, match="pushes"):
        CollisionStowedConfig(pushes=0)
