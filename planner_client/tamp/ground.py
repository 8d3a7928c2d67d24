"""Grounding a PDDL domain into a STRIPS task that any classical planner can solve.

How derived predicates and negation are compiled (pyperplan has neither axioms nor negative
preconditions, so both back ends get the same compiled task):

1. Relaxed reachability (delete relaxation, as in Fast Downward's instantiator) computes which
   fluent and derived atoms can ever hold and which action parameter bindings are reachable.
   Bindings are enumerated by joining the positive atoms a precondition requires against that
   over-approximation, so stream-produced objects never blow up the cross product.
2. Each reachable action binding's precondition is converted to DNF over *fluent* literals.
   Derived predicates are inlined (they must be non-recursive), negation is pushed inward,
   quantifiers are expanded only over bindings whose required atoms can hold, and static
   atoms (init facts and stream-certified facts) are decided at grounding time.
   Every DNF term becomes one STRIPS operator; the static facts the term relied on are kept as
   the operator's ``supports`` -- that is what backchaining turns into a stream plan.
   Example: ``not Unsafe(t)`` with ``Unsafe(t) := exists b p. AtPose(b,p) & not CFree(t,b,p)``
   becomes, per reachable (b,p): supports ``CFree(t,b,p)`` when that fact is certified,
   otherwise the fluent literal ``not AtPose(b,p)``.
3. Negative fluent literals ``not F`` become a complement atom ``~F`` that every operator
   adding ``F`` deletes and every operator deleting ``F`` adds (standard compilation).
4. The goal (which may be existential, e.g. ``exists z. AtLatentState(o,z) & DoorOpen(o,z)``)
   becomes one ``__goal__`` operator per DNF term that adds the single goal atom. A
   conjunctive goal is compiled part by part (its DNF is the product of its parts'): each
   part's operators add that part's atom and end the plan (every action requires that no
   part was checked yet), and one operator needs every part's atom.
"""

from __future__ import annotations

import itertools
from collections import defaultdict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace

from planner_client.tamp.pddl import (
    Action,
    And,
    Atom,
    Domain,
    Exists,
    Fact,
    Formula,
    Not,
    Or,
    Params,
    PDDLError,
)

Literal = tuple[bool, Fact]
Term = tuple[frozenset[Literal], frozenset[Fact]]  # (fluent literals, static supports)
GOAL_ACTION = "__goal__"
GOAL_FACT: Fact = ("__goal-reached__",)
ENDING: Fact = ("__goal-checking__",)  # a part of a conjunctive goal was checked
MAX_TERMS = 20000

_TRUE: list[Term] = [(frozenset(), frozenset())]
_FALSE: list[Term] = []


def complement(f: Fact) -> Fact:
    return ("~" + f[0], *f[1:])


@dataclass(frozen=True)
class GroundOp:
    name: str
    action: str
    args: tuple[str, ...]
    pre: frozenset[Literal]
    add: frozenset[Fact]
    delete: frozenset[Fact]
    supports: frozenset[Fact]  # static facts this operator copy relies on


@dataclass
class StripsTask:
    """Positive STRIPS: facts are tuples, ops are (pre, add, delete) sets over them."""

    init: frozenset[Fact]
    goal: frozenset[Fact]
    ops: list[GroundOp]  # pre here contains only positive literals (complements compiled)
    facts: set[Fact] = field(default_factory=set)


