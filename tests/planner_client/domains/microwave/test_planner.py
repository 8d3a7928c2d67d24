"""What the planner hands the executor besides the steps: where its Stows put the boxes."""

from __future__ import annotations

import numpy as np

from planner_client.domains.microwave.planner import stow_targets
from planner_client.domains.microwave.world import BoxPose, KnownBox


def _pose(x: float, kind: str) -> BoxPose:
    return BoxPose("b", np.array([x, 0.8, 0.55, 0.0, 0.0, 0.0, 1.0]), kind)


def test_a_stow_records_its_target_and_a_later_move_undoes_it() -> None:
    b = KnownBox("b", np.full(3, 0.05), _pose(0.0, "initial").pose)
    c = KnownBox("c", np.full(3, 0.05), _pose(0.3, "initial").pose)
    stow = ("stow", (b, _pose(0.0, "initial"), _pose(0.1, "stow"), None, "mw", None))
    move = ("move", (b, _pose(0.1, "stow"), _pose(0.2, "table"), None, "mw", None))
    other = ("stow", (c, _pose(0.3, "initial"), _pose(0.12, "stow"), None, "mw", None))
    push = ("push", ("mw", None, None, None))
    got = stow_targets([stow, push, other])
    assert sorted(got) == ["b", "c"] and np.isclose(got["b"][0], 0.1)
    assert list(stow_targets([stow, move, other])) == ["c"]
