"""solve_ik for a chosen link: the push tool's tip reaches a target (FK-checked, orientation
of the tip frame included), the grasp target stays the default, an unknown link is refused;
and grasp poses of a small box on a table keep the tool clear of the table and the box."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from planner_client.motion import joint_limits, orientation_error, solve_ik
from planner_client.motion.push import _matrix_to_quat, tool_quaternion
from sim.robot.panda import GRASP_LINK, TOOL_LINKS, TOOL_TIP_LINK, Panda, panda_in_new_client
from tests.planner_client.motion.conftest import DOWN, box_body

TABLE_TOP = 0.45


@pytest.fixture(scope="module")
def panda() -> Iterator[Panda]:
    r = panda_in_new_client()
    try:
        yield r
    finally:
        r.client.disconnect()


@pytest.mark.parametrize(
    "pos, axis",
    [([0.2, 0.6, 0.7], "push/down"), ([-0.3, 0.7, 0.6], "side+/push"), ([0.0, 0.55, 0.55], None)],
)
def test_tool_tip_reaches_the_target(panda: Panda, pos: list[float], axis: str | None) -> None:
    orn = None if axis is None else tool_quaternion(axis, np.array([0.0, 1.0, 0.0]))
    q = solve_ik(panda, pos, orn, rng=np.random.default_rng(0), link=TOOL_TIP_LINK)
    assert q is not None
    lo, hi = joint_limits(panda)
    assert np.all(q >= lo) and np.all(q <= hi)
    panda.set_config(q[0], q[1:])
    tip, tip_orn = panda.ee_pose(TOOL_TIP_LINK)
    assert np.linalg.norm(tip - pos) < 0.005
    if orn is not None:
        assert orientation_error(tip_orn, orn) < 0.05
    # the grasp target is elsewhere: the tip, not the hand, is at the target
    assert np.linalg.norm(panda.ee_pose()[0] - pos) > 0.1
    assert not panda.self_collisions()


def test_default_link_is_the_grasp_target_and_unknown_links_are_refused(panda: Panda) -> None:
    q = solve_ik(panda, [0.2, 0.5, 0.7], DOWN, rng=np.random.default_rng(1))
    assert q is not None
    panda.set_config(q[0], q[1:])
    assert np.linalg.norm(panda.ee_pose(GRASP_LINK)[0] - [0.2, 0.5, 0.7]) < 0.005
    with pytest.raises(ValueError, match="no link named"):
        solve_ik(panda, [0.2, 0.5, 0.7], rng=np.random.default_rng(1), link="gripper_tip")


def _grasp_quaternion(z: np.ndarray, y: np.ndarray) -> np.ndarray:
    """xyzw of a hand frame with fingers along z, spread along y."""
    return _matrix_to_quat(np.stack([np.cross(y, z), y, z], axis=1))


X, Y, Z = np.eye(3)


@pytest.mark.parametrize("size", [0.04, 0.06, 0.08])
@pytest.mark.parametrize(
    "grasp",
    [
        ("top", -Z, X),  # fingers down, closing along x
        ("top", -Z, Y),  # fingers down, closing along y
        ("side", Y, X),  # reaching forward, fingers closing horizontally
        ("side", Y, -X),  # the same, the hand turned half a turn
    ],
)
def test_grasping_a_small_box_keeps_the_tool_clear(
    panda: Panda, size: float, grasp: tuple[str, np.ndarray, np.ndarray]
) -> None:
    """A grasp of a cube resting on a table (top at z = 0.45): the grasp target in the cube
    (its centre; a top grasp 1 cm below its top face), fingers open around it. The tool
    must touch neither the table nor the cube."""
    kind, z, y = grasp
    c = panda.client
    centre = np.array([0.1, 0.55, TABLE_TOP + size / 2])
    table = box_body(panda, [0.1, 0.7, TABLE_TOP - 0.02], [0.4, 0.3, 0.02])
    cube = box_body(panda, centre.tolist(), [size / 2] * 3)
    try:
        target = centre + ([0, 0, size / 2 - 0.01] if kind == "top" else 0.0)
        panda.set_config(0.0, [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785], 0.04)
        q = solve_ik(panda, target, _grasp_quaternion(z, y), rng=np.random.default_rng(0))
        assert q is not None
        panda.set_config(q[0], q[1:], 0.04)  # fingers open: 8 cm between them
        for link in TOOL_LINKS:
            for body in (table, cube):
                pts = c.getClosestPoints(panda.body, body, 0.5, panda.link[link])
                assert min(pt[8] for pt in pts) > 0.003, (link, body)
    finally:
        c.removeBody(table)
        c.removeBody(cube)