class FactIndex:
    """Facts by predicate. Dicts keep insertion order and the input is sorted, so iteration
    (and with it grounding, placeholder names and tie-breaking) does not depend on hashing."""

    def __init__(self, facts: Iterable[Fact] = ()) -> None:
        self.by_pred: dict[str, dict[tuple[str, ...], None]] = defaultdict(dict)
        self.all: dict[Fact, None] = {}
        # (pred, arity, key positions) -> [tuples indexed so far, {key: tuples in order}]
        self._tables: dict[tuple[str, int, tuple[int, ...]], list] = {}
        for f in sorted(facts):
            self.add(f)

    def size(self, pred: str) -> int:
        return len(self.by_pred.get(pred, ()))

    def lookup(
        self, pred: str, arity: int, key_pos: tuple[int, ...]
    ) -> dict[tuple[str, ...], list[tuple[str, ...]]]:
        """The argument tuples of ``pred`` with ``arity`` arguments by their values at
        ``key_pos``, each list in index order; kept up to date as facts are added (an
        index only grows, so the new tuples are its last)."""
        return self._entry(pred, arity, key_pos)[1]

    def per_key(self, pred: str, arity: int, key_pos: tuple[int, ...]) -> float:
        """The mean number of tuples per key of `lookup(pred, arity, key_pos)`."""
        entry = self._entry(pred, arity, key_pos)
        return entry[2] / max(1, len(entry[1]))

    def _entry(self, pred: str, arity: int, key_pos: tuple[int, ...]) -> list:  # type: ignore[type-arg]
        # [tuples of pred looked at, {key: tuples}, tuples of this arity indexed]
        k = (pred, arity, key_pos)
        entry = self._tables.get(k)
        if entry is None:
            entry = self._tables[k] = [0, defaultdict(list), 0]
        idx = self.by_pred.get(pred, {})
        if entry[0] < len(idx):
            table = entry[1]
            for tup in itertools.islice(idx, entry[0], None):
                if len(tup) == arity:
                    table[tuple(tup[j] for j in key_pos)].append(tup)
                    entry[2] += 1
            entry[0] = len(idx)
        return entry

    def add(self, f: Fact) -> bool:
        if f in self.all:
            return False
        self.all[f] = None
        self.by_pred[f[0]][f[1:]] = None
        return True

    def __contains__(self, f: object) -> bool:
        return f in self.all


def _join_order(
    atoms: list[tuple[tuple[str, ...], str, FactIndex]], bound: set[str]
) -> list[tuple[tuple[str, ...], dict[tuple[str, ...], list[tuple[str, ...]]], tuple[int, ...]]]:
    """Greedy join order of `atoms` ((args, predicate, index) each) given the variables
    `bound` already: next the atom with the fewest tuples per key of its bound positions
    (an atom sharing a bound variable before a large unconstrained one, so a join of
    tablepose(b,p2) atlatent(o,z) atpose(b,p1) pickplace(b,p1,p2,t,o,z) does not enumerate
    every pose times every state before pickplace ties them). Returns (args, lookup
    table, key positions) per step, in order; ties keep the input order."""
    bound = set(bound)
    left = list(atoms)
    steps = []
    while left:
        best = None
        for i, (args, pred, idx) in enumerate(left):
            key_pos = tuple(j for j, x in enumerate(args) if not x.startswith("?") or x in bound)
            n = idx.per_key(pred, len(args), key_pos) if len(left) > 1 else 0.0
            if best is None or n < best[0]:
                best = (n, i, key_pos)
        assert best is not None
        args, pred, idx = left.pop(best[1])
        steps.append((args, idx.lookup(pred, len(args), best[2]), best[2]))
        bound.update(x for x in args if x.startswith("?"))
    return steps


def join(
    atoms: list[Fact], index: FactIndex, sub: dict[str, str] | None = None
) -> Iterator[dict[str, str]]:
    """Every extension of ``sub`` under which all ``atoms`` (facts whose ``?x`` arguments are
    variables) are in ``index``: in `_join_order`, each atom looking up only the tuples that
    agree with what is bound so far, in index order (so the order is deterministic)."""
    bound = set(sub or ())
    steps = []
    for args, table, key_pos in _join_order([(a[1:], a[0], index) for a in atoms], bound):
        free = tuple((j, x) for j, x in enumerate(args) if x.startswith("?") and x not in bound)
        steps.append((args, table, key_pos, free))
        bound.update(x for x in args if x.startswith("?"))

    def rec(i: int, cur: dict[str, str]) -> Iterator[dict[str, str]]:
        if i == len(steps):
            yield cur
            return
        args, table, key_pos, free = steps[i]
        for tup in table.get(tuple(cur.get(args[j], args[j]) for j in key_pos), ()):
            new = dict(cur)
            for j, x in free:
                if new.setdefault(x, tup[j]) != tup[j]:
                    break  # a variable twice in one atom
            else:
                yield from rec(i + 1, new)

    yield from rec(0, dict(sub or {}))


def join_new(atoms: list[Fact], index: FactIndex, new: list[Fact]) -> Iterator[dict[str, str]]:
    """The bindings of ``join(atoms, index)`` that use at least one of the facts ``new``
    (all in ``index``), each at least once (semi-naive evaluation)."""
    if not new:
        return
    delta = FactIndex(new)
    for i, a in enumerate(atoms):
        if not delta.size(a[0]):
            continue
        rest = atoms[:i] + atoms[i + 1 :]
        for b in join([a], delta):
            yield from join(rest, index, b)


