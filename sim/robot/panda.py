"""Franka Panda (pybullet_data) on a prismatic rail along world X, with a thin push tool.

A wrapper URDF (written once into the asset cache) adds `rail_base` -> `rail_joint`
(prismatic, X) -> `rail_carriage` -> fixed mount -> `panda_link0`, the arm facing +y (the
table). Joints are addressed by name. Self-collision uses URDF_USE_SELF_COLLISION |
URDF_USE_SELF_COLLISION_EXCLUDE_PARENT; link pairs that touch by construction (across a
massless fixed link) are filtered explicitly.

The push tool (the paper's real robot pushed with a thin tool mounted on its gripper): a
rigid shaft `push_tool` (radius TOOL_SHAFT_RADIUS) fixed to the side of `panda_hand`, along
the hand's -y axis (the finger-spread axis, on the side away from link 7's bulge), ending in
a sphere of radius sim.robot.gripper.TIP_RADIUS, the floating tool the data was collected
with. Its centre is the frame `push_tool_tip` (TOOL_TIP_LINK): z along the tool, away from
the hand; x the way the fingers point (the hand's z). The tip centre lies TOOL_REACH beyond
the hand's side face. The shaft leaves the hand at the height of the hand body (hand z =
TOOL_MOUNT_Z, 7.5 cm behind the grasp target) and lies beyond the fingers' travel, so a top
or side grasp keeps it above the grasp point or level with it, and outside the grasped box.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data

from sim.client import direct_client
from sim.objects.assets import _write_if_changed, asset_dir
from sim.robot.gripper import TIP_RADIUS

ARM_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
FINGER_JOINTS = ["panda_finger_joint1", "panda_finger_joint2"]
RAIL_JOINT = "rail_joint"
GRASP_LINK = "panda_grasptarget"  # between the closed fingertips
EE_LINK = GRASP_LINK  # the name callers used before the tool existed
TOOL_LINK = "push_tool"  # the shaft
TOOL_TIP_LINK = "push_tool_tip"  # the tip sphere's centre
TOOL_LINKS = (TOOL_LINK, TOOL_TIP_LINK)
TOOL_SHAFT_RADIUS = 0.005  # m
TOOL_MOUNT_Y = -0.09  # m, hand frame: the shaft starts 1.4 cm inside the hand's side face
TOOL_MOUNT_Z = 0.03  # m, hand frame: mid-height of the hand body (it spans -0.026..0.066)
TOOL_LENGTH = 0.135  # m, shaft start to the tip centre
HAND_HALF_WIDTH = 0.104  # m, the hand's collision mesh along its y axis
TOOL_REACH = -TOOL_MOUNT_Y + TOOL_LENGTH - HAND_HALF_WIDTH  # 12.1 cm beyond the hand
HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
RAIL_LIMITS = (-1.0, 1.0)
BASE_HEIGHT = 0.45  # arm base on a pedestal at table height
# Pairs joined through the massless panda_link8 / rigidly touching: never a real collision.
# The shaft is sunk into the hand (and the tip into the shaft's end): touching by design.
FILTERED_PAIRS = [
    ("panda_link7", "panda_hand"),
    ("panda_link6", "panda_hand"),
    ("panda_hand", TOOL_LINK),
    (TOOL_LINK, TOOL_TIP_LINK),
]


def tool_urdf_text() -> str:
    """The push tool's links and joints, fixed to `panda_hand`."""
    inertia = '<inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/>'
    return f"""
  <joint name="push_tool_mount" type="fixed">
    <parent link="panda_hand"/><child link="{TOOL_LINK}"/>
    <!-- z of the tool frame along the hand's -y -->
    <origin xyz="0 {TOOL_MOUNT_Y} {TOOL_MOUNT_Z}" rpy="{np.pi / 2:.9f} 0 0"/>
  </joint>
  <link name="{TOOL_LINK}">
    <inertial><origin xyz="0 0 {TOOL_LENGTH / 2}"/><mass value="0.03"/>{inertia}</inertial>
    <visual><origin xyz="0 0 {TOOL_LENGTH / 2}"/>
      <geometry><cylinder radius="{TOOL_SHAFT_RADIUS}" length="{TOOL_LENGTH}"/></geometry>
      <material name="tool"><color rgba="0.1 0.7 0.2 1"/></material></visual>
    <!-- a capsule: PyBullet turns URDF cylinders into meshes; its round ends lie inside the
         hand and inside the tip sphere -->
    <collision><origin xyz="0 0 {TOOL_LENGTH / 2}"/>
      <geometry><capsule radius="{TOOL_SHAFT_RADIUS}" length="{TOOL_LENGTH}"/></geometry>
    </collision>
  </link>
  <joint name="push_tool_tip_joint" type="fixed">
    <parent link="{TOOL_LINK}"/><child link="{TOOL_TIP_LINK}"/>
    <!-- x of the tip frame = the hand's z (where the fingers point) -->
    <origin xyz="0 0 {TOOL_LENGTH}" rpy="0 0 {np.pi / 2:.9f}"/>
  </joint>
  <link name="{TOOL_TIP_LINK}">
    <inertial><mass value="0.02"/>{inertia}</inertial>
    <visual><geometry><sphere radius="{TIP_RADIUS}"/></geometry>
      <material name="tool"/></visual>
    <collision><geometry><sphere radius="{TIP_RADIUS}"/></geometry></collision>
  </link>
"""


