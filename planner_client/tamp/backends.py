"""Classical planner back ends for a compiled STRIPS task: weighted A* with the FF heuristic.

* ``pyperplan``: in-process; pyperplan's own ``weighted_astar_search`` and ``hFFHeuristic`` on
  a ``Task`` subclass whose successor generator is indexed by precondition (pyperplan scans
  every operator per expansion otherwise) and which enforces a deadline.
* ``fast_downward``: the Fast Downward build shipped in ``up-fast-downward``; the task is
  written as propositional PDDL (one 0-ary predicate per fact, one action per operator) and
  solved with ``eager_wastar([ff()], w=W)`` in a subprocess.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from planner_client.tamp.ground import GroundOp, StripsTask

BACKENDS = ("pyperplan", "fast_downward")


class PlannerTimeout(RuntimeError):
    """The classical planner ran out of time."""


@dataclass
class SearchResult:
    plan: list[GroundOp] | None  # None: the task is unsolvable (search space exhausted)
    expanded: int = 0
    seconds: float = 0.0


def solve_strips(
    task: StripsTask, backend: str = "pyperplan", weight: float = 2.0, max_time: float = 60.0
) -> SearchResult:
    t0 = time.perf_counter()
    if backend == "pyperplan":
        res = _solve_pyperplan(task, weight, max_time)
    elif backend == "fast_downward":
        res = _solve_fast_downward(task, weight, max_time)
    else:
        raise ValueError(f"unknown planner backend {backend!r}; choose from {BACKENDS}")
    res.seconds = time.perf_counter() - t0
    return res


# ------------------------------------------------------------------ pyperplan
def _solve_pyperplan(task: StripsTask, weight: float, max_time: float) -> SearchResult:
    from pyperplan.heuristics.relaxation import hFFHeuristic
    from pyperplan.search.a_star import weighted_astar_search
    from pyperplan.task import Operator, Task

    logging.getLogger().setLevel(max(logging.getLogger().level, logging.WARNING))
    deadline = time.perf_counter() + max_time
    # integer facts: their hashes (and so pyperplan's set iteration and hFF tie-breaking) are
    # the same in every process, unlike hashes of strings
    fid = {f: i for i, f in enumerate(sorted(task.facts | set(task.init) | set(task.goal)))}
    by_name: dict[str, GroundOp] = {}
    ops = []
    for op in task.ops:
        by_name[op.name] = op
        ops.append(
            Operator(
                op.name,
                frozenset(fid[f] for f in op.pre),
                frozenset(fid[f] for f in op.add),
                frozenset(fid[f] for f in op.delete),
            )
        )
    init = frozenset(fid[f] for f in task.init)
    goal = frozenset(fid[f] for f in task.goal)

    class IndexedTask(Task):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__("tamp", set(fid.values()), init, goal, ops)
            self.free = [o for o in ops if not o.preconditions]
            self.by_fact: dict[object, list[Operator]] = {}
            for o in ops:
                if o.preconditions:
                    key = min(o.preconditions)  # any precondition works as a key
                    self.by_fact.setdefault(key, []).append(o)
            self.expanded = 0

        def get_successor_states(self, state):  # type: ignore[no-untyped-def]
            self.expanded += 1
            # every expansion: one evaluates hFF for each successor, which on a task of
            # thousands of operators takes seconds (64 between checks overran a 150 s
            # planning budget by 115 s)
            if time.perf_counter() > deadline:
                raise PlannerTimeout("pyperplan search timed out")
            out = [(o, o.apply(state)) for o in self.free if o.applicable(state)]
            for f in sorted(state):
                for o in self.by_fact.get(f, ()):
                    if o.preconditions <= state:
                        out.append((o, o.apply(state)))
            out.sort(key=lambda x: x[0].name)  # deterministic tie-breaking
            return out

    ptask = IndexedTask()
    heur = hFFHeuristic(ptask)
    plan = weighted_astar_search(ptask, heur, weight=weight)
    if plan is None:
        return SearchResult(None, ptask.expanded)
    return SearchResult([by_name[o.name] for o in plan], ptask.expanded)


# ------------------------------------------------------------------ Fast Downward
def fast_downward_driver() -> Path:
    # locate the package without importing it (its __init__ needs unified_planning)
    import importlib.util

    spec = importlib.util.find_spec("up_fast_downward")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("up-fast-downward is not installed (pip install up-fast-downward)")
    return Path(list(spec.submodule_search_locations)[0]) / "downward" / "fast-downward.py"


def _solve_fast_downward(task: StripsTask, weight: float, max_time: float) -> SearchResult:
    facts = sorted(task.facts, key=str)
    fid = {f: f"f{i}" for i, f in enumerate(facts)}
    lines = ["(define (domain tamp) (:requirements :strips)", " (:predicates"]
    lines += [f"  ({fid[f]})" for f in facts]
    lines.append(" )")
    for i, op in enumerate(task.ops):
        pre = " ".join(f"({fid[f]})" for f in sorted(op.pre, key=str))
        eff = " ".join(f"({fid[f]})" for f in sorted(op.add, key=str))
        eff += " " + " ".join(f"(not ({fid[f]}))" for f in sorted(op.delete, key=str))
        lines.append(
            f" (:action a{i} :parameters () :precondition (and {pre}) :effect (and {eff}))"
        )
    lines.append(")")
    init = " ".join(f"({fid[f]})" for f in sorted(task.init, key=str))
    goal = " ".join(f"({fid[f]})" for f in sorted(task.goal, key=str))
    problem = f"(define (problem p) (:domain tamp) (:init {init}) (:goal (and {goal})))"
    with tempfile.TemporaryDirectory(prefix="dimsam-fd-") as tmp:
        d, p, plan_file = Path(tmp, "d.pddl"), Path(tmp, "p.pddl"), Path(tmp, "plan")
        d.write_text("\n".join(lines))
        p.write_text(problem)
        cmd = [
            sys.executable,
            str(fast_downward_driver()),
            "--plan-file",
            str(plan_file),
            str(d),
            str(p),
            "--search",
            f"eager_wastar([ff()], w={weight:g})",
        ]
        try:
            proc = subprocess.run(
                cmd,
                cwd=tmp,
                capture_output=True,
                text=True,
                timeout=max(max_time, 1.0),
                env={**os.environ, "PYTHONHASHSEED": "0"},
            )
        except subprocess.TimeoutExpired as exc:
            raise PlannerTimeout("fast downward timed out") from exc
        expanded = 0
        for line in proc.stdout.splitlines():
            if line.startswith("Expanded ") and "state" in line:
                try:
                    expanded = int(line.split()[1])
                except ValueError:
                    pass
        # exit codes: 0 plan found, 11/12 unsolvable (incomplete/complete search)
        if proc.returncode in (11, 12):
            return SearchResult(None, expanded)
        if proc.returncode != 0 or not plan_file.exists():
            if proc.returncode in (23, 24):  # out of time / out of memory
                raise PlannerTimeout(f"fast downward stopped (exit {proc.returncode})")
            raise RuntimeError(
                f"fast downward failed (exit {proc.returncode}):\n{proc.stdout[-2000:]}"
                f"\n{proc.stderr[-2000:]}"
            )
        plan = []
        for line in plan_file.read_text().splitlines():
            line = line.strip()
            if line.startswith("(") and not line.startswith(";"):
                plan.append(task.ops[int(line.strip("() ").split()[0][1:])])
        return SearchResult(plan, expanded)
