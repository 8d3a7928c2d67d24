"""The planner's learned `cfree-push` check (Unsafe(push)) against each microwave task's known
box, scored with the task's design as the truth.

`dimsam eval collision-pushes --seeds 0-23`: for each task seed the planner's own streams
(`planning_streams`) read the observation into the observed state, and ONE guided sampler
decision is drawn from it towards a door goal. Its preferred `candidates` pushes that the
streams would try (p_goal >= 0.5) become the predicted states z_2..z_T, decoded as the
planner decodes them, and the task's box is asked about two ways:
- "push": `push_states_hit_box`, what `cfree-push` ships: one question for the whole push,
  asked at every state once any state comes within PUSH_BROAD_PHASE of the box;
- "per state": `states_hit_box`, the rule before: each state with its own BROAD_PHASE.
A push is flagged when the rule says the box is hit at any of its states.

Why the design is the truth (sim/tasks.py `_sample_box`): Close's obstacle is placed where
the door hits it at some angle below the observed one, so every push that takes the door
to fully_closed sweeps through it; Stow-Close-B's object is where the door hits it at some
angle above the observed one, so every push to fully_open does; Stow-Close's object is
clear of the door at every angle, so no push (either goal) meets it. There a flag is a
catch, here a false alarm. The pushes are judged as drawn (no arm planning, no
simulation): the question is what the check says about the states the planner would ask
it about, not whether the push would execute.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from experiments.tamp import problem_of
from planner_client.domains.microwave import PlannerConfig
from planner_client.domains.microwave.learned_collision import (
    push_states_hit_box,
    states_hit_box,
)
from planner_client.domains.microwave.planner import planning_streams
from planner_client.domains.microwave.world import KnownBox
from shared_schemas.client import SamplerClientBase
from sim.tasks import RANGES, TASKS, sample_task

GOALS = ("fully_closed", "fully_open")
RULES = ("push", "per_state")
DEFAULT_CASES: tuple[tuple[str, str], ...] = (
    ("close", "fully_closed"),
    ("stow-close-b", "fully_open"),
    ("stow-close", "fully_closed"),
    ("stow-close", "fully_open"),
)
P_GOAL_MIN = 0.5  # the streams skip candidates predicted to miss their goal (streams.push_gen)


def design_truth(task: str, goal: str) -> bool | None:
    """Whether every push of `task` towards `goal` truly hits the task's box, by the task's
    design: True (hit), False (clear), None (the design says nothing: e.g. Close's obstacle
    against an opening push is not placed to be clear of it)."""
    kind = RANGES[task].kind
    if kind == "object":  # clear of the door at every angle
        return False
    if (kind, goal) in (("obstacle", "fully_closed"), ("blocking", "fully_open")):
        return True
    return None


def parse_seeds(text: str) -> tuple[int, ...]:
    """Seeds from "0-23", "0,1,2" or a mix ("0-3,7"); ranges are inclusive."""
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            if sep:
                a, b = int(lo), int(hi)
                if b < a:
                    raise ValueError
                out.extend(range(a, b + 1))
            else:
                out.append(int(part))
        except ValueError as e:
            raise ValueError(
                f"seeds: expected integers or ranges A-B (comma-separated), got {part!r}"
            ) from e
    return tuple(out)


@dataclass(frozen=True)
class CollisionPushesConfig:
    cases: tuple[tuple[str, str], ...] = DEFAULT_CASES  # (task, goal) pairs scored
    seeds: tuple[int, ...] = tuple(range(24))
    candidates: int = 6  # the decision's preferred candidates taken (before the p_goal test)

    def __post_init__(self) -> None:
        if not self.cases:
            raise ValueError("cases: give at least one (task, goal)")
        for task, goal in self.cases:
            if task not in TASKS:
                raise ValueError(f"cases: unknown task {task!r}; expected one of {list(TASKS)}")
            if goal not in GOALS:
                raise ValueError(f"cases: goal {goal!r} of task {task!r} is not one of {GOALS}")
            if design_truth(task, goal) is None:
                raise ValueError(f"cases: the design of {task!r} says nothing about {goal!r}")
        if len(set(self.cases)) != len(self.cases):
            raise ValueError(f"cases: repeated (task, goal) in {self.cases}")
        if self.candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {self.candidates}")
        if not self.seeds:
            raise ValueError("seeds: give at least one")


def score_seed(
    client: SamplerClientBase, task_name: str, goals: list[str], seed: int, candidates: int
) -> dict[str, dict[str, Any]]:
    """Goal -> this seed's pushes (one guided decision from the observed state) and each
    rule's flag per push."""
    task = sample_task(task_name, seed)
    problem = problem_of(task)
    ((name, known),) = task.known().items()  # each task has exactly one box
    box = KnownBox.from_dict(name, known)
    out: dict[str, dict[str, Any]] = {}
    with planning_streams(problem, client, PlannerConfig(seed=seed)) as st:
        for goal in goals:
            cands = st.sampler.toward_goal([st.reading0], goal, [seed * 7 + 1])[0]
            row: dict[str, Any] = {
                "seed": seed,
                "door_angle": float(task.scene.door_angle),
                "p_goal": [],
                **{r: [] for r in RULES},
            }
            for i in (int(i) for i in cands.preferred(candidates)):
                p = None if cands.p_goal is None else float(cands.p_goal[i])
                if p is not None and p < P_GOAL_MIN:
                    continue  # the streams never ask about it
                # the door frame read from the candidate's own z_1, as the push stream does
                # from the observed state
                z = np.asarray(cands.z[i])
                states = st.predicted_states(z, cands.plane_of(i), z[0])
                row["p_goal"].append(p)
                for rule, check in (("push", push_states_hit_box), ("per_state", states_hit_box)):
                    row[rule].append(bool(check(st.client, states, box, box.pose).any()))
            out[goal] = row
    return out


