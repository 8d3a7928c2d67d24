"""Small domains shared by the engine tests."""

CORRIDOR_DOMAIN = """
(define (domain corridor)
 (:requirements :strips :typing :derived-predicates :negative-preconditions)
 (:types block loc - object heavy - block)
 (:constants home - loc)
 (:predicates (at ?b - block ?l - loc) (adj ?a ?b - loc) (occupied ?l - loc) (good ?l)
              (parked ?b - block))
 (:action move :parameters (?b - block ?from ?to - loc)
   :precondition (and (at ?b ?from) (adj ?from ?to) (not (occupied ?to)) (good ?to))
   :effect (and (at ?b ?to) (not (at ?b ?from))))
 ; negated derived predicate in a precondition, universally quantified
 (:action park :parameters (?b - heavy)
   :precondition (and (at ?b home) (forall (?l - loc) (imply (adj home ?l) (not (occupied ?l)))))
   :effect (parked ?b))
 (:derived (occupied ?l - loc) (exists (?b - block) (at ?b ?l))))
"""


def corridor_problem(n_side: int = 1) -> str:
    """a at l1, b at l2, goal a at l3; a side cell l4 next to l2 makes it solvable."""
    side_objs = " ".join(f"s{i}" for i in range(n_side))
    side_init = " ".join(f"(adj l2 s{i}) (adj s{i} l2) (good s{i})" for i in range(n_side))
    return f"""
(define (problem p) (:domain corridor)
 (:objects a - block b - heavy l1 l2 l3 {side_objs} - loc junk)
 (:init (at a l1) (at b l2) (adj l1 l2) (adj l2 l1) (adj l2 l3) (adj l3 l2)
        (good l1) (good l2) (good l3) (good home) (adj l3 home) (adj home l3) {side_init})
 (:goal (and (at a l3))))
"""
