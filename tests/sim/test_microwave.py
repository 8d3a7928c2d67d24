"""Procedural generator: determinism, structure, door convention."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
from pybullet_utils import bullet_client

from sim.objects.microwave import MicrowaveParams, generate_urdf, sample_params


def test_generator_is_deterministic() -> None:
    assert sample_params(7) == sample_params(7)
    assert generate_urdf(sample_params(7)) == generate_urdf(sample_params(7))
    assert sample_params(7) != sample_params(8)


def test_params_vary_across_seeds() -> None:
    ps = [sample_params(s) for s in range(40)]
    assert {p_.hinge for p_ in ps} == {"left", "right"}
    assert any(p_.handle for p_ in ps) and not all(p_.handle for p_ in ps)
    assert any(p_.panel_width > 0 for p_ in ps) and any(p_.panel_width == 0 for p_ in ps)
    assert len(set(ps)) == 40


def test_bad_params_raise() -> None:
    with pytest.raises(ValueError, match="hinge"):
        MicrowaveParams(hinge="top")
    with pytest.raises(ValueError, match="width"):
        MicrowaveParams(width=-1.0)


@pytest.mark.parametrize("hinge", ["left", "right"])
def test_positive_joint_opens_outwards(tmp_path, hinge: str) -> None:
    prm = MicrowaveParams(hinge=hinge, panel_width=0.1)
    path = tmp_path / "mw.urdf"
    path.write_text(generate_urdf(prm))
    c = bullet_client.BulletClient(connection_mode=p.DIRECT)
    try:
        body = c.loadURDF(str(path), useFixedBase=True)
        assert c.getNumJoints(body) == 1
        info = c.getJointInfo(body, 0)
        assert info[2] == p.JOINT_REVOLUTE and info[8] == 0.0
        c.resetJointState(body, 0, 0.0)
        closed = np.array(c.getAABB(body, 0))
        # closed door lies in front of the body, over the cavity
        assert closed[0][0] >= prm.depth / 2 - 1e-3
        c.resetJointState(body, 0, 1.2)
        opened = np.array(c.getAABB(body, 0))
        assert opened[1][0] > closed[1][0] + 0.1  # door swung out along +x
        # the hollow cavity: a ray into the open front travels past the front face
        hit = c.rayTest(
            [1.0, 0.0 if prm.panel_width == 0 else -0.05, prm.height / 2],
            [-1.0, 0.0, prm.height / 2],
        )[0]
        assert hit[3][0] < -prm.depth / 2 + prm.wall + 1e-3  # hits the back wall
    finally:
        c.disconnect()
