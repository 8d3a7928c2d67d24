"""The PDDL problem of a microwave task: initial objects, facts and the goal."""

from __future__ import annotations

from pathlib import Path

from planner_client.domains.microwave.world import BoxPose, Conf, LatentState, MicrowaveProblem
from planner_client.tamp import TampProblem

DOMAIN_FILE = Path(__file__).with_name("domain.pddl")
OBJECT = "mw"  # the articulated object's PDDL name
Z0, Q0 = "z0", "q0"


def initial_pose_name(box: str) -> str:
    return f"p0_{box}"


def goal_formula(problem: MicrowaveProblem) -> str:
    parts = []
    if problem.goal_door == "closed":
        parts.append(f"(exists (?z) (and (atlatent {OBJECT} ?z) (doorclosed {OBJECT} ?z)))")
    elif problem.goal_door == "open":
        parts.append(f"(exists (?z) (and (atlatent {OBJECT} ?z) (dooropen {OBJECT} ?z)))")
    parts += [f"(stowed {b})" for b in problem.goal_stowed]
    return parts[0] if len(parts) == 1 else "(and " + " ".join(parts) + ")"


def pddl_problem(problem: MicrowaveProblem) -> str:
    objs = [OBJECT, Z0, Q0]
    init = [
        f"(articulated {OBJECT})",
        f"(latent {OBJECT} {Z0})",
        f"(atlatent {OBJECT} {Z0})",
        f"(conf {Q0})",
        f"(atconf {Q0})",
        "(canmove)",
    ]
    for b in sorted(problem.boxes):
        p = initial_pose_name(b)
        objs += [b, p]
        init += [f"(box {b})", f"(pose {b} {p})", f"(pickable {b} {p})", f"(atpose {b} {p})"]
        # distinct boxes: a motion is checked only against the boxes it does not carry
        init += [f"(other {b} {b2})" for b2 in sorted(problem.boxes) if b2 != b]
    return "\n".join(
        [
            "(define (problem microwave-task)",
            "  (:domain dimsam-microwave)",
            f"  (:objects {' '.join(objs)})",
            "  (:init " + " ".join(init) + ")",
            f"  (:goal {goal_formula(problem)}))",
        ]
    )


def make_problem(problem: MicrowaveProblem, z0: LatentState) -> TampProblem:
    """The TAMP problem with its initial values: the observed latent state, the start
    configuration and every box's known pose."""
    values: dict[str, object] = {
        OBJECT: problem.object_name,
        Z0: z0,
        Q0: Conf(problem.home, label="start"),
    }
    for name, b in problem.boxes.items():
        values[name] = b
        values[initial_pose_name(name)] = BoxPose(name, b.pose, "initial")
    return TampProblem.from_pddl(DOMAIN_FILE.read_text(), pddl_problem(problem), values)
