"""Arm motion for the Panda on its rail: checked IK and collision-free joint-space planning.

Public API::

    from planner_client.motion import MotionConfig, plan_motion, solve_ik
    q = solve_ik(panda, pos, orn, rng=np.random.default_rng(0), obstacles=[box])
    plan = plan_motion(panda, panda.config(), q, obstacles=[box], config=MotionConfig(seed=0))
    plan.solved, plan.path  # [n, 8] = [rail, 7 arm joints], steps <= config.resolution
"""

from planner_client.motion.collision import (
    CONFIG_JOINTS,
    DOF,
    CollisionChecker,
    joint_limits,
    preserved_configuration,
)
from planner_client.motion.ik import orientation_error, solve_ik
from planner_client.motion.planner import (
    MotionConfig,
    MotionPlan,
    interpolate_path,
    path_is_valid,
    plan_motion,
)

__all__ = [
    "CONFIG_JOINTS",
    "DOF",
    "CollisionChecker",
    "MotionConfig",
    "MotionPlan",
    "interpolate_path",
    "joint_limits",
    "orientation_error",
    "path_is_valid",
    "plan_motion",
    "preserved_configuration",
    "solve_ik",
]
