"""2D continuous pick-and-place domain for the TAMP engine (PDDL + hand-written samplers)."""

from planner_client.domains.two_d.problems import (
    DOMAIN_FILE,
    load_world,
    make_problem,
    pddl_problem,
    problem_names,
)
from planner_client.domains.two_d.streams import make_streams
from planner_client.domains.two_d.world import Block, Rect, Region, Traj, World

__all__ = [
    "DOMAIN_FILE",
    "Block",
    "Rect",
    "Region",
    "Traj",
    "World",
    "load_world",
    "make_problem",
    "make_streams",
    "pddl_problem",
    "problem_names",
]