def wrapper_urdf_text() -> str:
    src = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    text = src.read_text()
    mesh_root = str(src.parent)
    text = text.replace("package://meshes", mesh_root + "/meshes")
    text = re.sub(r'filename="meshes/', f'filename="{mesh_root}/meshes/', text)
    rail = f"""
  <link name="rail_base">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><origin xyz="0 0 {BASE_HEIGHT / 2 - 0.02}"/>
      <geometry><box size="2.4 0.12 {BASE_HEIGHT - 0.04}"/></geometry>
      <material name="rail"><color rgba="0.3 0.3 0.32 1"/></material></visual>
  </link>
  <joint name="{RAIL_JOINT}" type="prismatic">
    <parent link="rail_base"/><child link="rail_carriage"/>
    <origin xyz="0 0 {BASE_HEIGHT - 0.02}" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="{RAIL_LIMITS[0]}" upper="{RAIL_LIMITS[1]}" effort="500" velocity="1.0"/>
  </joint>
  <link name="rail_carriage">
    <inertial><mass value="5"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.05" iyz="0" izz="0.05"/></inertial>
    <visual><geometry><box size="0.25 0.25 0.04"/></geometry>
      <material name="carriage"><color rgba="0.2 0.2 0.2 1"/></material></visual>
  </link>
  <joint name="rail_mount" type="fixed">
    <parent link="rail_carriage"/><child link="panda_link0"/>
    <origin xyz="0 0 0.02" rpy="0 0 {np.pi / 2:.6f}"/>
  </joint>
"""
    text = re.sub(r"(<robot[^>]*>)", r"\1" + rail.replace("\\", "\\\\"), text, count=1)
    text = text.replace("</robot>", tool_urdf_text() + "</robot>", 1)
    return text.replace('<robot name="panda"', '<robot name="panda_on_rail"', 1)


def wrapper_urdf_path() -> str:
    path = asset_dir() / "panda_on_rail.urdf"
    _write_if_changed(path, wrapper_urdf_text())
    return str(path)


