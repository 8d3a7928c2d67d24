"""Asset registry: enough distinct train assets, disjoint held-out set, cache dir."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from sim.objects.assets import get_asset, get_assets


def test_train_and_heldout_are_disjoint() -> None:
    train = get_assets("train")
    held = get_assets("heldout")
    assert len(train) >= 40 and len(held) >= 8
    assert not {a.asset_id for a in train} & {a.asset_id for a in held}

    def key(a):  # geometry + dynamics, seed-free
        pr = dict(a.params)
        pr.pop("generator_seed")
        pr.pop("split")
        return tuple(sorted((k, str(v)) for k, v in pr.items()))

    assert len({key(a) for a in train}) == len(train)  # all distinct
    assert not {key(a) for a in train} & {key(a) for a in held}
    assert not {Path(a.urdf_path).read_text() for a in train} & {
        Path(a.urdf_path).read_text() for a in held
    }


def test_assets_written_to_cache_dir(_asset_cache: Path) -> None:
    a = get_assets("train", 1)[0]
    assert Path(a.urdf_path).parent == Path(os.environ["DIMSAM_ASSET_DIR"])
    assert Path(a.urdf_path).is_file()
    b = get_asset(a.asset_id)
    assert b == a


def test_bad_ids() -> None:
    with pytest.raises(ValueError, match="split"):
        get_assets("validation")
    with pytest.raises(ValueError, match="asset_id"):
        get_asset("microwave_7")
