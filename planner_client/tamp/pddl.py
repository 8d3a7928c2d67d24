"""A small PDDL reader: domains (types, constants, predicates, actions, derived predicates)
and problems (objects, init, goal).

Supported: typed and untyped parameter lists (incl. ``(either a b)``), ``and``/``or``/``not``/
``imply``/``exists``/``forall`` and ``=`` in preconditions, goals and derived-predicate bodies,
add and delete effects (``(not ...)``). ``(increase (total-cost) ...)`` effects are read and
ignored (plans are unit cost). Conditional and quantified effects are rejected with a clear error.
All symbols are lower-cased (PDDL is case-insensitive).

A fact is a plain tuple ``(predicate, arg1, ...)``; a lifted atom uses ``?x`` variables as args.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

Fact = tuple[str, ...]
Params = tuple[tuple[str, str], ...]  # ((?var, type), ...)


class PDDLError(ValueError):
    """Malformed or unsupported PDDL."""


# ----------------------------------------------------------------------------- formulas
@dataclass(frozen=True)
class Atom:
    pred: str
    args: tuple[str, ...]

    def __str__(self) -> str:
        return "(" + " ".join((self.pred, *self.args)) + ")"


@dataclass(frozen=True)
class Not:
    arg: Formula


@dataclass(frozen=True)
class And:
    args: tuple[Formula, ...]


@dataclass(frozen=True)
class Or:
    args: tuple[Formula, ...]


@dataclass(frozen=True)
class Exists:
    params: Params
    body: Formula


Formula = Union[Atom, Not, And, Or, Exists]  # noqa: UP007 (recursive alias)
TRUE: Formula = And(())
FALSE: Formula = Or(())


def free_vars(f: Formula) -> set[str]:
    if isinstance(f, Atom):
        return {a for a in f.args if a.startswith("?")}
    if isinstance(f, Not):
        return free_vars(f.arg)
    if isinstance(f, And | Or):
        out: set[str] = set()
        for a in f.args:
            out |= free_vars(a)
        return out
    return free_vars(f.body) - {v for v, _ in f.params}


def formula_preds(f: Formula) -> set[str]:
    if isinstance(f, Atom):
        return {f.pred}
    if isinstance(f, Not):
        return formula_preds(f.arg)
    if isinstance(f, And | Or):
        out: set[str] = set()
        for a in f.args:
            out |= formula_preds(a)
        return out
    return formula_preds(f.body)


# ----------------------------------------------------------------------------- model
@dataclass(frozen=True)
class Action:
    name: str
    parameters: Params
    precondition: Formula
    add: tuple[Atom, ...]
    delete: tuple[Atom, ...]


@dataclass(frozen=True)
class Axiom:
    """Derived predicate ``(pred *params) <- body``."""

    pred: str
    parameters: Params
    body: Formula


@dataclass
class Domain:
    name: str
    requirements: tuple[str, ...] = ()
    types: dict[str, str] = field(default_factory=dict)  # child -> parent
    constants: dict[str, str] = field(default_factory=dict)
    predicates: dict[str, Params] = field(default_factory=dict)
    actions: list[Action] = field(default_factory=list)
    axioms: dict[str, Axiom] = field(default_factory=dict)

    def is_subtype(self, t: str, parent: str) -> bool:
        if parent == "object":
            return True
        seen = set()
        while t not in seen:
            if t == parent:
                return True
            seen.add(t)
            t = self.types.get(t, "object")
        return False

    def fluent_predicates(self) -> set[str]:
        """Predicates some action changes; the rest are static (or derived, for axioms)."""
        out: set[str] = set()
        for a in self.actions:
            out |= {x.pred for x in a.add} | {x.pred for x in a.delete}
        return out


@dataclass
class Problem:
    name: str
    domain_name: str
    objects: dict[str, str] = field(default_factory=dict)
    init: set[Fact] = field(default_factory=set)
    goal: Formula = TRUE


# ----------------------------------------------------------------------------- s-expressions
SExpr = Union[str, list["SExpr"]]  # noqa: UP007


def parse_sexpr(text: str) -> SExpr:
    tokens: list[str] = []
    for line in text.splitlines():
        line = line.split(";", 1)[0]
        tokens += line.replace("(", " ( ").replace(")", " ) ").split()
    stack: list[list[SExpr]] = [[]]
    for tok in tokens:
        if tok == "(":
            stack.append([])
        elif tok == ")":
            if len(stack) == 1:
                raise PDDLError("unbalanced ')'")
            done = stack.pop()
            stack[-1].append(done)
        else:
            stack[-1].append(tok.lower())
    if len(stack) != 1:
        raise PDDLError("unbalanced '('")
    if len(stack[0]) != 1:
        raise PDDLError("expected exactly one top-level expression")
    return stack[0][0]


def _typed_list(items: list[SExpr]) -> list[tuple[str, str]]:
    """``a b - t c`` -> [(a,t),(b,t),(c,object)]; ``(either t1 t2)`` becomes 'either:t1:t2'."""
    out: list[tuple[str, str]] = []
    pending: list[str] = []
    i = 0
    while i < len(items):
        tok = items[i]
        if tok == "-":
            if i + 1 >= len(items):
                raise PDDLError("dangling '-' in typed list")
            t = items[i + 1]
            if isinstance(t, list):
                if not t or t[0] != "either":
                    raise PDDLError(f"bad type {t}")
                tname = "either:" + ":".join(str(x) for x in t[1:])
            else:
                tname = t
            out += [(p, tname) for p in pending]
            pending = []
            i += 2
            continue
        if not isinstance(tok, str):
            raise PDDLError(f"unexpected list in typed list: {tok}")
        pending.append(tok)
        i += 1
    out += [(p, "object") for p in pending]
    return out


def _atom(e: SExpr) -> Atom:
    if not isinstance(e, list) or not e or not all(isinstance(x, str) for x in e):
        raise PDDLError(f"expected an atom, got {e}")
    return Atom(str(e[0]), tuple(str(x) for x in e[1:]))


def parse_formula(e: SExpr) -> Formula:
    if not isinstance(e, list):
        raise PDDLError(f"expected a formula, got {e!r}")
    if not e:
        return TRUE
    head = e[0]
    if head == "and":
        return And(tuple(parse_formula(x) for x in e[1:]))
    if head == "or":
        return Or(tuple(parse_formula(x) for x in e[1:]))
    if head == "not":
        if len(e) != 2:
            raise PDDLError(f"bad not: {e}")
        return Not(parse_formula(e[1]))
    if head == "imply":
        return Or((Not(parse_formula(e[1])), parse_formula(e[2])))
    if head in ("exists", "forall"):
        if len(e) != 3 or not isinstance(e[1], list):
            raise PDDLError(f"bad {head}: {e}")
        params = tuple(_typed_list(e[1]))
        body = parse_formula(e[2])
        # forall x. f  ==  not exists x. not f  (one quantifier kind downstream)
        return Exists(params, body) if head == "exists" else Not(Exists(params, Not(body)))
    return _atom(e)


def _effects(e: SExpr, add: list[Atom], delete: list[Atom]) -> None:
    if not isinstance(e, list) or not e:
        return
    head = e[0]
    if head == "and":
        for x in e[1:]:
            _effects(x, add, delete)
    elif head == "not":
        delete.append(_atom(e[1]))
    elif head in ("increase", "decrease", "assign"):
        return  # action costs: plans here are unit cost
    elif head in ("when", "forall"):
        raise PDDLError(f"'{head}' effects are not supported")
    else:
        add.append(_atom(e))


def _keyword_args(items: list[SExpr]) -> dict[str, SExpr]:
    out: dict[str, SExpr] = {}
    i = 0
    while i < len(items):
        key = items[i]
        if not isinstance(key, str) or not key.startswith(":"):
            raise PDDLError(f"expected a keyword, got {key}")
        out[key] = items[i + 1] if i + 1 < len(items) else []
        i += 2
    return out


def parse_domain(text: str) -> Domain:
    e = parse_sexpr(text)
    if not isinstance(e, list) or e[0] != "define":
        raise PDDLError("domain must start with (define ...)")
    header = e[1]
    if not isinstance(header, list) or header[0] != "domain":
        raise PDDLError("expected (domain NAME)")
    dom = Domain(name=str(header[1]))
    for sec in e[2:]:
        if not isinstance(sec, list) or not sec:
            raise PDDLError(f"bad domain section {sec}")
        kind = sec[0]
        if kind == ":requirements":
            dom.requirements = tuple(str(x) for x in sec[1:])
        elif kind == ":types":
            for child, parent in _typed_list(sec[1:]):
                dom.types[child] = parent
        elif kind == ":constants":
            dom.constants.update(dict(_typed_list(sec[1:])))
        elif kind == ":predicates":
            for p in sec[1:]:
                if not isinstance(p, list):
                    raise PDDLError(f"bad predicate {p}")
                dom.predicates[str(p[0])] = tuple(_typed_list(p[1:]))
        elif kind == ":functions":
            continue
        elif kind == ":action":
            name = str(sec[1])
            kw = _keyword_args(sec[2:])
            params = kw.get(":parameters", [])
            if not isinstance(params, list):
                raise PDDLError(f"bad parameters in {name}")
            add: list[Atom] = []
            delete: list[Atom] = []
            _effects(kw.get(":effect", []), add, delete)
            dom.actions.append(
                Action(
                    name=name,
                    parameters=tuple(_typed_list(params)),
                    precondition=parse_formula(kw.get(":precondition", [])),
                    add=tuple(add),
                    delete=tuple(delete),
                )
            )
        elif kind == ":derived":
            head = sec[1]
            if not isinstance(head, list):
                raise PDDLError(f"bad derived head {head}")
            pred = str(head[0])
            params = tuple(_typed_list(head[1:]))
            body = parse_formula(sec[2])
            if pred in dom.axioms:
                # several rules for one predicate: rename to the first rule's variables, then OR
                old = dom.axioms[pred]
                if len(old.parameters) != len(params):
                    raise PDDLError(f"derived {pred}: arity mismatch")
                ren = {v: ov for (v, _), (ov, _) in zip(params, old.parameters, strict=True)}
                body = rename(body, ren)
                dom.axioms[pred] = Axiom(pred, old.parameters, Or((old.body, body)))
            else:
                dom.axioms[pred] = Axiom(pred, params, body)
            dom.predicates.setdefault(pred, params)
        else:
            raise PDDLError(f"unsupported domain section {kind}")
    _check_axioms(dom)
    return dom


def rename(f: Formula, sub: dict[str, str]) -> Formula:
    if isinstance(f, Atom):
        return Atom(f.pred, tuple(sub.get(a, a) for a in f.args))
    if isinstance(f, Not):
        return Not(rename(f.arg, sub))
    if isinstance(f, And):
        return And(tuple(rename(a, sub) for a in f.args))
    if isinstance(f, Or):
        return Or(tuple(rename(a, sub) for a in f.args))
    inner = {k: v for k, v in sub.items() if k not in {p for p, _ in f.params}}
    return Exists(f.params, rename(f.body, inner))


def _check_axioms(dom: Domain) -> None:
    """Derived predicates are inlined during grounding, so they must not be recursive."""
    deps = {p: formula_preds(ax.body) & set(dom.axioms) for p, ax in dom.axioms.items()}
    state: dict[str, int] = {}

    def visit(p: str) -> None:
        if state.get(p) == 1:
            raise PDDLError(f"recursive derived predicate {p} is not supported")
        if state.get(p) == 2:
            return
        state[p] = 1
        for q in deps[p]:
            visit(q)
        state[p] = 2

    for p in deps:
        visit(p)
    fluents = dom.fluent_predicates()
    if fluents & set(dom.axioms):
        raise PDDLError(f"derived predicates used in effects: {sorted(fluents & set(dom.axioms))}")


def parse_problem(text: str) -> Problem:
    e = parse_sexpr(text)
    if not isinstance(e, list) or e[0] != "define":
        raise PDDLError("problem must start with (define ...)")
    header = e[1]
    if not isinstance(header, list) or header[0] != "problem":
        raise PDDLError("expected (problem NAME)")
    prob = Problem(name=str(header[1]), domain_name="")
    for sec in e[2:]:
        if not isinstance(sec, list) or not sec:
            raise PDDLError(f"bad problem section {sec}")
        kind = sec[0]
        if kind == ":domain":
            prob.domain_name = str(sec[1])
        elif kind == ":objects":
            prob.objects.update(dict(_typed_list(sec[1:])))
        elif kind == ":init":
            for f in sec[1:]:
                if isinstance(f, list) and f and f[0] == "=":
                    continue  # numeric fluents (e.g. total-cost) are ignored
                a = _atom(f)
                prob.init.add((a.pred, *a.args))
        elif kind == ":goal":
            prob.goal = parse_formula(sec[1])
        elif kind in (":metric", ":requirements"):
            continue
        else:
            raise PDDLError(f"unsupported problem section {kind}")
    return prob


def load_domain(path: str | Path) -> Domain:
    return parse_domain(Path(path).read_text())


def load_problem(path: str | Path) -> Problem:
    return parse_problem(Path(path).read_text())