class Panda:
    """The Panda on its rail in a given client; joints by name."""

    def __init__(self, client, base_y: float = 0.0) -> None:  # type: ignore[no-untyped-def]
        self.client = client
        flags = p.URDF_USE_SELF_COLLISION | p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
        self.body = client.loadURDF(
            wrapper_urdf_path(), [0, base_y, 0], useFixedBase=True, flags=flags
        )
        self.joint = {}
        self.link = {"rail_base": -1}
        for i in range(client.getNumJoints(self.body)):
            info = client.getJointInfo(self.body, i)
            self.joint[info[1].decode()] = i
            self.link[info[12].decode()] = i
        for a, b in FILTERED_PAIRS:
            client.setCollisionFilterPair(self.body, self.body, self.link[a], self.link[b], 0)
        self.movable = [RAIL_JOINT, *ARM_JOINTS, *FINGER_JOINTS]
        self.set_config(0.0, HOME, 0.04)

    # -- configuration --------------------------------------------------------------------
    def set_joint(self, name: str, value: float) -> None:
        if name not in self.joint:
            raise ValueError(f"no joint named {name!r}; joints: {sorted(self.joint)}")
        self.client.resetJointState(self.body, self.joint[name], float(value))

    def get_joint(self, name: str) -> float:
        return float(self.client.getJointState(self.body, self.joint[name])[0])

    def set_config(
        self, rail: float, arm: list[float] | np.ndarray, finger: float | None = None
    ) -> None:
        if len(arm) != 7:
            raise ValueError(f"arm must have 7 joint values, got {len(arm)}")
        self.set_joint(RAIL_JOINT, rail)
        for n, v in zip(ARM_JOINTS, arm, strict=True):
            self.set_joint(n, v)
        if finger is not None:
            for n in FINGER_JOINTS:
                self.set_joint(n, finger)

    def config(self) -> np.ndarray:
        """[rail, 7 arm joints]."""
        return np.array([self.get_joint(RAIL_JOINT)] + [self.get_joint(n) for n in ARM_JOINTS])

    def limits(self, name: str) -> tuple[float, float]:
        info = self.client.getJointInfo(self.body, self.joint[name])
        return float(info[8]), float(info[9])

    def ee_pose(self, link: str = GRASP_LINK) -> tuple[np.ndarray, np.ndarray]:
        """World position and xyzw orientation of `link` (default: the grasp target)."""
        st = self.client.getLinkState(
            self.body, self.link_index(link), computeForwardKinematics=True
        )
        return np.asarray(st[4]), np.asarray(st[5])

    def link_index(self, name: str) -> int:
        if name not in self.link:
            raise ValueError(f"no link named {name!r}; links: {sorted(self.link)}")
        return self.link[name]

    # -- queries --------------------------------------------------------------------------
    def self_collisions(self) -> list[tuple[str, str]]:
        """Pairs of own links in contact at the current configuration."""
        self.client.performCollisionDetection()
        names = {v: k for k, v in self.link.items()}
        pairs = set()
        # getContactPoints honours the self-collision flags and filters (closest points do not).
        for pt in self.client.getContactPoints(self.body, self.body):
            if pt[8] < 0 and pt[3] != pt[4]:
                a, b = sorted((names[pt[3]], names[pt[4]]))
                pairs.add((a, b))
        return sorted(pairs)

    def in_collision(self, others: list[int] | None = None) -> bool:
        if self.self_collisions():
            return True
        for o in others or []:
            if any(pt[8] < 0 for pt in self.client.getClosestPoints(self.body, o, 0.0)):
                return True
        return False

    def ik(
        self,
        pos: np.ndarray,
        orn: np.ndarray | None = None,
        iters: int = 200,
        link: str = GRASP_LINK,
    ) -> np.ndarray:
        """Damped IK for `link` (default: the grasp target; TOOL_TIP_LINK for the push tool),
        rail included, unchecked; returns [rail, 7 arm joints]."""
        names = [n for n in self.movable]
        lo = [self.limits(n)[0] for n in names]
        hi = [self.limits(n)[1] for n in names]
        rest = [self.get_joint(n) for n in names]
        kw = dict(
            lowerLimits=lo,
            upperLimits=hi,
            jointRanges=[b - a for a, b in zip(lo, hi, strict=True)],
            restPoses=rest,
            maxNumIterations=iters,
            residualThreshold=1e-4,
        )
        args = [self.body, self.link_index(link), [float(v) for v in pos]]
        if orn is not None:
            args.append([float(v) for v in orn])
        sol = self.client.calculateInverseKinematics(*args, **kw)
        return np.asarray(sol[:8])


def panda_in_new_client() -> Panda:
    """A Panda in a fresh DIRECT client (tests, quick checks)."""

    return Panda(direct_client())


if __name__ == "__main__":  # pragma: no cover
    r = panda_in_new_client()
    print(os.path.basename(wrapper_urdf_path()), r.joint, r.self_collisions())
