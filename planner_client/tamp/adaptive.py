"""The Adaptive algorithm (Garrett et al., PDDLStream) over the grounding and back ends here.

Loop:
1. *Optimistic evaluation*: every stream instance whose domain facts hold (over real and already
   optimistic facts) gets placeholder outputs ``#p3`` and optimistic certified facts, if its
   complexity ``max(domain complexities) + 1 + num_calls`` is within the current limit.
   Exhausted instances contribute nothing, so failing/finished samplers drop out.
2. *Search*: the classical planner solves the optimistic task (real + optimistic facts).
3. *Backchaining*: the optimistic facts the plan's operators relied on (their ``supports``) and
   the producers of every placeholder in the plan, closed under the producers' own domain facts,
   form the stream plan, ordered cheapest-to-refute first (overhead / (1 - p_success)).
4. *Skeleton queue*: the action plan + stream plan is a skeleton; bindings map placeholders to
   real objects one stream at a time. A new skeleton is processed greedily (one call per stream,
   stop at the first failure); then older bindings get ``search_sample_ratio * search_time -
   sample_time`` of sampling (PDDLStream's rule). Every call's outputs become real facts, so the
   next search can use them; every call raises the instance's complexity.
5. No optimistic plan: raise the complexity limit (to the next level where something was pruned);
   if nothing was pruned and no live binding remains, the problem is unsolvable.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from planner_client.tamp.backends import BACKENDS, PlannerTimeout, solve_strips
from planner_client.tamp.ground import (
    GOAL_ACTION,
    FactIndex,
    Grounder,
    GroundOp,
    ground_task,
    join,
    join_new,
    validate_plan,
)
from planner_client.tamp.pddl import Domain, Fact, Formula, parse_domain, parse_problem
from planner_client.tamp.stream import Stream, StreamInstance

log = logging.getLogger(__name__)
Status = Literal["solved", "unsolvable", "timeout"]
PlanStep = tuple[str, tuple[str, ...]]


@dataclass
class AdaptiveConfig:
    """``search_sample_ratio`` is PDDLStream's: the sampling time granted after searching is
    ``ratio * total_search_time - total_sample_time`` (1/15 as in the DiMSam paper).
    ``budget_clock="virtual"`` measures that budget in deterministic units (1 per search,
    ``StreamInfo.overhead`` per stream call) so a seed fully determines the run;
    ``"wall"`` uses seconds. ``max_time`` is always wall-clock. The engine itself draws no
    random numbers; ``seed`` is the seed the caller builds its streams from (the CLI and the
    2D domain do), kept here so one config describes a run."""

    search_sample_ratio: float = 1.0 / 15.0
    planner: str = "pyperplan"
    weight: float = 2.0
    max_time: float = 60.0
    max_complexity: int = 30
    seed: int = 0
    budget_clock: Literal["virtual", "wall"] = "virtual"
    max_iterations: int = 10_000
    validate: bool = True

    def __post_init__(self) -> None:
        if self.planner not in BACKENDS:
            raise ValueError(f"planner must be one of {BACKENDS}, got {self.planner!r}")
        if self.search_sample_ratio < 0 or self.weight < 1 or self.max_time <= 0:
            raise ValueError("need search_sample_ratio >= 0, weight >= 1, max_time > 0")


@dataclass
class TampProblem:
    """A PDDL domain + initial objects (name -> Python value) + init facts + goal formula."""

    domain: Domain
    objects: dict[str, Any]
    init: set[Fact]
    goal: Formula
    object_types: dict[str, str] = field(default_factory=dict)
    name: str = "problem"

    @classmethod
    def from_pddl(
        cls,
        domain_text: str,
        problem_text: str,
        values: dict[str, Any] | None = None,
    ) -> TampProblem:
        dom = parse_domain(domain_text)
        prob = parse_problem(problem_text)
        values = {k.lower(): v for k, v in (values or {}).items()}
        names = set(prob.objects) | set(dom.constants) | set(values)
        for f in prob.init:
            names |= set(f[1:])
        return cls(
            domain=dom,
            objects={n: values.get(n, n) for n in sorted(names)},
            init=set(prob.init),
            goal=prob.goal,
            object_types={**dom.constants, **prob.objects},
            name=prob.name,
        )

    @classmethod
    def from_files(
        cls, domain: str | Path, problem: str | Path, values: dict[str, Any] | None = None
    ) -> TampProblem:
        return cls.from_pddl(Path(domain).read_text(), Path(problem).read_text(), values)


@dataclass
class Stats:
    planner: str = ""
    stream_calls: dict[str, int] = field(default_factory=dict)
    stream_successes: dict[str, int] = field(default_factory=dict)
    stream_seconds: dict[str, float] = field(default_factory=dict)  # wall time per stream
    search_time: float = 0.0
    sample_time: float = 0.0
    total_time: float = 0.0
    search_iterations: int = 0
    skeletons: int = 0
    complexity_limit: int = 0
    plan_cost: float | None = None
    plan_length: int | None = None
    ground_ops_last: int = 0
    expanded_total: int = 0
    real_objects: int = 0
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["search_time"] = round(self.search_time, 4)
        d["sample_time"] = round(self.sample_time, 4)
        d["total_time"] = round(self.total_time, 4)
        d["stream_seconds"] = {k: round(v, 4) for k, v in self.stream_seconds.items()}
        return d


@dataclass
class Solution:
    status: Status
    plan: list[PlanStep] | None
    cost: float | None
    stats: Stats
    values: dict[str, Any] = field(default_factory=dict)  # object name -> value (real objects)
    facts: set[Fact] = field(default_factory=set)  # real facts at the end (init + certified)

    @property
    def solved(self) -> bool:
        return self.status == "solved"

    def plan_values(self) -> list[tuple[str, tuple[Any, ...]]]:
        return [(a, tuple(self.values[x] for x in args)) for a, args in (self.plan or [])]


def value_key(v: Any) -> Any:
    """A hashable key for deduplicating sampled values (PDDLStream shares equal values)."""
    if isinstance(v, np.ndarray):
        return ("ndarray", v.shape, v.dtype.str, v.tobytes())
    if isinstance(v, list | tuple):
        return (type(v).__name__, tuple(value_key(x) for x in v))
    try:
        hash(v)
    except TypeError:
        return ("id", id(v))
    return (type(v).__name__, v)


def _subst(f: Fact, sub: dict[str, str]) -> Fact:
    return (f[0], *(sub.get(a, a) for a in f[1:]))


@dataclass(eq=False)
class OptResult:
    stream: Stream
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]  # placeholder names
    domain: tuple[Fact, ...]
    certified: tuple[Fact, ...]
    complexity: int
    seen0: int  # outputs of the real instance that the optimistic plan did not want


@dataclass(eq=False)
class Skeleton:
    id: int
    ops: list[GroundOp]
    stream_plan: list[OptResult]
    cost: float


@dataclass(eq=False)
class Binding:
    skeleton: Skeleton
    index: int
    mapping: dict[str, str]
    seen: int = -1  # outputs of the current step's instance already expanded (-1: not started)
    attempts: int = 0


class _Engine:
    def __init__(self, problem: TampProblem, streams: list[Stream], config: AdaptiveConfig):
        self.problem = problem
        self.domain = problem.domain
        self.streams = list(streams)
        self.config = config
        self.stats = Stats(planner=config.planner)
        for s in self.streams:
            self.stats.stream_calls[s.name] = 0
            self.stats.stream_successes[s.name] = 0
            self.stats.stream_seconds[s.name] = 0.0
        fluents = self.domain.fluent_predicates()
        for s in self.streams:
            bad = {f[0] for f in s.certified} & (fluents | set(self.domain.axioms))
            if bad:
                raise ValueError(f"stream {s.name} certifies fluent/derived predicates {bad}")
        self.values: dict[str, Any] = dict(problem.objects)
        self.types: dict[str, str] = {n: problem.object_types.get(n, "object") for n in self.values}
        self.by_key: dict[Any, str] = {}
        self.facts: set[Fact] = set(problem.init)
        self.static_index = FactIndex(f for f in self.facts if f[0] not in fluents)
        self.fluents = fluents
        self.instances: dict[tuple[str, tuple[str, ...]], StreamInstance] = {}
        self.placeholders: dict[tuple[str, tuple[str, ...], int], str] = {}
        self.name_counter: Counter[str] = Counter()
        self.queue: list[tuple[tuple[Any, ...], int, Binding]] = []
        self.tie = itertools.count()
        self.search_units = 0.0
        self.sample_units = 0.0
        self.t0 = time.perf_counter()

    # ------------------------------------------------------------------ real objects & facts
    def _name_for(self, prefix: str, value: Any) -> str:
        key = (prefix, value_key(value))  # equal values of one kind share a name
        if key in self.by_key:
            return self.by_key[key]
        while True:
            self.name_counter[prefix] += 1
            name = f"{prefix}{self.name_counter[prefix]}"
            if name not in self.values:
                break
        self.values[name] = value
        self.types[name] = "object"
        self.by_key[key] = name
        return name

    def _add_fact(self, f: Fact) -> None:
        if f not in self.facts:
            self.facts.add(f)
            self.static_index.add(f)

    def _instance(self, stream: Stream, inputs: tuple[str, ...]) -> StreamInstance:
        key = (stream.name, inputs)
        inst = self.instances.get(key)
        if inst is None:
            inst = StreamInstance(stream, inputs, tuple(self.values[x] for x in inputs))
            self.instances[key] = inst
        return inst

    def _call(self, inst: StreamInstance) -> list[tuple[str, ...]]:
        """Call once; register outputs as real objects and certified facts as real facts."""
        s = inst.stream
        t = time.perf_counter()
        new = inst.call()
        spent = time.perf_counter() - t
        self.stats.sample_time += spent
        self.stats.stream_seconds[s.name] += spent
        self.sample_units += s.info.overhead
        self.stats.stream_calls[s.name] += 1
        if new:
            self.stats.stream_successes[s.name] += 1
        sub0 = dict(zip(s.inputs, inst.inputs, strict=True))
        names_out = []
        for vals in new:
            names = tuple(self._name_for(p, v) for p, v in zip(s.output_prefix, vals, strict=True))
            inst.output_names.append(names)
            names_out.append(names)
            sub = {**sub0, **dict(zip(s.outputs, names, strict=True))}
            for f in s.certified:
                self._add_fact(_subst(f, sub))
        return names_out

    def _update_instances(self) -> None:
        """Create instances for new real bindings; evaluate eager ones (cheap tests) now."""
        changed = True
        while changed:
            changed = False
            for s in self.streams:
                for b in list(join(list(s.domain), self.static_index)):
                    inputs = tuple(b[v] for v in s.inputs)
                    if (s.name, inputs) in self.instances:
                        continue
                    inst = self._instance(s, inputs)
                    if s.info.eager:
                        if self._call(inst):
                            changed = True

    # ------------------------------------------------------------------ optimistic evaluation
    def _optimistic(
        self, limit: int
    ) -> tuple[set[Fact], dict[Fact, OptResult], dict[str, OptResult], int | None]:
        level: dict[Fact, int] = {f: 0 for f in self.static_index.all}
        index = FactIndex(self.static_index.all)
        producer: dict[Fact, OptResult] = {}
        by_placeholder: dict[str, OptResult] = {}
        done: set[tuple[str, tuple[str, ...]]] = set()
        min_pruned: int | None = None
        # semi-naive: after its first full join, a stream joins only with at least one of
        # the facts added since its last join (the others' bindings are all in `done`)
        added: list[Fact] = []
        cursor: dict[str, int] = {}
        changed = True
        while changed:
            changed = False
            for s in self.streams:
                if s.name not in cursor:
                    found = list(join(list(s.domain), index))
                else:
                    found = list(join_new(list(s.domain), index, added[cursor[s.name] :]))
                cursor[s.name] = len(added)
                for b in found:
                    inputs = tuple(b[v] for v in s.inputs)
                    key = (s.name, inputs)
                    if key in done:
                        continue
                    done.add(key)
                    dom = tuple(_subst(f, b) for f in s.domain)
                    c = max([level[f] for f in dom] + [0]) + 1
                    seen0 = 0
                    if all(x in self.values for x in inputs):
                        inst = self._instance(s, inputs)
                        if inst.exhausted:
                            continue
                        c += inst.num_calls
                        seen0 = len(inst.output_names)
                    if c > limit:
                        min_pruned = c if min_pruned is None else min(min_pruned, c)
                        continue
                    outs = tuple(
                        self._placeholder(key, i, p) for i, p in enumerate(s.output_prefix)
                    )
                    sub = {**dict(zip(s.inputs, inputs, strict=True))}
                    sub.update(zip(s.outputs, outs, strict=True))
                    cert = tuple(_subst(f, sub) for f in s.certified)
                    res = OptResult(s, inputs, outs, dom, cert, c, seen0)
                    for o in outs:
                        by_placeholder[o] = res
                    for f in cert:
                        if f not in level:
                            level[f] = c
                            producer[f] = res
                            index.add(f)
                            added.append(f)
                            changed = True
        return set(producer), producer, by_placeholder, min_pruned

    def _placeholder(self, key: tuple[str, tuple[str, ...]], i: int, prefix: str) -> str:
        pk = (key[0], key[1], i)
        if pk not in self.placeholders:
            self.placeholders[pk] = f"#{prefix}{len(self.placeholders) + 1}"
        return self.placeholders[pk]

    # ------------------------------------------------------------------ search
    def _search(self, opt_facts: set[Fact], placeholders: Iterable[str]) -> list[GroundOp] | None:
        objects = dict(self.types)
        for p in placeholders:
            objects[p] = "object"
        t = time.perf_counter()
        try:
            task = ground_task(
                self.domain, objects, self.facts | opt_facts, self.problem.goal, opt_facts
            )
            self.stats.ground_ops_last = len(task.ops)
            if not any(op.action == GOAL_ACTION for op in task.ops):
                return None  # goal not even relaxed-reachable: no need to call the planner
            left = self.config.max_time - (time.perf_counter() - self.t0)
            res = solve_strips(task, self.config.planner, self.config.weight, max(left, 0.5))
        finally:
            self.stats.search_time += time.perf_counter() - t
            self.search_units += 1.0
            self.stats.search_iterations += 1
        self.stats.expanded_total += res.expanded
        return res.plan

    # ------------------------------------------------------------------ backchaining
    def _stream_plan(
        self,
        ops: list[GroundOp],
        producer: dict[Fact, OptResult],
        by_placeholder: dict[str, OptResult],
        objects: dict[str, str],
    ) -> list[OptResult]:
        """Backchain: simulate the optimistic plan and collect, per step, the fewest optimistic
        facts that make its precondition true *in that state* (so e.g. ``not Unsafe(t)`` needs
        collision tests only against blocks placed at that time)."""
        opt = set(producer)
        static = FactIndex(f for f in self.static_index.all)
        for f in opt:
            static.add(f)
        actions = {a.name: a for a in self.domain.actions}
        state = {f for f in self.facts if f[0] in self.fluents}
        stack: list[OptResult] = []
        for op in ops:
            if op.action == GOAL_ACTION:
                formula, sub = self.problem.goal, {}
            else:
                act = actions[op.action]
                formula = act.precondition
                sub = {v: a for (v, _), a in zip(act.parameters, op.args, strict=True)}
            g = Grounder(self.domain, objects, (), opt, state=state, static_index=static)
            sups = g.supports(formula, sub)
            if sups is None:
                raise RuntimeError(f"optimistic plan step {op.name} is not applicable")
            stack += [producer[f] for f in sups]
            stack += [by_placeholder[a] for a in op.args if a in by_placeholder]
            state = (state - set(op.delete)) | set(op.add)
        needed: dict[int, OptResult] = {}
        while stack:
            r = stack.pop()
            if id(r) in needed:
                continue
            needed[id(r)] = r
            for f in r.domain:
                if f in producer:
                    stack.append(producer[f])
            for x in r.inputs:
                if x in by_placeholder:
                    stack.append(by_placeholder[x])
        # greedy topological order: cheapest-to-refute first (independent-filter sequencing)
        todo = sorted(needed.values(), key=lambda r: (r.stream.name, r.inputs))
        bound: set[str] = set()
        order: list[OptResult] = []
        while todo:
            ready = [r for r in todo if all(x in self.values or x in bound for x in r.inputs)]
            if not ready:
                raise RuntimeError("cyclic stream plan")
            best = min(ready, key=lambda r: _order_key(r.stream))
            order.append(best)
            bound |= set(best.outputs)
            todo.remove(best)
        return order

    # ------------------------------------------------------------------ skeleton queue
    def _push(self, b: Binding) -> None:
        prio = (b.attempts, b.skeleton.cost, -b.index, b.skeleton.id)
        heapq.heappush(self.queue, (prio, next(self.tie), b))

    def _dead(self, b: Binding) -> bool:
        """A later stream step whose inputs are already real but whose instance is used up."""
        for r in b.skeleton.stream_plan[b.index :]:
            inputs = tuple(b.mapping.get(x, x) for x in r.inputs)
            if not all(x in self.values for x in inputs):
                continue
            inst = self.instances.get((r.stream.name, inputs))
            if inst is None or not inst.exhausted:
                continue
            if r.stream.kind == "test":
                if inst.test_result is False:
                    return True
                continue
            start = r.seen0 if all(x in self.values for x in r.inputs) else 0
            if r is b.skeleton.stream_plan[b.index] and b.seen >= 0:
                start = b.seen
            if len(inst.output_names) <= start:
                return True
        return False

    def _step(self, b: Binding) -> tuple[list[Binding], bool]:
        """Advance one stream of a binding. Returns (children, binding still alive)."""
        r = b.skeleton.stream_plan[b.index]
        inputs = tuple(b.mapping.get(x, x) for x in r.inputs)
        dom = [_subst(f, dict(zip(r.stream.inputs, inputs, strict=True))) for f in r.stream.domain]
        if not all(f in self.facts for f in dom):
            return [], False  # e.g. a test upstream failed for these values
        inst = self._instance(r.stream, inputs)
        if r.stream.kind == "test":
            if inst.test_result is None:
                self._call(inst)
            ok = bool(inst.test_result)
            return ([Binding(b.skeleton, b.index + 1, b.mapping)] if ok else []), False
        if b.seen < 0:
            b.seen = r.seen0 if all(x in self.values for x in r.inputs) else 0
        if len(inst.output_names) <= b.seen and not inst.exhausted:
            self._call(inst)
        fresh = inst.output_names[b.seen :]
        b.seen = len(inst.output_names)
        kids = []
        for names in fresh:
            m = dict(b.mapping)
            m.update(zip(r.outputs, names, strict=True))
            kids.append(Binding(b.skeleton, b.index + 1, m))
        return kids, not inst.exhausted

    def _complete(self, b: Binding) -> Solution | None:
        plan: list[PlanStep] = []
        for op in b.skeleton.ops:
            if op.action == GOAL_ACTION:
                continue
            args = tuple(b.mapping.get(a, a) for a in op.args)
            if any(a not in self.values for a in args):
                raise RuntimeError(f"unbound placeholder in {op.name}")
            plan.append((op.action, args))
        if self.config.validate:
            ok, msg = validate_plan(self.domain, self.types, self.facts, plan, self.problem.goal)
            if not ok:
                self.stats.reason = f"binding failed validation: {msg}"
                return None
        return self._finish("solved", plan)

    def _process(self, b: Binding) -> Solution | None:
        """Process one binding; requeue what stays alive. Returns a solution when complete."""
        if b.index == len(b.skeleton.stream_plan):
            return self._complete(b)
        kids, alive = self._step(b)
        log.debug(
            "  step %s -> %d children", b.skeleton.stream_plan[b.index].stream.name, len(kids)
        )
        if alive:
            b.attempts += 1
            self._push(b)
        for k in kids:
            self._push(k)
        return None

    def _greedy(self, sk: Skeleton) -> Solution | None:
        b = Binding(sk, 0, {})
        while True:
            if b.index == len(sk.stream_plan):
                return self._complete(b)
            kids, alive = self._step(b)
            log.debug("  greedy %s -> %d", sk.stream_plan[b.index].stream.name, len(kids))
            if alive:
                b.attempts += 1
                self._push(b)
            if not kids:
                return None
            for k in kids[1:]:
                self._push(k)
            b = kids[0]

    def _timed(self, at_least_one: bool = False) -> Solution | None:
        ratio = self.config.search_sample_ratio
        wall = self.config.budget_clock == "wall"
        spent = (lambda: self.stats.sample_time) if wall else (lambda: self.sample_units)
        searched = self.stats.search_time if wall else self.search_units
        forced = at_least_one
        while self.queue and (forced or spent() < ratio * searched):
            if self._timed_out():
                return None
            _, _, b = heapq.heappop(self.queue)
            if self._dead(b):
                continue
            forced = False
            sol = self._process(b)
            if sol is not None:
                return sol
        return None

    def _prune_queue(self) -> None:
        self.queue = [e for e in self.queue if not self._dead(e[2])]
        heapq.heapify(self.queue)

    # ------------------------------------------------------------------ main loop
    def _timed_out(self) -> bool:
        return time.perf_counter() - self.t0 > self.config.max_time

    def _finish(self, status: Status, plan: list[PlanStep] | None = None) -> Solution:
        st = self.stats
        st.total_time = time.perf_counter() - self.t0
        st.real_objects = len(self.values)
        if plan is not None:
            st.plan_cost = float(len(plan))
            st.plan_length = len(plan)
        return Solution(
            status=status,
            plan=plan,
            cost=st.plan_cost,
            stats=st,
            values=dict(self.values),
            facts=set(self.facts),
        )

    def run(self) -> Solution:
        limit = 0
        skeleton_ids = itertools.count()
        for _ in range(self.config.max_iterations):
            if self._timed_out():
                return self._finish("timeout")
            self._update_instances()
            self.stats.complexity_limit = limit
            opt_facts, producer, by_ph, min_pruned = self._optimistic(limit)
            try:
                ops = self._search(opt_facts, by_ph)
            except PlannerTimeout:
                return self._finish("timeout")
            if ops is None:
                log.debug(
                    "iter %d limit %d: no optimistic plan", self.stats.search_iterations, limit
                )
                self._prune_queue()
                if min_pruned is None and not self.queue:
                    self.stats.reason = "optimistic task unsolvable and all streams exhausted"
                    return self._finish("unsolvable")
                sol = self._timed(at_least_one=min_pruned is None)
                if sol is not None:
                    return sol
                if min_pruned is not None:
                    limit = max(limit + 1, min_pruned)
                    if limit > self.config.max_complexity and not self.queue:
                        self.stats.reason = f"complexity limit {self.config.max_complexity} reached"
                        return self._finish("timeout")
                continue
            objects = {**self.types, **{p: "object" for p in by_ph}}
            stream_plan = self._stream_plan(ops, producer, by_ph, objects)
            if log.isEnabledFor(logging.DEBUG):
                log.debug(
                    "iter %d limit %d plan %s | streams %s",
                    self.stats.search_iterations,
                    limit,
                    [op.name for op in ops],
                    [f"{r.stream.name}{r.inputs}->{r.outputs}" for r in stream_plan],
                )
            cost = float(sum(1 for op in ops if op.action != GOAL_ACTION))
            sk = Skeleton(next(skeleton_ids), ops, stream_plan, cost)
            self.stats.skeletons += 1
            sol = self._greedy(sk)
            if sol is not None:
                return sol
            sol = self._timed()
            if sol is not None:
                return sol
        self.stats.reason = "max_iterations reached"
        return self._finish("timeout")


def _order_key(s: Stream) -> tuple[float, str]:
    return (s.info.overhead / max(1e-3, 1.0 - s.info.p_success), s.name)


def solve(
    problem: TampProblem, streams: list[Stream], config: AdaptiveConfig | None = None
) -> Solution:
    """Solve a TAMP problem with the Adaptive algorithm; see the module docstring."""
    return _Engine(problem, streams, config or AdaptiveConfig()).run()