def _rate(flagged: int, pushes: int) -> float | None:
    return flagged / pushes if pushes else None


def run(
    client: SamplerClientBase, cfg: CollisionPushesConfig, progress: bool = True
) -> dict[str, Any]:
    # one planning scene per (task, seed), shared by that task's goals
    goals_of: dict[str, list[str]] = {}
    for task, goal in cfg.cases:
        goals_of.setdefault(task, []).append(goal)
    rows: dict[tuple[str, str], list[dict[str, Any]]] = {c: [] for c in cfg.cases}
    jobs = [(t, s) for t in goals_of for s in cfg.seeds]
    for task, seed in tqdm(jobs, "task seeds", disable=not progress):
        for goal, row in score_seed(client, task, goals_of[task], seed, cfg.candidates).items():
            rows[(task, goal)].append(row)
    cases = []
    for task, goal in cfg.cases:
        got = rows[(task, goal)]
        pushes = sum(len(r["push"]) for r in got)
        flagged = {k: int(sum(sum(r[k]) for r in got)) for k in RULES}
        cases.append(
            {
                "task": task,
                "goal": goal,
                "truth": "hit" if design_truth(task, goal) else "clear",
                "pushes": pushes,
                "seeds_without_pushes": sum(not r["push"] for r in got),
                "flagged": flagged,
                # catch rate where the truth is hit, false-alarm rate where it is clear
                "rate": {k: _rate(flagged[k], pushes) for k in RULES},
                "seeds": got,
            }
        )
    return {"config": asdict(cfg), "cases": cases}


def format_table(res: dict[str, Any]) -> str:
    """A markdown table: one row per (task, goal)."""

    def cell(c: dict[str, Any], k: str) -> str:
        r = c["rate"][k]
        return f"{c['flagged'][k]} ({'-' if r is None else f'{r:.2f}'})"

    lines = [
        "| task | goal | truth | rate is | pushes | push rule flagged (rate) | "
        "per-state rule flagged (rate) |",
        "|---|---|---|---|---:|---:|---:|",
    ]
    for c in res["cases"]:
        what = "catch" if c["truth"] == "hit" else "false alarm"
        lines.append(
            f"| {c['task']} | {c['goal']} | {c['truth']} | {what} | {c['pushes']} | "
            f"{cell(c, 'push')} | {cell(c, 'per_state')} |"
        )
    return "\n".join(lines)
