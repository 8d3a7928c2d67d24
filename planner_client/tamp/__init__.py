"""Generic TAMP engine: PDDL + Python streams solved by PDDLStream's Adaptive algorithm.

Public API::

    from planner_client.tamp import AdaptiveConfig, TampProblem, solve, stream
    sol = solve(problem, streams, AdaptiveConfig(planner="pyperplan"))
    sol.status, sol.plan, sol.cost, sol.stats
"""

from planner_client.tamp.adaptive import (
    AdaptiveConfig,
    Solution,
    Stats,
    TampProblem,
    solve,
    value_key,
)
from planner_client.tamp.backends import BACKENDS, solve_strips
from planner_client.tamp.ground import StripsTask, ground_task, validate_plan
from planner_client.tamp.pddl import (
    Domain,
    PDDLError,
    Problem,
    load_domain,
    load_problem,
    parse_domain,
    parse_problem,
)
from planner_client.tamp.stream import Stream, StreamInfo, StreamInstance, stream

__all__ = [
    "BACKENDS",
    "AdaptiveConfig",
    "Domain",
    "PDDLError",
    "Problem",
    "Solution",
    "Stats",
    "Stream",
    "StreamInfo",
    "StreamInstance",
    "StripsTask",
    "TampProblem",
    "ground_task",
    "load_domain",
    "load_problem",
    "parse_domain",
    "parse_problem",
    "solve",
    "solve_strips",
    "stream",
    "validate_plan",
    "value_key",
]
