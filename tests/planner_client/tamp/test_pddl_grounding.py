"""PDDL parsing, typing, derived predicates and grounded operator counts."""

import pytest

from planner_client.tamp import (
    BACKENDS,
    PDDLError,
    TampProblem,
    ground_task,
    parse_domain,
    parse_problem,
    solve_strips,
    validate_plan,
)
from planner_client.tamp.ground import GOAL_ACTION, Grounder, join
from planner_client.tamp.pddl import And, Atom, Exists, Not
from tests.planner_client.tamp.toy_domains import CORRIDOR_DOMAIN, corridor_problem


def _task(n_side: int = 1, goal: str | None = None, home: bool = True):
    dom = parse_domain(CORRIDOR_DOMAIN)
    text = corridor_problem(n_side)
    if not home:
        text = text.replace("(good home)", "")
    if goal:
        text = text.replace("(:goal (and (at a l3)))", f"(:goal {goal})")
    prob = parse_problem(text)
    objects = {**dom.constants, **prob.objects}
    return dom, prob, objects


def test_parse_domain_types_constants_derived():
    dom = parse_domain(CORRIDOR_DOMAIN)
    assert dom.types == {"block": "object", "loc": "object", "heavy": "block"}
    assert dom.constants == {"home": "loc"}
    assert dom.is_subtype("heavy", "block") and not dom.is_subtype("block", "heavy")
    move = dom.actions[0]
    assert move.parameters == (("?b", "block"), ("?from", "loc"), ("?to", "loc"))
    assert move.delete == (Atom("at", ("?b", "?from")),)
    assert isinstance(move.precondition, And)
    assert Not(Atom("occupied", ("?to",))) in move.precondition.args
    ax = dom.axioms["occupied"]
    assert isinstance(ax.body, Exists) and ax.body.params == (("?b", "block"),)
    assert dom.fluent_predicates() == {"at", "parked"}


def test_parse_problem_and_case_and_comments():
    prob = parse_problem(
        "; c\n(define (problem P) (:domain D) (:objects A B - T C)"
        " (:init (On A B) (= (total-cost) 0)) (:goal (and (On B A))))"
    )
    assert prob.objects == {"a": "t", "b": "t", "c": "object"}
    assert prob.init == {("on", "a", "b")}
    assert prob.goal == And((Atom("on", ("b", "a")),))


def test_recursive_derived_rejected():
    text = """(define (domain r) (:predicates (e ?x ?y) (p ?x ?y))
      (:derived (p ?x ?y) (or (e ?x ?y) (exists (?z) (and (e ?x ?z) (p ?z ?y))))))"""
    with pytest.raises(PDDLError, match="recursive"):
        parse_domain(text)


def test_grounded_operator_counts_respect_types():
    dom, prob, objects = _task(n_side=1)
    task = ground_task(dom, objects, prob.init, prob.goal)
    moves = [op for op in task.ops if op.action == "move"]
    # 2 blocks x 8 directed adjacencies whose source each block can reach; 'junk' never used
    assert len(moves) == 16
    assert all("junk" not in op.args for op in task.ops)
    parks = [op for op in task.ops if op.action == "park"]
    assert [op.args for op in parks] == [("b",)]  # only the heavy block
    assert sum(op.action == GOAL_ACTION for op in task.ops) == 1
    # not occupied(to) was compiled to complement atoms ~at(x, to)
    op = next(o for o in moves if o.args == ("a", "l2", "s0"))
    assert {("~at", "b", "s0"), ("~at", "a", "s0"), ("at", "a", "l2")} == set(op.pre)


@pytest.mark.parametrize("backend", BACKENDS)
def test_negated_derived_predicate_blocks_and_unblocks(backend):
    dom, prob, objects = _task(n_side=0, home=False)  # no cell to get b out of the way
    assert solve_strips(ground_task(dom, objects, prob.init, prob.goal), backend).plan is None
    dom, prob, objects = _task(n_side=1)
    res = solve_strips(ground_task(dom, objects, prob.init, prob.goal), backend)
    plan = [(op.action, op.args) for op in res.plan if op.action != GOAL_ACTION]
    assert plan == [
        ("move", ("b", "l2", "s0")),
        ("move", ("a", "l1", "l2")),
        ("move", ("a", "l2", "l3")),
    ]
    ok, msg = validate_plan(dom, objects, prob.init, plan, prob.goal)
    assert ok, msg


