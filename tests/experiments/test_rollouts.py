"""Rollouts: executed samples in the outcome-model format; runs extend and refuse mixing."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("pybullet")

from experiments.rollouts import RolloutConfig, collect_rollouts  # noqa: E402
from services.engine.engine import SamplerEngine  # noqa: E402
from services.inprocess import InProcessSamplerClient  # noqa: E402
from services.models.bundle import ModelBundle  # noqa: E402
from services.training.data import load_rollouts  # noqa: E402
from shared_schemas import ModelDims  # noqa: E402

DIMS = ModelDims(d_z=16, n_points=128)


def _client(bundle: ModelBundle) -> InProcessSamplerClient:
    return InProcessSamplerClient(SamplerEngine({"microwave": bundle}))


@pytest.fixture(scope="module")
def bundle() -> ModelBundle:
    torch.set_num_threads(1)
    return ModelBundle.random_init(DIMS, seed=0)


def test_collect_extend_and_refuse(bundle: ModelBundle, tmp_path) -> None:
    client = _client(bundle)
    cfg = RolloutConfig(episodes=3, bidirectional=2, guided=1, steps=2, shard_episodes=2)
    res = collect_rollouts(client, tmp_path, cfg, progress=False)
    assert res["complete"] and res["episodes"] == 3 and res["rollouts"] == 3 * 3
    assert res["model_version"] == bundle.version
    ro = load_rollouts(tmp_path)
    assert ro.q.shape == (9, bundle.dims.horizon, 3) and ro.cloud1.shape == (3, 128, 3)
    assert ro.episode.max() == 2 and set(ro.mode.tolist()) == {0, 1}
    assert ((ro.goal >= 0) == (ro.mode == 1)).all()
    first = (tmp_path / "shard_00000.npz").stat().st_mtime_ns
    cfg.episodes = 4  # extends: the full first shard is kept, the short last one redone
    res = collect_rollouts(client, tmp_path, cfg, progress=False)
    assert res["episodes"] == 4 and (tmp_path / "shard_00000.npz").stat().st_mtime_ns == first
    again = load_rollouts(tmp_path)
    assert torch.equal(torch.from_numpy(again.q[:6]), torch.from_numpy(ro.q[:6]))
    cfg.episodes = 2  # shrinks: the surplus shard goes
    assert collect_rollouts(client, tmp_path, cfg, progress=False)["episodes"] == 2
    assert not (tmp_path / "shard_00001.npz").exists()
    cfg.guided = 3
    with pytest.raises(ValueError, match="another configuration"):
        collect_rollouts(client, tmp_path, cfg, progress=False)


def test_rollouts_depend_on_the_samplers_only(bundle: ModelBundle, tmp_path) -> None:
    cfg = RolloutConfig(episodes=1, bidirectional=1, guided=0, steps=2)
    collect_rollouts(_client(bundle), tmp_path, cfg, progress=False)
    other = ModelBundle.random_init(DIMS, seed=0)
    other.checksums["outcome"] = "retrained"  # another outcome model: the same rollouts
    cfg.episodes = 2
    assert collect_rollouts(_client(other), tmp_path, cfg, progress=False)["episodes"] == 2
    changed = ModelBundle.random_init(DIMS, seed=2)
    with pytest.raises(ValueError, match="another configuration"):
        collect_rollouts(_client(changed), tmp_path, cfg, progress=False)
