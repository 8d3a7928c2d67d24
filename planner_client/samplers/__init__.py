"""The learned samplers as the planner uses them: readings of observations, the choice rule
(draw candidates, test their starts, rank them) and the named protocols.

Only numpy, shared_schemas and sim's numpy-only perception checks are imported: the sampler
service is reached through a client (in-process, HTTP or Zenoh).
"""

from planner_client.samplers.candidates import PushCandidates
from planner_client.samplers.protocols import (
    HEADLINE,
    PAPER,
    PROTOCOLS,
    TWO_VIEW,
    BidirectionalProtocol,
    GuidedProtocol,
    Protocol,
    get_protocol,
    overridden,
)
from planner_client.samplers.push_sampler import (
    SURFACE_SEED,
    PushSampler,
    expected_error_score,
    medoid,
)
from planner_client.samplers.readings import Reading

__all__ = [
    "HEADLINE",
    "PAPER",
    "PROTOCOLS",
    "SURFACE_SEED",
    "TWO_VIEW",
    "BidirectionalProtocol",
    "GuidedProtocol",
    "Protocol",
    "PushCandidates",
    "PushSampler",
    "Reading",
    "expected_error_score",
    "get_protocol",
    "medoid",
    "overridden",
]
