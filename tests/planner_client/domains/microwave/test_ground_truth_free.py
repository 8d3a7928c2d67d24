"""The planner sees the microwave only through point clouds: its modules reach no ground
truth, and its PyBullet client never holds the object."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet")

PKG = Path(__file__).resolve().parents[4] / "planner_client" / "domains" / "microwave"
# where the simulator keeps its ground truth: assets, their world, the tasks, observing
GROUND_TRUTH = ("sim.world", "sim.objects", "sim.tasks", "sim.push", "sim.perception.observe")


def test_no_module_of_the_domain_imports_ground_truth() -> None:
    for path in sorted(PKG.glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            bad = [n for n in names if n.startswith(GROUND_TRUTH)]
            assert not bad, f"{path.name}:{node.lineno} imports {bad}"


def test_the_planning_client_holds_table_robot_and_boxes_only() -> None:
    from planner_client.domains.microwave.world import (
        KnownBox,
        LatentState,
        MicrowaveProblem,
        PlanningScene,
    )

    cloud = np.random.default_rng(0).uniform([-0.2, 0.7, 0.45], [0.2, 1.0, 0.75], (600, 3))
    box = KnownBox("object_0", np.array([0.04, 0.04, 0.08]), np.array([0.3, 0.6, 0.49, 0, 0, 0, 1]))
    problem = MicrowaveProblem([cloud], {"object_0": box}, rail_x=0.0)
    scene = PlanningScene(problem)
    try:
        state = LatentState(np.zeros(4), observed=True, surface=cloud)
        scene.state_obstacle(state)
        c = scene.client
        names = [c.getBodyInfo(c.getBodyUniqueId(i))[1].decode() for i in range(c.getNumBodies())]
    finally:
        scene.close()
    # table, one box, the robot, the cloud's mesh: no articulated object anywhere
    assert names.count("panda_on_rail") == 1 and len(names) == 4
    assert not any("mw_" in n or "microwave" in n for n in names)
