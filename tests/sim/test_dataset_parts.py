"""`dimsam collect --shard K/N`: disjoint parts that merge into a single run's dataset."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from dimsam_cli.main import app
from sim.dataset.collect import CollectConfig, ShardPart, collect, merge_parts
from sim.dataset.format import MANIFEST, load_split, read_npz

# 4 slots in file shards of 1, so 3 parts are uneven: part 0 holds shards 0 and 3
TINY = dict(
    trajectories=4,
    shard_size=1,
    n_points=64,
    n_full=64,
    collision_per_traj=2,
    n_assets=4,
    workers=1,
)
CLI_TINY = [
    "--split", "train", "--trajectories", "4", "--shard-size", "1", "--n-points", "64",
    "--n-full", "64", "--collision-per-traj", "2", "--n-assets", "4", "--workers", "1",
    "--no-progress",
]  # fmt: skip


@pytest.fixture(scope="module")
def single(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("single")
    collect(root, CollectConfig(**TINY), progress=False)
    return root


def _without_run_details(m: dict[str, Any]) -> dict[str, Any]:
    """A manifest less what differs between two identical runs (wall times, machine)."""
    m = json.loads(json.dumps(m))
    for k in ("timing", "environment"):
        m.pop(k)
    for e in m["shards"]:
        e.pop("seconds")
    return m


def _assert_same_dataset(a: Path, b: Path) -> None:
    files = sorted(p.name for p in (a / "train").glob("*.npz"))
    assert files == sorted(p.name for p in (b / "train").glob("*.npz"))
    for name in files:
        xa, ma = read_npz(a / "train" / name)
        xb, mb = read_npz(b / "train" / name)
        assert ma == mb and xa.keys() == xb.keys(), name
        for k in xa:
            np.testing.assert_array_equal(xa[k], xb[k], err_msg=f"{name}:{k}")
    ma = json.loads((a / "train" / MANIFEST).read_text())
    mb = json.loads((b / "train" / MANIFEST).read_text())
    assert _without_run_details(ma) == _without_run_details(mb)
    da, db = load_split(a, "train"), load_split(b, "train")
    for k, v in da.items():
        if isinstance(v, np.ndarray):
            np.testing.assert_array_equal(v, db[k], err_msg=k)
    for k, v in da["collision"].items():
        np.testing.assert_array_equal(v, db["collision"][k], err_msg=f"collision/{k}")


def test_parts_in_one_directory_merge_into_the_single_run(single: Path, tmp_path: Path) -> None:
    cfg = CollectConfig(**TINY)
    seen: list[int] = []
    for k in (2, 0, 1):  # any order; the last to finish merges
        m = collect(tmp_path, cfg, progress=False, part=ShardPart(k, 3))
        assert m["complete"] and m["part"]["shards"] == list(range(k, 4, 3))
        seen += m["part"]["shards"]
        assert (m["merged"] is not None) == (k == 1)
        if k == 2:
            with pytest.raises(ValueError, match="parts of a sharded collection"):
                load_split(tmp_path, "train")
    assert sorted(seen) == [0, 1, 2, 3]  # disjoint and covering
    _assert_same_dataset(single, tmp_path)
    # a part rerun resumes (nothing to redo) and merges again to the same dataset
    m = collect(tmp_path, cfg, progress=False, part=ShardPart(0, 3))
    assert m["merged"] is not None
    _assert_same_dataset(single, tmp_path)


def test_parts_collected_apart_merge_with_the_cli(single: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    roots = [tmp_path / f"machine{k}" for k in range(3)]
    for k, root in enumerate(roots):
        r = runner.invoke(app, ["collect", "--out", str(root), "--shard", f"{k}/3", *CLI_TINY])
        assert r.exit_code == 0, r.output
        assert f"part {k}/3 done" in r.output
    r = runner.invoke(app, ["collect", "--out", str(roots[0]), *CLI_TINY, "--merge", str(roots[1])])
    assert r.exit_code != 0 and "2/3 missing" in r.output
    merged = tmp_path / "merged"
    args = ["collect", "--out", str(merged), "--split", "train"]
    r = runner.invoke(app, [*args, *(a for root in roots for a in ("--merge", str(root)))])
    assert r.exit_code == 0, r.output
    _assert_same_dataset(single, merged)


def test_parts_of_different_collections_do_not_merge(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    collect(a, CollectConfig(**TINY), progress=False, part=ShardPart(0, 2))
    collect(b, CollectConfig(**{**TINY, "seed": 1}), progress=False, part=ShardPart(1, 2))
    with pytest.raises(ValueError, match="different collections"):
        merge_parts(a / "train", [b / "train"])
    assert not (a / "train" / MANIFEST).exists()


@pytest.mark.parametrize("spec", ["0/0", "3/2", "2/2", "x", "1", "-1/2", "1/2/3"])
def test_bad_shard_specs_name_the_option(spec: str, tmp_path: Path) -> None:
    r = CliRunner().invoke(app, ["collect", "--out", str(tmp_path), "--shard", spec, *CLI_TINY])
    assert r.exit_code == 2 and "--shard" in r.output and "K/N" in r.output, r.output
    assert not (tmp_path / "train").exists()


def test_a_part_with_no_shards_is_refused(tmp_path: Path) -> None:
    r = CliRunner().invoke(app, ["collect", "--out", str(tmp_path), "--shard", "4/5", *CLI_TINY])
    assert r.exit_code == 2 and "--shard" in r.output and "no file shards" in r.output, r.output


def test_shard_part_parse_and_files() -> None:
    assert ShardPart.parse(" 1 / 3 ") == ShardPart(1, 3)
    assert ShardPart(1, 3).shards(8) == [1, 4, 7]
