"""Inverse kinematics for a link of the Panda (by default its grasp target; the push tool's
tip for pushing), rail included, with checked answers.

PyBullet's damped least-squares IK ignores joint limits and never reports failure, so each
attempt is projected back into the limits and verified: the forward kinematics of the
returned configuration must reach the target within tolerance, the configuration must lie
within the joint limits, and it must be free of self- and obstacle collisions. Attempts
start from the current configuration, then from uniformly random seeds.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from planner_client.motion.collision import DOF, CollisionChecker, preserved_configuration
from sim.robot.panda import GRASP_LINK, Panda


def _vector(name: str, v: Sequence[float] | np.ndarray, n: int) -> np.ndarray:
    try:
        arr = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be {n} numbers: {e}") from None
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def orientation_error(q1: np.ndarray, q2: np.ndarray) -> float:
    """Rotation angle (rad) between two unit quaternions; sign-invariant (q and -q agree)."""
    return float(2.0 * np.arccos(min(1.0, abs(float(np.dot(q1, q2))))))


def _into_limits(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Wrap revolute joints by whole turns where that lands inside the limits, then clip.

    IK often returns an angle a full turn away from an equivalent in-range one."""
    q = q.copy()
    for i in range(1, DOF):  # index 0 is the prismatic rail: never wrapped
        if not lower[i] <= q[i] <= upper[i]:
            k = np.round((0.5 * (lower[i] + upper[i]) - q[i]) / (2 * np.pi))
            q[i] += 2 * np.pi * k
    clipped: np.ndarray = np.clip(q, lower, upper)
    return clipped


def solve_ik(
    panda: Panda,
    pos: Sequence[float] | np.ndarray,
    orn: Sequence[float] | np.ndarray | None = None,
    *,
    rng: np.random.Generator,
    restarts: int = 20,
    pos_tol: float = 0.005,
    orn_tol: float = 0.05,
    obstacles: Iterable[int] = (),
    margin: float = 0.0,
    iterations: int = 5,
    max_num_iterations: int = 100,
    link: str = GRASP_LINK,
) -> np.ndarray | None:
    """A configuration [rail, 7 arm joints] whose `link` reaches `pos` (and `orn`).

    Args:
        pos: target position of `link` in world coordinates (m).
        orn: optional target orientation of `link`'s frame, quaternion xyzw (normalised here).
        rng: numpy Generator for the random restart seeds (makes results reproducible).
        restarts: attempts in all; the first starts from the current configuration.
        pos_tol / orn_tol: accepted position error (m) / orientation error (rad).
        obstacles: PyBullet body ids in the robot's client the answer must not touch.
        margin: required clearance (m) from the obstacles.
        iterations: IK calls per attempt, each starting where the last one ended after it
            was projected into the joint limits.
        max_num_iterations: PyBullet's inner iteration cap per IK call.
        link: the robot link that must reach the target: `panda_grasptarget` (GRASP_LINK,
            between the fingertips) or `push_tool_tip` (sim.robot.panda.TOOL_TIP_LINK).

    Returns the configuration, or None when no attempt passed every check. The robot's
    configuration is restored before returning.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if restarts < 1:
        raise ValueError(f"restarts must be >= 1, got {restarts}")
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    if not (pos_tol > 0 and orn_tol > 0):
        raise ValueError(f"pos_tol and orn_tol must be > 0, got {pos_tol}, {orn_tol}")
    target_pos = _vector("pos", pos, 3)
    target_orn = None
    if orn is not None:
        target_orn = _vector("orn", orn, 4)
        norm = float(np.linalg.norm(target_orn))
        if norm < 1e-9:
            raise ValueError("orn quaternion has zero norm")
        target_orn = target_orn / norm
    ee = panda.link_index(link)  # ValueError naming the link when there is none
    checker = CollisionChecker(panda, obstacles, margin)
    c, body = panda.client, panda.body
    lower, upper = checker.lower, checker.upper
    args: list[object] = [body, ee, target_pos.tolist()]
    if target_orn is not None:
        args.append(target_orn.tolist())

    def reaches() -> bool:
        st = c.getLinkState(body, ee, computeForwardKinematics=True)
        if np.linalg.norm(np.asarray(st[4]) - target_pos) > pos_tol:
            return False
        return target_orn is None or orientation_error(np.asarray(st[5]), target_orn) <= orn_tol

    q: np.ndarray
    with preserved_configuration(panda):
        for attempt in range(restarts):
            if attempt == 0:
                q = np.clip(panda.config(), lower, upper)
            else:
                q = rng.uniform(lower, upper)
            checker.set(q)
            for _ in range(iterations):
                # IK starts from the joints as currently set; its answer lists every movable
                # joint (rail, arm, fingers), the first 8 being ours.
                sol = c.calculateInverseKinematics(
                    *args, maxNumIterations=max_num_iterations, residualThreshold=1e-6
                )
                q = _into_limits(np.asarray(sol[:DOF], dtype=np.float64), lower, upper)
                checker.set(q)
                if reaches():
                    break
            # Re-verify from scratch: the answer must pass every check on its own.
            checker.set(q)
            if reaches() and checker.within_limits(q) and checker.is_valid(q):
                return q
    return None
