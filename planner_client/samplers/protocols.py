"""Named sampling protocols: how many candidates are drawn, how, and how one is chosen.

Each protocol is defined once here; the CLI only selects one (``--protocol``) and overrides
single fields. The config classes' defaults are the headline protocol, the configuration
behind the README's figures, so ``BidirectionalProtocol()`` and ``dimsam eval bidirectional``
with no options run the same thing.
"""

from __future__ import annotations

from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field

# Door predicates whose goal is to open the door (DOOR_RULES "> threshold"); the service's
# classifiers carry the same names.
OPENING_GOALS = frozenset({"fully_open", "half_open"})


class _Config(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    sampler: Literal["ddpm", "ddim"] = "ddim"
    steps: int | None = Field(50, ge=1, description="denoising steps; None: the model's own")
    candidates: int = Field(32, ge=1, description="samples drawn per decision")
    # read every observation a second time through the scene's mirror plane (the service's
    # mirror protocol): half the candidates come from the reflected reading, and both
    # readings predict every candidate's outcome. Needs a checkpoint that declares the plane.
    mirror: bool = True
    # clouds per observation: 2 adds a second viewpoint, which also locates the door frame,
    # joins the outcome prediction and widens the start test (1 = the paper's protocol)
    views: Literal[1, 2] = 1
    # among candidates whose q_1 clears the observed cloud, prefer those whose q_1 also keeps
    # off the complete surface the decoder reconstructs from z_1
    surface_check: bool = False
    retries: int = Field(0, ge=0, description="closed loop: re-observe and re-plan up to N")
    # candidates returned in order of preference, what an arm falls back on when it cannot
    # plan the first
    fallbacks: int = Field(8, ge=1)


class BidirectionalProtocol(_Config):
    """Table I's decision: reach the state a target observation shows."""

    candidates: int = Field(32, ge=1)
    # outcome: the clear candidate the push-outcome model expects to end nearest the angle
    # read from the target cloud; clearance: the first clear one; medoid of the candidates'
    # q; auto: outcome when the service has an outcome model, else clearance
    select: Literal["auto", "outcome", "clearance", "medoid"] = "auto"
    # guide the waypoints towards pushes the outcome model expects to end at the target
    # angle (0 = off)
    outcome_scale: float = Field(0.0, ge=0.0)
    surface_check: bool = True
    retries: int = Field(3, ge=0)
    # closed loop: "at target" when the angle read from a new observation is this close
    at_target_tol: float = Field(0.06, gt=0.0)


class GuidedProtocol(_Config):
    """Table II's decision: reach a door predicate (a learned classifier on z_T)."""

    candidates: int = Field(8, ge=1)
    # outcome: the clear candidate with the best log-probability of the goal under the
    # push-outcome model; classifier: the best clean-classifier probability of its sampled
    # z_T; auto: outcome when the service has an outcome model, else classifier
    select: Literal["auto", "outcome", "classifier"] = "auto"
    scale: float = Field(30.0, ge=0.0, description="classifier-guidance scale on z_T")
    # the push-outcome model also guides the waypoints of opening goals: on tuning seeds it
    # raised the opening goals 1-3 points and cost the closing ones about a point, so
    # closing goals are left without it (docs/decisions)
    opening_outcome_scale: float = Field(10.0, ge=0.0)
    closing_outcome_scale: float = Field(0.0, ge=0.0)
    # an opening start sits in the narrow gap between door and body, near the decoded
    # surface: the surface check cost the opening goals 5 points (docs/decisions)
    surface_check: bool = False
    retries: int = Field(2, ge=0)

    def outcome_scale(self, goal: str) -> float:
        """The outcome-guidance scale for `goal`."""
        return self.opening_outcome_scale if goal in OPENING_GOALS else self.closing_outcome_scale


class Protocol(BaseModel):
    """A named pair of decisions: how Table I and Table II (and the planner's streams) draw
    and choose pushes."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str
    summary: str
    bidirectional: BidirectionalProtocol = BidirectionalProtocol()
    guided: GuidedProtocol = GuidedProtocol()


HEADLINE = Protocol(
    name="headline",
    summary="best of 32 (Table I) / 8 (Table II) DDIM-50 candidates, mirror reading, start "
    "test, ranked by the push-outcome model; closed loops of 3 / 2 re-plans",
)

PAPER = Protocol(
    name="paper",
    summary="the paper's protocol: one DDPM sample (the model's 250 steps) per episode, one "
    "view, open loop",
    bidirectional=BidirectionalProtocol(
        sampler="ddpm", steps=None, candidates=1, mirror=False, retries=0
    ),
    guided=GuidedProtocol(
        sampler="ddpm", steps=None, candidates=1, mirror=False, retries=0, opening_outcome_scale=0
    ),
)

TWO_VIEW = Protocol(
    name="two-view",
    summary="the headline protocol with a second viewpoint of every observation (beyond the "
    "paper's protocol)",
    bidirectional=BidirectionalProtocol(views=2),
    guided=GuidedProtocol(views=2),
)

PROTOCOLS: dict[str, Protocol] = {p.name: p for p in (HEADLINE, PAPER, TWO_VIEW)}


def get_protocol(name: str) -> Protocol:
    """The protocol called `name`; ValueError naming the known ones otherwise."""
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise ValueError(f"unknown protocol {name!r}; expected one of {list(PROTOCOLS)}") from None


# DDIM's steps when a sampler is chosen without steps (DDPM runs the model's own)
DDIM_STEPS = 50
DecisionT = TypeVar("DecisionT", BidirectionalProtocol, GuidedProtocol)


def overridden(cfg: DecisionT, **given: Any) -> DecisionT:
    """`cfg` with each given (not None) field replaced, validated (ValueError naming the
    field). A sampler given without steps takes its own default: DDIM_STEPS for DDIM, the
    model's own for DDPM."""
    update = {k: v for k, v in given.items() if v is not None}
    if "sampler" in update and "steps" not in update:
        update["steps"] = DDIM_STEPS if update["sampler"] == "ddim" else None
    return type(cfg).model_validate({**cfg.model_dump(), **update})