@pytest.mark.parametrize("backend", BACKENDS)
def test_existential_goal_and_forall_precondition(backend):
    goal = "(and (parked b) (exists (?l - loc) (and (at a ?l) (adj ?l l2))))"
    dom, prob, objects = _task(n_side=1, goal=goal)
    res = solve_strips(ground_task(dom, objects, prob.init, prob.goal), backend)
    plan = [(op.action, op.args) for op in res.plan if op.action != GOAL_ACTION]
    ok, msg = validate_plan(dom, objects, prob.init, plan, prob.goal)
    assert ok, msg
    assert plan[-1] == ("park", ("b",)) or ("park", ("b",)) in plan
    # park needs home's neighbours free: validate rejects parking with l3 occupied
    good = [("move", ("b", "l2", "l3")), ("move", ("b", "l3", "home")), ("park", ("b",))]
    assert validate_plan(dom, objects, prob.init, good, prob.goal) == (True, "ok")
    assert validate_plan(dom, objects, prob.init, good[:2], prob.goal) == (
        False,
        "goal not reached",
    )
    bad = [good[0], ("move", ("a", "l1", "l2")), good[1], ("move", ("a", "l2", "l3")), good[2]]
    ok, msg = validate_plan(dom, objects, prob.init, bad, prob.goal)
    assert not ok and "step 4" in msg  # park with a on home's neighbour l3


def test_evaluation_mode_supports():
    dom, prob, objects = _task(n_side=1)
    g = Grounder(dom, objects, prob.init, state={("at", "a", "l1")})
    assert g.holds(Not(Atom("occupied", ("l2",))))
    assert not g.holds(Not(Atom("occupied", ("l1",))))


def test_from_pddl_builds_problem():
    tp = TampProblem.from_pddl(CORRIDOR_DOMAIN, corridor_problem(1), {"a": 1.0})
    assert tp.objects["a"] == 1.0 and tp.objects["l1"] == "l1"
    assert tp.object_types["b"] == "heavy" and tp.object_types["home"] == "loc"


JOIN_DOMAIN = """
(define (domain join)
  (:requirements :strips :typing)
  (:types thing)
  (:predicates (r ?a ?b) (s ?b ?c) (t ?a ?a2) (mark ?a))
  (:action noop :parameters (?a - thing) :precondition (mark ?a) :effect (mark ?a)))
"""


def test_bindings_are_the_join_a_scan_gives():
    """The hash-indexed join yields exactly the bindings (in a deterministic order) that scanning
    every tuple of every atom's index gives: a shared variable, a repeated variable within
    one atom, a constant argument and a pre-bound variable."""
    import itertools
    import random

    dom = parse_domain(JOIN_DOMAIN)
    rnd = random.Random(0)
    names = [f"o{i}" for i in range(7)]
    facts = {(p, rnd.choice(names), rnd.choice(names)) for p in "rst" for _ in range(30)}
    facts |= {("t", n, n) for n in names[:3]}
    g = Grounder(dom, {n: "thing" for n in names}, facts)
    params = (("?x", "thing"), ("?y", "thing"), ("?z", "thing"))
    atoms = [Atom("r", ("?x", "?y")), Atom("s", ("?y", "?z")), Atom("t", ("?z", "?z"))]

    def scan(sub):
        order = sorted(atoms, key=lambda a: len(g.static.by_pred[a.pred]))
        out = [dict(sub)]
        for a in order:
            nxt = []
            for cur in out:
                for tup in g.static.by_pred[a.pred]:
                    new, ok = dict(cur), True
                    for x, v in zip(a.args, tup, strict=True):
                        if x.startswith("?"):
                            ok = new.setdefault(x, v) == v
                        else:
                            ok = x == v
                        if not ok:
                            break
                    if ok:
                        nxt.append(new)
            out = nxt
        return out

    def items(bs):
        return sorted(tuple(sorted(b.items())) for b in bs)

    for sub in ({}, {"?x": "o1"}, {"?y": "o2"}):
        got = list(g.bindings(params, atoms, sub))
        assert items(got) == items(scan(sub))
        assert got == list(g.bindings(params, atoms, sub))  # deterministic order
    assert list(g.bindings(params, atoms, {})), "the random facts should give some join"
    const = [Atom("r", ("o3", "?y")), Atom("s", ("?y", "?z"))]
    want = [
        {"?y": b, "?z": c}
        for (_, a, b), (_, b2, c) in itertools.product(
            sorted(f for f in facts if f[0] == "r"), sorted(f for f in facts if f[0] == "s")
        )
        if a == "o3" and b == b2
    ]
    got = list(g.bindings((("?y", "thing"), ("?z", "thing")), const, {}))
    assert sorted(map(sorted, map(dict.items, got))) == sorted(map(sorted, map(dict.items, want)))


