"""Arm motion for the Panda on its rail: checked IK and collision-free joint-space planning.

Public API::

    from planner_client.motion import MotionConfig, plan_motion, solve_ik
    q = solve_ik(panda, pos, orn, rng=np.random.default_rng(0), obstacles=[box])
    plan = plan_motion(panda, panda.config(), q, obstacles=[box], config=MotionConfig(seed=0))
    plan.solved, plan.path  # [n, 8] = [rail, 7 arm joints], steps <= config.resolution

Grasping and carrying (`grasp.py`, `Attachment`)::

    g = next(sample_grasps(size, rng))
    gc = grasp_configs(panda, box_pose7, size, g, rng, obstacles, 0.01, box_body=box)
    plan_motion(panda, q_lifted, q_goal, obstacles, cfg, attachment=gc.attachment(size))
"""

from planner_client.motion.collision import (
    CONFIG_JOINTS,
    DOF,
    Attachment,
    CollisionChecker,
    joint_limits,
    preserved_configuration,
)
from planner_client.motion.grasp import (
    MAX_GRASP_WIDTH,
    Grasp,
    GraspConfs,
    PlaceConfs,
    cartesian_path,
    grasp_configs,
    hand_pose,
    object_in_hand,
    place_configs,
    pregrasp_pose,
    sample_grasps,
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
    "MAX_GRASP_WIDTH",
    "Attachment",
    "CollisionChecker",
    "Grasp",
    "GraspConfs",
    "PlaceConfs",
    "cartesian_path",
    "grasp_configs",
    "hand_pose",
    "object_in_hand",
    "place_configs",
    "pregrasp_pose",
    "sample_grasps",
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
