"""Rescoring saved Table I candidates in other door frames reproduces Table I's own pick."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from experiments import frame_rescore, ranking  # noqa: E402
from experiments.ranking import AuditConfig  # noqa: E402


@pytest.fixture(scope="module")
def saved(bundle, client, tiny, tmp_path_factory):
    """A Table I audit (headline protocol, tiny) saved for rescoring; the bundle declares no
    mirror plane, so its candidates are all read as observed."""
    p = tiny(candidates=3, retries=0)
    path = tmp_path_factory.mktemp("audit") / "a.npz"
    res = ranking.run(
        client, AuditConfig(episodes=4, seed=2, protocol=p, kinematic=False, save=path)
    )
    return bundle, res, path


def test_joint_frame_is_table1s_pick(saved) -> None:
    b, audit, path = saved
    res = frame_rescore.run(b, [path, path])
    # Table I (and so the audit) scores in the joint frame: rescoring there gives its pick
    assert res["pick_error"]["joint"] == pytest.approx(audit["errors"]["picked_by_outcome"]["mean"])
    assert res["files"][0]["true"]["origin_error_m"] < 1e-6
    assert res["files"][0]["joint"]["origin_error_m"] > 0.0
    assert res["episodes"] == 8
    j = res["joint_vs_z1"]
    assert j["better"] + j["worse"] <= 8 and np.isfinite(j["mean_diff"])
    assert "joint - z1" in frame_rescore.format_table(res)


def test_rescoring_in_another_frame_changes_the_predictions(saved) -> None:
    b, _, path = saved
    r = frame_rescore.rescore_file(b, frame_rescore.load_saved(path))
    assert set(r) == set(frame_rescore.FRAMES)
    assert r["z1"]["outcome_mae"] != r["joint"]["outcome_mae"] != r["true"]["outcome_mae"]


def test_rescore_refuses_what_it_cannot_rescore(saved, tmp_path) -> None:
    b, _, path = saved
    d = dict(np.load(path))
    del d["zT"], d["hinge_origin"]
    old = tmp_path / "old.npz"
    np.savez(old, **d)
    with pytest.raises(ValueError, match="missing zT, hinge_origin"):
        frame_rescore.run(b, [old])
    with pytest.raises(ValueError, match="at least one"):
        frame_rescore.run(b, [])
    # an audit that pooled the mirror reading is not rescored as if it had not
    d = dict(np.load(path))
    d["branch"] = np.array([0, 0, 1])
    mirrored = tmp_path / "mirrored.npz"
    np.savez(mirrored, **d)
    with pytest.raises(ValueError, match="mirror"):
        frame_rescore.run(b, [mirrored])
