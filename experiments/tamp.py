"""One microwave TAMP episode: a seeded task, its observation, the plan, its execution with
the full arm in the same scene, and the judgement on ground truth.

The planner gets what a robot would have (`sim.tasks.TaskInstance.known`: the boxes' sizes
and poses, the robot's start; and the observed cloud); the asset and its door angle are used
only to observe, to execute and to judge.

After the first plan executes, the robot looks again and re-plans from what it sees (a new
cloud of the door where it now is, the boxes where they now are, the goal less the boxes it
saw land where its Stow put them), up to `replans` times; a plan with no actions means the
planner finds the goal already holds. The first execution's judgement is the paper's ESR
(open loop); the judgement after the re-plans is the closed-loop one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from planner_client.domains.microwave import (
    KnownBox,
    MicrowavePlan,
    MicrowaveProblem,
    PlannerConfig,
    plan_task,
)
from shared_schemas.client import SamplerClientBase
from sim.objects.urdf_asset import ArticulatedAsset
from sim.push.execute import observe
from sim.tasks import TaskInstance, sample_task

if TYPE_CHECKING:  # pybullet scenes load only when an episode executes
    from experiments.tamp_execution import SceneRun


@dataclass(frozen=True)
class TampConfig:
    """One episode: the task and seed, how the planner samples, and where the GIF goes."""

    task: str = "stow-close-b"
    seed: int = 0
    sampling: str = "conditional"
    max_time: float = 120.0
    asset: str | None = None  # a door URDF (None: the seed's held-out procedural asset)
    gif: str | None = None
    execute: bool = True
    replans: int = 2  # looks again and plans again after executing, at most this often

    def __post_init__(self) -> None:
        if self.replans < 0:
            raise ValueError(f"replans must be >= 0, got {self.replans}")

    def planner(self) -> PlannerConfig:
        return PlannerConfig(sampling=self.sampling, seed=self.seed, max_time=self.max_time)


def problem_of(task: TaskInstance) -> MicrowaveProblem:
    """What the planner is told, and sees, of `task` at its start."""
    poses = {n: np.asarray(d["pose"]) for n, d in task.known().items()}
    return _told(task, task.scene.door_angle, poses, list(task.goal_stowed), 0, task.rail_x)


STOWED_TOL = 0.03  # m: a box this close to where its Stow put it counts as stowed


def observed_again(
    task: TaskInstance,
    door_angle: float,
    poses: dict[str, np.ndarray],
    stowed: set[str],
    look: int,
    rail_x: float | None = None,
) -> MicrowaveProblem | None:
    """What the robot is told and sees after executing: a new cloud of the door at
    `door_angle` (the same viewpoint, fresh sensor noise), the boxes at their `poses`, the
    goal less the boxes in `stowed`, the robot's carriage at `rail_x` (None: where the task
    started it; a plan can leave it elsewhere, clear of a door opened wide); None when no
    goal is left."""
    left = [b for b in task.goal_stowed if b not in stowed]
    if task.goal_door is None and not left:
        return None
    return _told(task, door_angle, poses, left, look, task.rail_x if rail_x is None else rail_x)


def _told(
    task: TaskInstance,
    door_angle: float,
    poses: dict[str, np.ndarray],
    goal_stowed: list[str],
    look: int,
    rail_x: float,
) -> MicrowaveProblem:
    """The observation of look `look` (0: the first; each its own sensor noise) with the
    boxes' sizes and `poses` and the task's goal."""
    asset = ArticulatedAsset.from_dict(dict(task.scene.asset))
    cloud = observe(asset, np.asarray(task.scene.object_pose), door_angle,
                    viewpoint=task.viewpoint_seed, seed=task.seed + 7919 * look)  # fmt: skip
    boxes = {n: KnownBox.from_dict(n, {"size": d["size"], "pose": list(poses[n])})
             for n, d in task.known().items()}  # fmt: skip
    return MicrowaveProblem(clouds=[cloud], boxes=boxes, rail_x=rail_x,
                            goal_door=task.goal_door, goal_stowed=goal_stowed)  # fmt: skip


def seen_stowed(plan: MicrowavePlan, poses: dict[str, np.ndarray]) -> set[str]:
    """The boxes the plan stowed that the robot sees where their Stow put them."""
    return {
        b
        for b, target in plan.stow_targets.items()
        if np.linalg.norm(np.asarray(poses[b][:3]) - target[:3]) < STOWED_TOL
    }


def load_asset(path: str | None) -> ArticulatedAsset | None:
    if path is None:
        return None
    from sim.objects.urdf_asset import load_urdf_asset

    if not Path(path).is_file():
        raise ValueError(f"asset: no such URDF file {path!r}")
    return load_urdf_asset(path)


def run_episode(client: SamplerClientBase, cfg: TampConfig) -> dict[str, Any]:
    """Plan (and execute, and judge) one seeded task."""
    t0 = time.perf_counter()
    task = sample_task(cfg.task, cfg.seed, load_asset(cfg.asset))
    problem = problem_of(task)
    plan = plan_task(problem, client, cfg.planner())
    row: dict[str, Any] = {
        "task": cfg.task,
        "seed": cfg.seed,
        "sampling": cfg.sampling,
        "asset": task.scene.asset["asset_id"],
        "initial_angle": task.scene.door_angle,
        "plan": plan.summary(),
        "planned": plan.solved,
    }
    if plan.solved and cfg.execute:
        from experiments.tamp_execution import SceneRun

        with SceneRun(task, frames=cfg.gif is not None) as run:
            row["execution"] = run.execute(plan)
            row["executed"] = bool(row["execution"]["judgement"]["success"])
            row["closed_loop"] = closed_loop(client, cfg, task, run, plan)
            gif = run.save(cfg.gif) if cfg.gif else None
        row["execution"]["gif"] = None if gif is None else str(gif)
        row["success"] = row["closed_loop"]["success"]
    row["wall_s"] = round(time.perf_counter() - t0, 2)
    return row


def closed_loop(
    client: SamplerClientBase,
    cfg: TampConfig,
    task: TaskInstance,
    run: SceneRun,
    plan: MicrowavePlan,
) -> dict[str, Any]:
    """Look again and re-plan after `plan` executed in `run`, up to cfg.replans times."""
    stowed: set[str] = set()
    attempts: list[dict[str, Any]] = []
    last = plan
    for look in range(1, cfg.replans + 1):
        poses = run.box_poses()
        stowed |= seen_stowed(last, poses)
        rail = round(float(run.ex.config()[0]), 3)
        problem = observed_again(task, run.door_angle(), poses, stowed, look, rail)
        if problem is None:
            break
        pcfg = replace(cfg.planner(), seed=cfg.seed + 100_003 * look)
        again = plan_task(problem, client, pcfg)
        attempt: dict[str, Any] = {"look": look, "plan": again.summary()}
        attempts.append(attempt)
        if not again.solved or not again.actions:
            break  # nothing more the planner can do, or it sees the goal reached
        attempt["execution"] = run.execute(again)
        last = again
    verdict = run.judge().to_dict()
    return {
        "replans": sum(1 for a in attempts if "execution" in a),
        "looks": attempts,
        "replanning_time_s": round(sum(a["plan"]["planning_time_s"] for a in attempts), 3),
        "judgement": verdict,
        "success": bool(verdict["success"]),
    }


__all__ = ["MicrowavePlan", "TampConfig", "problem_of", "run_episode"]
