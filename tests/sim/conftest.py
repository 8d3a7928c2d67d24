# ruff: noqa: E501  (long lines are URDF text)
"""Shared fixtures: a private asset cache and a hand-written external URDF (not generated)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session", autouse=True)
def _asset_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("dimsam_assets")
    os.environ["DIMSAM_ASSET_DIR"] = str(d)
    return d


DOOR_OBJ = """# door slab, door link frame: hinge on the z axis, door along -x, outer face +y
v -0.40 0.00 -0.15
v  0.00 0.00 -0.15
v  0.00 0.02 -0.15
v -0.40 0.02 -0.15
v -0.40 0.00  0.15
v  0.00 0.00  0.15
v  0.00 0.02  0.15
v -0.40 0.02  0.15
f 1 3 2
f 1 4 3
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 2 3 7
f 2 7 6
f 3 4 8
f 3 8 7
f 4 1 5
f 4 5 8
"""

# A cabinet unlike the generator's output: base frame at the body centre (not the bottom),
# front facing +y, base inertial origin offset, door mesh (OBJ), handle on a child link,
# an extra prismatic button, and a door joint whose *upper* limit (0) is closed.
CABINET_URDF = """<?xml version="1.0"?>
<robot name="hand_cabinet">
  <link name="carcass">
    <inertial><origin xyz="0.01 -0.02 0.03"/><mass value="5"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
    <collision><origin xyz="0 0 -0.14"/><geometry><box size="0.4 0.3 0.02"/></geometry></collision>
    <collision><origin xyz="0 0 0.14"/><geometry><box size="0.4 0.3 0.02"/></geometry></collision>
    <collision><origin xyz="0 -0.14 0"/><geometry><box size="0.4 0.02 0.26"/></geometry></collision>
    <collision><origin xyz="-0.19 0.01 0"/><geometry><box size="0.02 0.28 0.26"/></geometry></collision>
    <collision><origin xyz="0.19 0.01 0"/><geometry><box size="0.02 0.28 0.26"/></geometry></collision>
    <visual><origin xyz="0 0 -0.14"/><geometry><box size="0.4 0.3 0.02"/></geometry></visual>
    <visual><origin xyz="0 0 0.14"/><geometry><box size="0.4 0.3 0.02"/></geometry></visual>
    <visual><origin xyz="0 -0.14 0"/><geometry><box size="0.4 0.02 0.26"/></geometry></visual>
    <visual><origin xyz="-0.19 0.01 0"/><geometry><box size="0.02 0.28 0.26"/></geometry></visual>
    <visual><origin xyz="0.19 0.01 0"/><geometry><box size="0.02 0.28 0.26"/></geometry></visual>
  </link>
  <link name="leaf">
    <inertial><origin xyz="-0.2 0.01 0"/><mass value="0.8"/>
      <inertia ixx="0.006" ixy="0" ixz="0" iyy="0.016" iyz="0" izz="0.011"/></inertial>
    <collision><geometry><mesh filename="door.obj"/></geometry></collision>
    <visual><geometry><mesh filename="door.obj"/></geometry></visual>
  </link>
  <joint name="leaf_hinge" type="revolute">
    <parent link="carcass"/><child link="leaf"/>
    <origin xyz="0.2 0.15 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.65" upper="0.0" effort="10" velocity="3"/>
    <dynamics damping="0.05" friction="0.12"/>
  </joint>
  <link name="knob">
    <inertial><mass value="0.05"/><inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial>
    <collision><origin rpy="1.5708 0 0"/><geometry><cylinder radius="0.01" length="0.04"/></geometry></collision>
    <visual><origin rpy="1.5708 0 0"/><geometry><cylinder radius="0.01" length="0.04"/></geometry></visual>
  </link>
  <joint name="knob_mount" type="fixed">
    <parent link="leaf"/><child link="knob"/><origin xyz="-0.36 0.04 0"/>
  </joint>
  <link name="button">
    <inertial><mass value="0.01"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
    <collision><geometry><box size="0.02 0.01 0.02"/></geometry></collision>
  </link>
  <joint name="button_slide" type="prismatic">
    <parent link="carcass"/><child link="button"/><origin xyz="0.21 0.1 0.1"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.005" effort="1" velocity="0.1"/>
  </joint>
</robot>
"""


@pytest.fixture(scope="session")
def cabinet_urdf(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("cabinet")
    (d / "door.obj").write_text(DOOR_OBJ)
    path = d / "mobility.urdf"
    path.write_text(CABINET_URDF)
    return path


@pytest.fixture(scope="session")
def cabinet_text() -> str:
    return CABINET_URDF


def dense_surface(asset, object_pose, angle: float, n: int = 60000):  # type: ignore[no-untyped-def]
    """Dense area-weighted samples of the true surface (independent of the world's pool)."""
    import numpy as np

    from sim.objects.geometry import parse_link_geometry, sample_links
    from sim.world import get_world

    world = get_world()
    la = world.activate(asset, object_pose, angle)
    pts = []
    for name, local in sample_links(
        parse_link_geometry(asset.urdf_path), n, np.random.default_rng(0)
    ).items():
        if len(local) and name in la.link_index:
            t = world.link_frame(la, la.link_index[name])
            pts.append(local @ t[:3, :3].T + t[:3, 3])
    return np.concatenate(pts)


def nn_dist(a, b, cell: float = 0.02):  # type: ignore[no-untyped-def]
    """Distance from every point of a to its nearest point of b, capped at `cell` (voxel hash)."""
    import numpy as np

    keys = np.floor(b / cell).astype(np.int64)
    grid: dict[tuple[int, int, int], list[int]] = {}
    for i, k in enumerate(map(tuple, keys)):
        grid.setdefault(k, []).append(i)
    out = np.full(len(a), cell)
    offs = [(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)]
    for j, p in enumerate(a):
        k = np.floor(p / cell).astype(np.int64)
        idx = [i for o in offs for i in grid.get((k[0] + o[0], k[1] + o[1], k[2] + o[2]), [])]
        if idx:
            out[j] = min(cell, float(np.linalg.norm(b[idx] - p, axis=1).min()))
    return out


@pytest.fixture(scope="session")
def surface():  # type: ignore[no-untyped-def]
    return dense_surface


@pytest.fixture(scope="session")
def nearest():  # type: ignore[no-untyped-def]
    return nn_dist