def test_join_new_gives_every_binding_that_uses_a_new_fact():
    """Semi-naive evaluation: the join over old + new facts is the old join plus the
    bindings `join_new` finds, and each of those uses a new fact."""
    import random

    from planner_client.tamp.ground import FactIndex, join, join_new

    rnd = random.Random(1)
    names = [f"o{i}" for i in range(6)]
    facts = sorted({(p, rnd.choice(names), rnd.choice(names)) for p in "rs" for _ in range(25)})
    old, new = facts[::2], facts[1::2]
    atoms = [("r", "?x", "?y"), ("s", "?y", "?z"), ("r", "?z", "o1")]

    def key(b):
        return tuple(sorted(b.items()))

    full = {key(b) for b in join(atoms, FactIndex(facts))}
    before = {key(b) for b in join(atoms, FactIndex(old))}
    found = [key(b) for b in join_new(atoms, FactIndex(facts), new)]
    assert full == before | set(found) and found
    new_set = set(new)
    for b in map(dict, found):
        used = {(a[0], *(b.get(x, x) for x in a[1:])) for a in atoms}
        assert used & new_set


def test_join_order_ties_a_connected_atom_before_a_large_unconnected_one():
    """After a small atom binds ?x, the atom sharing ?x comes before the large one that
    shares nothing yet (size order alone would enumerate small x big first)."""
    from planner_client.tamp.ground import FactIndex, _join_order

    facts = [("small", f"a{i}") for i in range(2)] + [("big", f"b{i}") for i in range(50)]
    facts += [("link", "a0", "b3"), ("link", "a1", "b7"), ("link", "a1", "b9")]
    facts += [("link", f"c{i}", "b1") for i in range(20)]
    idx = FactIndex(facts)
    atoms = [(("?x",), "small", idx), (("?y",), "big", idx), (("?x", "?y"), "link", idx)]
    order = [args for args, _, _ in _join_order(atoms, set())]
    assert order == [("?x",), ("?x", "?y"), ("?y",)]
    got = {tuple(sorted(b.items())) for b in join([("small", "?x"), ("big", "?y"),
                                                   ("link", "?x", "?y")], idx)}  # fmt: skip
    assert got == {(("?x", "a0"), ("?y", "b3")), (("?x", "a1"), ("?y", "b7")),
                   (("?x", "a1"), ("?y", "b9"))}  # fmt: skip


PARTS_DOMAIN = """
(define (domain parts)
  (:requirements :strips :existential-preconditions)
  (:predicates (cand ?z) (good ?z) (spot ?p) (nice ?p) (atz ?z) (atp ?p) (on) (lit))
  (:action setz :parameters (?z) :precondition (cand ?z) :effect (atz ?z))
  (:action setp :parameters (?p) :precondition (spot ?p) :effect (atp ?p))
  (:action turn-on :parameters () :precondition (and) :effect (on))
  (:action light :parameters () :precondition (and) :effect (and (lit) (not (on)))))
"""