def type_ok(domain: Domain, obj_type: str, want: str) -> bool:
    if want == "object":
        return True
    if want.startswith("either:"):
        return any(domain.is_subtype(obj_type, t) for t in want.split(":")[1:])
    return domain.is_subtype(obj_type, want)


def required_atoms(f: Formula, pol: bool = True) -> list[Atom]:
    """Atoms that must hold for ``f`` to have truth value ``pol`` (used to prune bindings)."""
    if isinstance(f, Atom):
        return [f] if pol and f.pred != "=" else []
    if isinstance(f, Not):
        return required_atoms(f.arg, not pol)
    if isinstance(f, And):
        return [a for x in f.args for a in required_atoms(x, pol)] if pol else []
    if isinstance(f, Or):
        if not pol:
            return [a for x in f.args for a in required_atoms(x, pol)]
        return required_atoms(f.args[0], pol) if len(f.args) == 1 else []
    return required_atoms(f.body, pol) if pol else []


class Grounder:
    """Grounds formulas and actions against a static fact base and a fluent over-approximation.

    ``state`` given: evaluation mode -- fluents are decided by that exact state (plan validation).
    """

    def __init__(
        self,
        domain: Domain,
        objects: dict[str, str],
        static: Iterable[Fact],
        optimistic: Iterable[Fact] = (),
        state: Iterable[Fact] | None = None,
        static_index: FactIndex | None = None,
    ) -> None:
        self.domain = domain
        self.objects = dict(domain.constants)
        self.objects.update(objects)
        self.fluent_preds = domain.fluent_predicates()
        self.derived_preds = set(domain.axioms)
        if static_index is None:
            static_index = FactIndex(f for f in static if f[0] not in self.fluent_preds)
        self.static = static_index
        self.optimistic = set(optimistic)
        self.eval_mode = state is not None
        self.reach = FactIndex(state or ())  # fluent + derived atoms that may hold
        self._memo: dict[tuple[Fact, bool], list[Term]] = {}
        self._cheap: dict[int, tuple[int, ...]] = {}  # id(And/Or) -> its static parts
        self._universe: dict[str, list[str]] = {}
        self.prunable = self._prunable_derived()

    def _prunable_derived(self) -> set[str]:
        """Derived predicates whose reachable atoms can be enumerated by joins alone.

        Others (e.g. ``unsafetraj(t)``: ``t`` occurs only under negation) would need the whole
        universe; they are never used to prune bindings, so their reachability is not computed.
        """
        out: set[str] = set()
        changed = True
        while changed:
            changed = False
            for p, ax in self.domain.axioms.items():
                if p in out:
                    continue
                body = ax.body.body if isinstance(ax.body, Exists) else ax.body
                covered = {
                    x
                    for a in required_atoms(body)
                    if a.pred not in self.derived_preds or a.pred in out
                    for x in a.args
                }
                if all(v in covered for v, _ in ax.parameters):
                    out.add(p)
                    changed = True
        return out

    # ------------------------------------------------------------------ binding enumeration
    def universe(self, t: str) -> list[str]:
        if t not in self._universe:
            self._universe[t] = sorted(
                o for o, ot in self.objects.items() if type_ok(self.domain, ot, t)
            )
        return self._universe[t]

    def _index_for(self, pred: str) -> FactIndex | None:
        if pred in self.derived_preds:
            if self.eval_mode or pred not in self.prunable:
                return None
            return self.reach
        if pred in self.fluent_preds:
            return self.reach
        return self.static

    def bindings(
        self, params: Params, atoms: list[Atom], sub: dict[str, str]
    ) -> Iterator[dict[str, str]]:
        """All extensions of ``sub`` to ``params`` under which every atom may hold.

        A join: atoms are taken in `_join_order`, and each looks up only the tuples that
        agree with what is bound so far (a hash index on those positions), in index order,
        so the order is deterministic."""
        pvars = {v for v, _ in params}
        usable = []
        for a in atoms:
            idx = self._index_for(a.pred)
            if idx is None:
                continue
            if all((not x.startswith("?")) or x in pvars or x in sub for x in a.args):
                usable.append((a, idx))
        ptypes = dict(params)
        bound = set(sub)
        steps = []
        order = _join_order([(a.args, a.pred, idx) for a, idx in usable], bound)
        for args, table, key_pos in order:
            free = tuple((j, x) for j, x in enumerate(args) if x.startswith("?") and x not in bound)
            steps.append((args, table, key_pos, free))
            bound.update(x for x in args if x.startswith("?"))

        def rec(i: int, cur: dict[str, str]) -> Iterator[dict[str, str]]:
            if i == len(steps):
                rest = [v for v, _ in params if v not in cur]
                if not rest:
                    yield cur
                    return
                for combo in itertools.product(*(self.universe(ptypes[v]) for v in rest)):
                    yield {**cur, **dict(zip(rest, combo, strict=True))}
                return
            args, table, key_pos, free = steps[i]
            key = tuple(cur.get(args[j], args[j]) for j in key_pos)
            for tup in table.get(key, ()):
                new = dict(cur) if free else cur
                ok = True
                for j, x in free:
                    val = tup[j]
                    b = new.get(x)
                    if b is None:
                        if x in ptypes and (
                            val not in self.objects
                            or not type_ok(self.domain, self.objects[val], ptypes[x])
                        ):
                            ok = False
                            break
                        new[x] = val
                    elif b != val:  # a variable twice in one atom
                        ok = False
                        break
                if ok:
                    yield from rec(i + 1, new)

        yield from rec(0, dict(sub))

    # ------------------------------------------------------------------ DNF compilation
    def dnf(self, f: Formula, sub: dict[str, str], pol: bool = True) -> list[Term]:
        if isinstance(f, Atom):
            fact = (f.pred, *(sub.get(a, a) for a in f.args))
            return self._atom(fact, pol)
        if isinstance(f, Not):
            return self.dnf(f.arg, sub, not pol)
        if isinstance(f, And | Or):
            return self._junction(f, sub, pol)
        # Exists: a disjunction over bindings (its negation a conjunction)
        inner = {k: v for k, v in sub.items() if k not in {p for p, _ in f.params}}
        req = required_atoms(f.body, True)
        parts = []
        for b in self.bindings(f.params, req, inner):
            part = self.dnf(f.body, b, pol)
            if pol and part and not part[0][0] and not part[0][1]:
                return _TRUE
            if not pol and not part:
                return _FALSE
            parts.append(part)
        return _disj(parts) if pol else _conj(parts)

    def _junction(self, f: And | Or, sub: dict[str, str], pol: bool) -> list[Term]:
        """An And / Or: its static parts (equality, facts no action changes) first, since
        one of them often decides it (a certified cfreetraj under "not unsafetraj", for
        every placed box), then the rest in order; the terms are those of all parts."""
        conj = isinstance(f, And) == pol
        cheap = self._cheap.get(id(f))
        if cheap is None:
            cheap = tuple(i for i, x in enumerate(f.args) if self._is_static(x))
            self._cheap[id(f)] = cheap
        parts: list[list[Term] | None] = [None] * len(f.args)
        for i in cheap:
            part = self.dnf(f.args[i], sub, pol)
            if conj and not part:
                return _FALSE
            if not conj and part and not part[0][0] and not part[0][1]:
                return _TRUE
            parts[i] = part
        done = [
            p if p is not None else self.dnf(x, sub, pol)
            for p, x in zip(parts, f.args, strict=True)
        ]
        return _conj(done) if conj else _disj(done)

    def _is_static(self, f: Formula) -> bool:
        while isinstance(f, Not):
            f = f.arg
        return isinstance(f, Atom) and (
            f.pred == "=" or (f.pred not in self.fluent_preds and f.pred not in self.derived_preds)
        )

    def _atom(self, fact: Fact, pol: bool) -> list[Term]:
        pred = fact[0]
        if pred == "=":
            return _TRUE if (fact[1] == fact[2]) == pol else _FALSE
        if pred in self.derived_preds:
            key = (fact, pol)
            if key not in self._memo:
                ax = self.domain.axioms[pred]
                if len(ax.parameters) != len(fact) - 1:
                    raise PDDLError(f"derived {pred}: wrong arity in {fact}")
                asub = {v: a for (v, _), a in zip(ax.parameters, fact[1:], strict=True)}
                self._memo[key] = self.dnf(ax.body, asub, pol)
            return self._memo[key]
        if pred in self.fluent_preds:
            if self.eval_mode:
                return _TRUE if (fact in self.reach) == pol else _FALSE
            if fact not in self.reach:
                return _FALSE if pol else _TRUE
            return [(frozenset([(pol, fact)]), frozenset())]
        true = fact in self.static
        if true != pol:
            return _FALSE
        if pol and fact in self.optimistic:
            return [(frozenset(), frozenset([fact]))]
        return _TRUE

    # ------------------------------------------------------------------ reachability
    def _action_bindings(self, act: Action) -> Iterator[dict[str, str]]:
        yield from self.bindings(act.parameters, required_atoms(act.precondition), {})

    def compute_reachability(self, init_fluents: Iterable[Fact]) -> None:
        for f in init_fluents:
            self.reach.add(f)
        axioms = [ax for p, ax in self.domain.axioms.items() if p in self.prunable]
        while True:
            changed = False
            for ax in axioms:
                extra: Params = ()
                body = ax.body
                if isinstance(body, Exists):  # bind the quantified vars too (projected away)
                    extra, body = body.params, body.body
                atoms = required_atoms(body)
                seen = set()
                for b in self.bindings(ax.parameters + extra, atoms, {}):
                    fact = (ax.pred, *(b[v] for v, _ in ax.parameters))
                    if fact in seen:
                        continue
                    seen.add(fact)
                    changed |= self.reach.add(fact)
            for act in self.domain.actions:
                for b in list(self._action_bindings(act)):
                    for a in act.add:
                        changed |= self.reach.add((a.pred, *(b.get(x, x) for x in a.args)))
            if not changed:
                break
        self._memo.clear()

    def holds(self, f: Formula, sub: dict[str, str] | None = None) -> bool:
        return bool(self.dnf(f, sub or {}, True))

    def supports(self, f: Formula, sub: dict[str, str] | None = None) -> frozenset[Fact] | None:
        """Evaluation mode: the fewest optimistic facts that make ``f`` true (None: false)."""
        terms = self.dnf(f, sub or {}, True)
        if not terms:
            return None
        return min(terms, key=lambda t: (len(t[1]), sorted(t[1])))[1]


