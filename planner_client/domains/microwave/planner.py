"""Plan a microwave task: read the observation, build the streams, run Adaptive, and turn the
plan into the steps an executor runs (joint paths, finger closings and openings).

```python
plan = plan_task(problem, client, PlannerConfig(sampling="conditional", seed=0))
plan.status, plan.actions, plan.steps, plan.stats
```
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from planner_client.domains.microwave.metered import MeteredClient
from planner_client.domains.microwave.problem import make_problem
from planner_client.domains.microwave.streams import MicrowaveStreams, StreamConfig
from planner_client.domains.microwave.world import (
    LatentState,
    MicrowaveProblem,
    PlanningScene,
)
from planner_client.samplers import PushSampler, get_protocol, overridden
from planner_client.samplers.protocols import Protocol
from planner_client.tamp import AdaptiveConfig, solve
from shared_schemas.client import SamplerClientBase

HIGH_LEVEL = ("move", "stow", "push")  # the paper's counted actions


@dataclass(frozen=True)
class PlannerConfig:
    """One planning run. The engine's choices are the paper's (Adaptive, search-sample
    ratio 1/15, weighted A* with the FF heuristic)."""

    sampling: str = "conditional"
    seed: int = 0
    max_time: float = 120.0
    protocol: str = "headline"
    search_sample_ratio: float = 1.0 / 15.0
    planner: str = "pyperplan"
    weight: float = 2.0
    motion_time_s: float = 1.5
    push_fallbacks: int = 4
    # the protocol's guided decision (which the forward sampler shares), overridden
    push_candidates: int | None = None
    push_steps: int | None = None

    def __post_init__(self) -> None:
        self.sampling_protocol()  # a bad name or override fails here, naming it
        StreamConfig(sampling=self.sampling)
        if not self.max_time > 0:
            raise ValueError(f"max_time must be > 0, got {self.max_time!r}")

    def sampling_protocol(self) -> Protocol:
        """The named protocol with the push overrides applied."""
        base = get_protocol(self.protocol)
        guided = overridden(base.guided, candidates=self.push_candidates, steps=self.push_steps)
        return base.model_copy(update={"guided": guided})

    def stream_config(self) -> StreamConfig:
        return StreamConfig(
            sampling=self.sampling,
            seed=self.seed,
            motion_time_s=self.motion_time_s,
            push_fallbacks=self.push_fallbacks,
        )


@dataclass
class ExecStep:
    """One thing the executor does: follow a joint path (`path` [n, 8], optional `times`),
    close the fingers on a box (`grasp`) or open them (`release`)."""

    kind: str  # "follow", "grasp" or "release"
    action: int  # index of the plan action it belongs to
    label: str
    path: np.ndarray | None = None
    times: np.ndarray | None = None
    box: str | None = None


@dataclass
class PlanAction:
    name: str
    args: list[str]  # short descriptions of the parameters

    def __str__(self) -> str:
        return f"{self.name}({', '.join(self.args)})"


@dataclass
class MicrowavePlan:
    status: str  # "solved", "unsolvable" or "timeout"
    actions: list[PlanAction]
    steps: list[ExecStep]
    planning_time_s: float
    stats: dict[str, Any]
    sampler: dict[str, Any]  # requests and seconds per service operation
    predicted: list[dict[str, Any]] = field(default_factory=list)  # per push: predictions
    # box -> the pose its plan's last Stow puts it at (how a robot tells a stow it executed)
    stow_targets: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def solved(self) -> bool:
        return self.status == "solved"

    @property
    def high_level_actions(self) -> int:
        return sum(a.name in HIGH_LEVEL for a in self.actions)

    def summary(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "actions": [str(a) for a in self.actions],
            "high_level_actions": self.high_level_actions,
            "planning_time_s": round(self.planning_time_s, 3),
            "stats": self.stats,
            "sampler": self.sampler,
            "pushes": self.predicted,
        }


def read_initial(sampler: PushSampler, problem: MicrowaveProblem) -> tuple[LatentState, Any]:
    """The observed latent state from the observation (the protocol's views)."""
    views = sampler.protocol.guided.views
    if len(problem.clouds) < views:
        raise ValueError(f"clouds: the protocol reads {views} views, got {len(problem.clouds)}")
    reading = sampler.read([problem.clouds[:views]])[0]
    state = LatentState(
        reading.z[0], plane=None, observed=True, surface=None, predicted_angle=reading.angle
    )
    return state, reading


def plan_task(
    problem: MicrowaveProblem, client: SamplerClientBase, cfg: PlannerConfig | None = None
) -> MicrowavePlan:
    """Plan `problem` with the samplers behind `client`; never touches ground truth."""
    cfg = cfg or PlannerConfig()
    metered = MeteredClient(client)
    t0 = time.perf_counter()
    with planning_streams(problem, metered, cfg) as streams:
        z0 = streams.z0
        tamp = make_problem(problem, z0)
        sol = solve(
            tamp,
            streams.streams(),
            AdaptiveConfig(
                search_sample_ratio=cfg.search_sample_ratio,
                planner=cfg.planner,
                weight=cfg.weight,
                max_time=cfg.max_time,
                seed=cfg.seed,
            ),
        )
        elapsed = time.perf_counter() - t0
        stats = sol.stats.to_dict()
        if not sol.solved:
            return MicrowavePlan(sol.status, [], [], elapsed, stats, metered.summary())
        values = sol.plan_values()
        actions, steps, predicted = plan_steps(values)
        return MicrowavePlan("solved", actions, steps, elapsed, stats, metered.summary(),
                             predicted, stow_targets(values))  # fmt: skip


@contextmanager
def planning_streams(
    problem: MicrowaveProblem, client: SamplerClientBase, cfg: PlannerConfig | None = None
) -> Iterator[MicrowaveStreams]:
    """The streams a plan of `problem` draws from (their scene closed after): the planning
    scene, the observation read into the observed state z0 (`streams.z0`)."""
    cfg = cfg or PlannerConfig()
    sampler = PushSampler(client, cfg.sampling_protocol())
    scene = PlanningScene(problem)
    try:
        z0, reading = read_initial(sampler, problem)
        z0.surface = np.asarray(reading.cloud, dtype=np.float64)
        yield MicrowaveStreams(scene, sampler, (z0, reading), cfg.stream_config())
    finally:
        scene.close()


def plan_steps(
    plan: list[tuple[str, tuple[Any, ...]]],
) -> tuple[list[PlanAction], list[ExecStep], list[dict[str, Any]]]:
    """The executor's steps of a plan (its actions with their Python values)."""
    actions: list[PlanAction] = []
    steps: list[ExecStep] = []
    predicted: list[dict[str, Any]] = []
    for i, (name, args) in enumerate(plan):
        if name in ("move", "stow"):
            b, p1, p2, t, _o, _z = args
            actions.append(PlanAction(name, [b.name, f"{p1!r} -> {p2!r}"]))
            for seg, path, _held in t.segments:
                if path is not None and len(path):
                    steps.append(ExecStep("follow", i, f"{name}:{seg}", path=path))
                if seg == "approach":
                    steps.append(ExecStep("grasp", i, f"{name}:grasp", box=b.name))
                if seg == "lower":
                    steps.append(ExecStep("release", i, f"{name}:release", box=b.name))
        elif name == "push":
            _o, z1, tr, z2 = args
            actions.append(PlanAction(name, [f"{z1!r} -> {z2!r}", f"{tr!r}"]))
            steps.append(ExecStep("follow", i, "push:to_start", path=tr.to_start))
            steps.append(ExecStep("follow", i, "push", path=tr.path, times=tr.times))
            steps.append(ExecStep("follow", i, "push:to_rest", path=tr.to_rest))
            predicted.append(
                {
                    "goal": tr.goal,
                    "predicted_angle": tr.predicted_angle,
                    "p_goal": tr.p_goal,
                    "mirrored": tr.plane is not None,
                }
            )
        else:  # pragma: no cover - the domain has no other actions
            raise ValueError(f"unknown action {name!r}")
    return actions, steps, predicted


def stow_targets(plan: list[tuple[str, tuple[Any, ...]]]) -> dict[str, np.ndarray]:
    """Box -> the pose the plan's Stow leaves it at (a later Move of the box undoes it)."""
    out: dict[str, np.ndarray] = {}
    for name, args in plan:
        if name in ("move", "stow"):
            out.pop(args[0].name, None)
            if name == "stow":
                out[args[0].name] = np.asarray(args[2].pose)
    return out


def step_dict(s: ExecStep) -> dict[str, Any]:
    d = asdict(s)
    d["path"] = None if s.path is None else s.path.tolist()
    d["times"] = None if s.times is None else s.times.tolist()
    return d
