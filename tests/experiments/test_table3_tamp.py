"""Table III's row figures from per-run records: PSR over runs, the open-loop ESR and the
success after re-planning over solved runs."""

from __future__ import annotations

import pytest

from experiments.table3_tamp import Table3Config, markdown, summarize


def _run(seed: int, planned: bool, first: bool = False, final: bool = False, replans: int = 0):  # noqa: ANN202
    row = {
        "seed": seed,
        "planned": planned,
        "plan": {
            "status": "solved" if planned else "timeout",
            "high_level_actions": 2 if planned else 0,
            "planning_time_s": 10.0 * (seed + 1),
            "stats": {
                "stream_calls": {"a": 3, "b": seed},
                "stream_seconds": {"a": 1.0, "b": float(seed)},
            },
            "sampler": {"requests": 5, "seconds": 0.5},
        },
    }
    if planned:
        j = {"success": first}
        row |= {"execution": {"judgement": j}, "executed": first, "success": final,
                "closed_loop": {"replans": replans, "judgement": {"success": final}}}  # fmt: skip
    return row


def test_a_row_counts_open_loop_and_replanned_successes_apart() -> None:
    runs = [
        _run(0, True, first=True, final=True),
        _run(1, True, first=False, final=True, replans=1),
        _run(2, True, first=False, final=False, replans=2),
        _run(3, False),
    ]
    r = summarize("Close c*", runs)
    assert r["psr"] == 0.75 and r["actions"] == 2.0
    assert r["esr"] == pytest.approx(1 / 3) and r["esr_replanning"] == pytest.approx(2 / 3)
    assert r["replans_mean"] == 1.0 and r["planning_s_median"] == 25.0
    assert [f["seed"] for f in r["failures"]] == [2, 3]
    assert r["stream_s_mean"] == {"b": 1.5, "a": 1.0}  # the slowest stream first
    assert list(r["stream_s_mean"]) == ["b", "a"]
    line = markdown({"table": [r]}).splitlines()[-1]
    assert line.startswith("| Close c* | 2.00 | 0.75 | 0.33 | 0.67 (1.0) | 25 / ")


def test_the_replans_default_is_the_episode_default() -> None:
    from experiments.tamp import TampConfig

    assert Table3Config().replans == TampConfig().replans
    with pytest.raises(ValueError, match="replans"):
        TampConfig(replans=-1)