def _conj(parts: list[list[Term]]) -> list[Term]:
    out: list[Term] = _TRUE
    for part in sorted(parts, key=len):
        if not part:
            return _FALSE
        if part is _TRUE or (len(part) == 1 and not part[0][0] and not part[0][1]):
            continue
        new: list[Term] = []
        for lits, sups in out:
            for l2, s2 in part:
                merged = lits | l2
                if any((not p, f) in merged for p, f in merged):
                    continue  # contradictory term
                new.append((merged, sups | s2))
        if len(new) > MAX_TERMS:
            raise PDDLError(f"precondition DNF exceeds {MAX_TERMS} terms")
        out = new
        if not out:
            return _FALSE
    return _dedupe(out)


def _disj(parts: list[list[Term]]) -> list[Term]:
    terms = [t for p in parts for t in p]
    if not terms:
        return _FALSE
    for lits, sups in terms:
        if not lits and not sups:
            return _TRUE
    # an unconditional term makes the others redundant; keep the one with the fewest supports
    free = [t for t in terms if not t[0]]
    if free:
        return [min(free, key=lambda t: (len(t[1]), sorted(t[1])))]
    return _dedupe(terms)


def _dedupe(terms: list[Term]) -> list[Term]:
    seen: set[Term] = set()
    out = []
    for t in terms:
        if t not in seen:
            seen.add(t)
            out.append(t)
    return out


