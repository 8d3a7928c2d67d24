"""The motion tests' shared scene: a Panda, a wall-like box in front of it, and two poses on
either side of the box."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pybullet as p
import pytest

from planner_client.motion import solve_ik
from sim.robot.panda import Panda, panda_in_new_client

DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # grasp frame pointing at the table
BOX_CENTER, BOX_HALF = [0.0, 0.55, 0.5], [0.05, 0.2, 0.25]


def box_body(panda: Panda, center: list[float], half: list[float]) -> int:
    col = panda.client.createCollisionShape(p.GEOM_BOX, halfExtents=half)
    return int(panda.client.createMultiBody(0, col, basePosition=center))


@pytest.fixture(scope="module")
def scene() -> Iterator[dict[str, Any]]:
    """A Panda, a wall-like box in front of it, and two collision-free poses on either side
    of the box (found by IK before the box exists, so each is a plain reach)."""
    panda = panda_in_new_client()
    try:
        rng = np.random.default_rng(0)
        qa = solve_ik(panda, [-0.4, 0.55, 0.65], DOWN, rng=rng)
        qb = solve_ik(panda, [0.4, 0.55, 0.65], DOWN, rng=rng)
        assert qa is not None and qb is not None
        box = box_body(panda, BOX_CENTER, BOX_HALF)
        yield {"panda": panda, "box": box, "qa": qa, "qb": qb}
    finally:
        panda.client.disconnect()
