"""Disembodied gripper: a small tool-tip body dragged by a fixed constraint.

Used for data collection and sampler evaluation in place of the arm: waypoints q are the
tool-tip centre in the world frame. The constraint's bounded force lets the tip be blocked by
contact (so it cannot tunnel through a door) while pushing a free door convincingly.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

TIP_RADIUS = 0.012  # m, a thin tool that fits between a door and the body
TIP_MASS = 0.2
MAX_FORCE = 40.0  # N
PARK = (0.0, 0.0, -50.0)


class DisembodiedGripper:
    def __init__(self, client, radius: float = TIP_RADIUS, max_force: float = MAX_FORCE) -> None:  # type: ignore[no-untyped-def]
        self.client = client
        self.radius = radius
        self.max_force = max_force
        col = client.createCollisionShape(p.GEOM_SPHERE, radius=radius)
        vis = client.createVisualShape(p.GEOM_SPHERE, radius=radius, rgbaColor=[0.1, 0.7, 0.2, 1])
        self.body = client.createMultiBody(TIP_MASS, col, vis, basePosition=PARK)
        client.changeDynamics(
            self.body, -1, lateralFriction=0.2, linearDamping=0.5, angularDamping=0.5
        )
        self.cid = client.createConstraint(
            self.body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], PARK
        )
        client.changeConstraint(self.cid, PARK, maxForce=max_force)

    def teleport(self, pos: np.ndarray) -> None:
        pos = [float(v) for v in pos]
        self.client.resetBasePositionAndOrientation(self.body, pos, [0, 0, 0, 1])
        self.client.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0])
        self.client.changeConstraint(self.cid, pos, maxForce=self.max_force)

    def set_target(self, pos: np.ndarray) -> None:
        self.client.changeConstraint(self.cid, [float(v) for v in pos], maxForce=self.max_force)

    def position(self) -> np.ndarray:
        return np.asarray(self.client.getBasePositionAndOrientation(self.body)[0])

    def park(self) -> None:
        self.teleport(np.asarray(PARK))