def _ground_atom(a: Atom, sub: dict[str, str]) -> Fact:
    return (a.pred, *(sub.get(x, x) for x in a.args))


def ground_task(
    domain: Domain,
    objects: dict[str, str],
    facts: Iterable[Fact],
    goal: Formula,
    optimistic: Iterable[Fact] = (),
) -> StripsTask:
    """Compile (domain, objects, facts, goal) into a positive STRIPS task.

    ``facts`` holds the initial state and all static facts (incl. stream-certified ones);
    ``optimistic`` is the subset that is only assumed (placeholder results) and is recorded in
    each operator's ``supports``.
    """
    facts = set(facts)
    fluent_preds = domain.fluent_predicates()
    g = Grounder(domain, objects, facts, optimistic)
    init = frozenset(f for f in facts if f[0] in fluent_preds)
    g.compute_reachability(init)

    raw: list[GroundOp] = []
    for act in domain.actions:
        for b in g._action_bindings(act):
            args = tuple(b[v] for v, _ in act.parameters)
            add = frozenset(_ground_atom(a, b) for a in act.add)
            delete = frozenset(_ground_atom(a, b) for a in act.delete) - add
            for k, (lits, sups) in enumerate(g.dnf(act.precondition, b, True)):
                name = f"{act.name}({','.join(args)})" + (f"#{k}" if k else "")
                raw.append(GroundOp(name, act.name, args, lits, add, delete, sups))
    parts = goal.args if isinstance(goal, And) and len(goal.args) > 1 else (goal,)
    if len(parts) == 1:
        for k, (lits, sups) in enumerate(g.dnf(goal, {}, True)):
            raw.append(GroundOp(f"{GOAL_ACTION}#{k}", GOAL_ACTION, (), lits,
                                frozenset([GOAL_FACT]), frozenset(), sups))  # fmt: skip
    else:
        # a conjunctive goal's DNF is the product of its parts' (doorclosed(z) for every
        # state times stowed(b) for every stow pose ran past 20000 terms): each part gets
        # its own operators, which end the plan (no action applies after one) and add the
        # part's fact; one more needs every part's fact
        raw = [replace(op, pre=op.pre | {(False, ENDING)}) for op in raw]
        done, checks = [], []
        for i, part in enumerate(parts):
            fact = (f"{GOAL_FACT[0]}-{i}",)
            done.append(fact)
            terms = g.dnf(part, {}, True)
            if not terms:
                checks = []  # a part that can never hold: no goal operator at all
                break
            for k, (lits, sups) in enumerate(terms):
                checks.append(GroundOp(f"{GOAL_ACTION}#{i}.{k}", GOAL_ACTION, (), lits,
                                       frozenset([fact, ENDING]), frozenset(), sups))  # fmt: skip
        if checks:
            raw += checks
            raw.append(GroundOp(GOAL_ACTION, GOAL_ACTION, (), frozenset((True, f) for f in done),
                                frozenset([GOAL_FACT]), frozenset(), frozenset()))  # fmt: skip

    negated = {f for op in raw for p, f in op.pre if not p}
    s_init = set(init) | {complement(f) for f in negated if f not in init}
    ops = []
    all_facts: set[Fact] = set(s_init) | {GOAL_FACT}
    for op in raw:
        pre = frozenset(f if p else complement(f) for p, f in op.pre)
        add = set(op.add) | {complement(f) for f in op.delete if f in negated}
        dele = set(op.delete) | {complement(f) for f in op.add if f in negated}
        ops.append(
            GroundOp(op.name, op.action, op.args, pre, frozenset(add), frozenset(dele), op.supports)
        )
        all_facts |= pre | add | dele
    return StripsTask(init=frozenset(s_init), goal=frozenset([GOAL_FACT]), ops=ops, facts=all_facts)


