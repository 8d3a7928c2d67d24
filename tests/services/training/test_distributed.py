"""Data-parallel training: `torchrun --nproc-per-node 2 dimsam train STAGE` on CPU (gloo)
gives one process's weights (the encoder and DiffPush, the stages that split their batch),
and the blocks of a global batch add up to its loss."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from services.models.bundle import small_configs
from services.models.diffpush import DiffPush
from services.training.config import TrainConfig
from services.training.data import write_synthetic_dataset
from services.training.distributed import DistInfo, batch_rows, info, init_from_env
from services.training.pipeline import train
from shared_schemas import ModelDims

D_Z = 16
TRAIN_ARGS = [
    "--size", "small", "--d-z", str(D_Z), "--threads", "1",
    "--stage-steps", "encoder=6,diffpush=8,frame=4",
]  # fmt: skip
# what each stage writes, compared between the runs
WRITES = {"encoder": ("encoder", "decoder"), "diffpush": ("diffpush",)}


@pytest.mark.parametrize("n", [0, 1, 7, 128])
@pytest.mark.parametrize("world", [1, 2, 3])
def test_batch_rows_split_the_batch_into_disjoint_blocks(n: int, world: int) -> None:
    rows = [batch_rows(n, DistInfo(r, world)) for r in range(world)]
    covered = [i for s in rows for i in range(n)[s]]
    assert covered == list(range(n))  # in order, each row once, no padding
    sizes = [len(range(n)[s]) for s in rows]
    assert max(sizes) - min(sizes) <= 1


def test_without_torchrun_nothing_is_initialised(monkeypatch: pytest.MonkeyPatch) -> None:
    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(k, raising=False)
    assert init_from_env() == DistInfo() and not torch.distributed.is_initialized()
    monkeypatch.setenv("RANK", "0")
    monkeypatch.setenv("LOCAL_RANK", "0")
    monkeypatch.setenv("WORLD_SIZE", "1")  # `torchrun --nproc-per-node 1`: trains alone
    assert init_from_env() == DistInfo() and info() == DistInfo()


def test_the_blocks_of_a_batch_add_up_to_its_diffpush_loss() -> None:
    torch.manual_seed(0)
    dims = ModelDims(d_z=D_Z, horizon=8, d_q=3, n_points=64)
    model = DiffPush(small_configs(dims)["diffpush"])
    z, q = torch.randn(10, 8, D_Z), torch.randn(10, 8, 3)
    model.set_normalizer(z, q)
    whole = model.loss(z, q, generator=torch.Generator().manual_seed(3))
    parts = [
        model.loss_terms(
            z, q, generator=torch.Generator().manual_seed(3), rows=batch_rows(10, DistInfo(r, 3))
        )
        for r in range(3)
    ]
    num, den = sum(p[0] for p in parts), sum(p[1] for p in parts)
    torch.testing.assert_close(num / den, whole, rtol=1e-6, atol=0)
    # a block is not the whole batch's loss: the rows really differ
    assert not torch.isclose(parts[0][0] / parts[0][1], whole, rtol=1e-3)


@pytest.fixture(scope="module")
def with_encoder(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("data")
    write_synthetic_dataset(root, "train", 24, seed=0, n_points=64, k_full=64, n_collision=8)
    out = tmp_path_factory.mktemp("ckpt") / "enc"
    cfg = TrainConfig(d_z=D_Z, size="small", encoder_steps=4, progress=False, threads=1)
    train("encoder", root, out, cfg)
    shutil.rmtree(out / "_work")
    return root, out


def _run(cmd: list[str], cwd: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(k, None)
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("stage", ["encoder", "diffpush"])
def test_torchrun_two_processes_train_what_one_does(
    stage: str, with_encoder: tuple[Path, Path], tmp_path: Path
) -> None:
    root, enc = with_encoder
    outs = {n: tmp_path / f"np{n}" for n in (1, 2)}
    for out in outs.values():
        shutil.copytree(enc, out)
    args = ["train", stage, *TRAIN_ARGS, "--data", str(root)]
    _run([sys.executable, "-m", "dimsam_cli.main", *args, "--out", str(outs[1])], tmp_path)
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
    _run(
        [*torchrun, "--nproc-per-node", "2", "-m", "dimsam_cli.main", *args, "--out", str(outs[2])],
        tmp_path,
    )
    logs = {n: json.loads((o / "train_log.json").read_text()) for n, o in outs.items()}
    # rank 0 alone logged (one entry each), and the second run did run on two processes
    assert [e["world_size"] for e in logs[1][1:]] == [1]
    assert [e["world_size"] for e in logs[2][1:]] == [2]
    for component in WRITES[stage]:
        w1 = load_file(str(outs[1] / component / "model.safetensors"))
        w2 = load_file(str(outs[2] / component / "model.safetensors"))
        w0 = load_file(str(enc / component / "model.safetensors")) if stage == "encoder" else {}
        assert w1.keys() == w2.keys()
        for k, a in w1.items():
            if a.is_floating_point():
                scale = float(a.abs().max().clamp_min(1e-3))
                assert float((a - w2[k]).abs().max()) <= 1e-5 * scale, f"{component}.{k}"
        # the retrained encoder moved away from the copied one: the comparison is of training
        assert not w0 or any(not torch.equal(w0[k], w1[k]) for k in w1)
    m1, m2 = (json.loads((o / WRITES[stage][0] / "config.json").read_text()) for o in outs.values())
    l1, l2 = m1["extra"]["metrics"]["final_loss_ema"], m2["extra"]["metrics"]["final_loss_ema"]
    assert l1 == pytest.approx(l2, rel=1e-5)
