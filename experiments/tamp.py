"""One microwave TAMP episode: a seeded task, its observation, the plan, its execution with
the full arm in the same scene, and the judgement on ground truth.

The planner gets what a robot would have (`sim.tasks.TaskInstance.known`: the boxes' sizes
and poses, the robot's start; and the observed cloud); the asset and its door angle are used
only to observe, to execute and to judge.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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

    def planner(self) -> PlannerConfig:
        return PlannerConfig(sampling=self.sampling, seed=self.seed, max_time=self.max_time)


def problem_of(task: TaskInstance) -> MicrowaveProblem:
    """What the planner is told, and sees, of `task`."""
    asset = ArticulatedAsset.from_dict(dict(task.scene.asset))
    pose = np.asarray(task.scene.object_pose)
    cloud = observe(
        asset, pose, task.scene.door_angle, viewpoint=task.viewpoint_seed, seed=task.seed
    )
    boxes = {n: KnownBox.from_dict(n, d) for n, d in task.known().items()}
    return MicrowaveProblem(
        clouds=[cloud],
        boxes=boxes,
        rail_x=task.rail_x,
        goal_door=task.goal_door,
        goal_stowed=list(task.goal_stowed),
    )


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
        from experiments.tamp_execution import execute_plan

        row["execution"] = execute_plan(task, plan, gif=cfg.gif)
        row["executed"] = bool(row["execution"]["judgement"]["success"])
    row["wall_s"] = round(time.perf_counter() - t0, 2)
    return row


__all__ = ["MicrowavePlan", "TampConfig", "problem_of", "run_episode"]