def _parts(goal: str, n: int = 30):
    dom = parse_domain(PARTS_DOMAIN)
    objs = " ".join([f"z{i}" for i in range(n)] + [f"p{i}" for i in range(n)])
    init = " ".join([f"(cand z{i}) (good z{i})" for i in range(n)]
                    + [f"(spot p{i}) (nice p{i})" for i in range(n)])  # fmt: skip
    prob = parse_problem(
        f"(define (problem q) (:domain parts) (:objects {objs}) (:init {init}) (:goal {goal}))"
    )
    return dom, prob, {**dom.constants, **prob.objects}


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_conjunctive_goal_grounds_part_by_part_and_holds_at_the_end(backend):
    """Each part of a conjunctive goal gets its own operators (30 + 30 + 1, not the product
    30 x 30), and every part holds in the final state: a plan that checks `on`, then
    lights (which switches it off), is not a plan."""
    goal = ("(and (exists (?z) (and (atz ?z) (good ?z))) "
            "(exists (?p) (and (atp ?p) (nice ?p))))")  # fmt: skip
    dom, prob, objects = _parts(goal)
    task = ground_task(dom, objects, prob.init, prob.goal)
    assert sum(op.action == GOAL_ACTION for op in task.ops) == 30 + 30 + 1
    res = solve_strips(task, backend)
    plan = [(op.action, op.args) for op in res.plan if op.action != GOAL_ACTION]
    assert validate_plan(dom, objects, prob.init, plan, prob.goal) == (True, "ok")

    dom, prob, objects = _parts("(and (on) (lit))", n=1)
    res = solve_strips(ground_task(dom, objects, prob.init, prob.goal), backend)
    plan = [(op.action, op.args) for op in res.plan if op.action != GOAL_ACTION]
    assert plan == [("light", ()), ("turn-on", ())]
    assert validate_plan(dom, objects, prob.init, plan, prob.goal) == (True, "ok")


def test_the_search_stops_at_its_deadline():
    """pyperplan's search checks its deadline at every expansion (every 64 let one search
    on a task of thousands of operators run two minutes past its budget)."""
    from planner_client.tamp.backends import PlannerTimeout

    dom, prob, objects = _parts("(and (on) (lit))", n=3)
    task = ground_task(dom, objects, prob.init, prob.goal)
    assert solve_strips(task, "pyperplan", max_time=60.0).plan is not None
    with pytest.raises(PlannerTimeout):
        solve_strips(task, "pyperplan", max_time=1e-9)


SAFE_DOMAIN = """
(define (domain safe)
  (:requirements :strips :negative-preconditions :derived-predicates)
  (:predicates (traj ?t) (place ?p) (at ?p) (cfree ?t ?p) (done ?t) (unsafe ?t))
  (:derived (unsafe ?t) (exists (?p) (and (at ?p) (not (cfree ?t ?p)))))
  (:action go :parameters (?t) :precondition (and (traj ?t) (not (unsafe ?t)))
   :effect (done ?t))
  (:action put :parameters (?p) :precondition (place ?p) :effect (at ?p)))
"""


def test_static_parts_decide_a_junction_first_with_the_same_operators(monkeypatch):
    """A negated derived predicate over every place: a certified `cfree` decides its
    junction before the fluent part is compiled. The operators are exactly those of
    compiling every part, with fewer DNF calls."""
    dom = parse_domain(SAFE_DOMAIN)
    n = 12
    objs = " ".join([f"t{i}" for i in range(n)] + [f"p{i}" for i in range(n)])
    init = [f"(traj t{i}) (place p{i})" for i in range(n)]
    init += [f"(cfree t{i} p{j})" for i in range(n) for j in range(n) if (i + j) % 5]
    prob = parse_problem(f"(define (problem q) (:domain safe) (:objects {objs}) "
                         f"(:init {' '.join(init)}) (:goal (done t0)))")  # fmt: skip
    objects = {**dom.constants, **prob.objects}

    def grounded():
        calls = 0
        dnf = Grounder.dnf

        def counted(self, *a, **k):
            nonlocal calls
            calls += 1
            return dnf(self, *a, **k)

        monkeypatch.setattr(Grounder, "dnf", counted)
        task = ground_task(dom, objects, prob.init, prob.goal)
        monkeypatch.setattr(Grounder, "dnf", dnf)
        ops = sorted(
            (op.name, sorted(op.pre), sorted(op.add), sorted(op.delete)) for op in task.ops
        )
        return ops, calls

    fast, fast_calls = grounded()
    monkeypatch.setattr(Grounder, "_is_static", lambda self, f: False)
    full, full_calls = grounded()
    assert fast == full and len(fast) > n
    assert fast_calls < 0.9 * full_calls