def validate_plan(
    domain: Domain,
    objects: dict[str, str],
    facts: Iterable[Fact],
    plan: list[tuple[str, tuple[str, ...]]],
    goal: Formula,
) -> tuple[bool, str]:
    """Simulate ``plan`` from the fluent part of ``facts``; static facts are taken as given."""
    facts = set(facts)
    fluent_preds = domain.fluent_predicates()
    static = {f for f in facts if f[0] not in fluent_preds}
    state = {f for f in facts if f[0] in fluent_preds}
    actions = {a.name: a for a in domain.actions}
    all_objects = dict(domain.constants)
    all_objects.update(objects)
    for i, (name, args) in enumerate(plan):
        act = actions.get(name)
        if act is None:
            return False, f"step {i}: unknown action {name}"
        if len(args) != len(act.parameters):
            return False, f"step {i}: {name} expects {len(act.parameters)} args"
        sub = {v: a for (v, _), a in zip(act.parameters, args, strict=True)}
        for (v, t), a in zip(act.parameters, args, strict=True):
            if a not in all_objects or not type_ok(domain, all_objects[a], t):
                return False, f"step {i}: {a} is not a {t} for {v}"
        g = Grounder(domain, objects, static, state=state)
        if not g.holds(act.precondition, sub):
            return False, f"step {i}: precondition of {name}{args} fails"
        add = {_ground_atom(a, sub) for a in act.add}
        dele = {_ground_atom(a, sub) for a in act.delete}
        state = (state - dele) | add
    if not Grounder(domain, objects, static, state=state).holds(goal):
        return False, "goal not reached"
    return True, "ok"
