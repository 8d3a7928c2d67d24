"""The named protocols: defined once, the config defaults are the headline, overrides."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from planner_client.samplers import (
    HEADLINE,
    PAPER,
    PROTOCOLS,
    TWO_VIEW,
    BidirectionalProtocol,
    GuidedProtocol,
    get_protocol,
    overridden,
)


def test_the_config_defaults_are_the_headline_protocol() -> None:
    assert BidirectionalProtocol() == HEADLINE.bidirectional
    assert GuidedProtocol() == HEADLINE.guided
    b, g = HEADLINE.bidirectional, HEADLINE.guided
    assert (b.sampler, b.steps, b.candidates, b.retries, b.surface_check) == (
        "ddim",
        50,
        32,
        3,
        True,
    )
    assert (g.sampler, g.steps, g.candidates, g.retries, g.surface_check) == (
        "ddim",
        50,
        8,
        2,
        False,
    )
    assert b.mirror and g.mirror and g.scale == 30.0


def test_the_papers_protocol_is_one_ddpm_sample_open_loop() -> None:
    for d in (PAPER.bidirectional, PAPER.guided):
        assert (d.sampler, d.steps, d.candidates, d.retries, d.mirror, d.views) == (
            "ddpm",
            None,
            1,
            0,
            False,
            1,
        )
    assert PAPER.guided.outcome_scale("fully_open") == 0.0


def test_two_view_is_the_headline_with_a_second_view() -> None:
    for a, b in (
        (TWO_VIEW.bidirectional, HEADLINE.bidirectional),
        (TWO_VIEW.guided, HEADLINE.guided),
    ):
        assert a.views == 2 and a.model_copy(update={"views": 1}) == b
    assert set(PROTOCOLS) == {"headline", "paper", "two-view"}
    assert get_protocol("two-view") is TWO_VIEW
    with pytest.raises(ValueError, match="headline"):
        get_protocol("fast")


def test_only_opening_goals_are_guided_by_the_outcome_model() -> None:
    g = HEADLINE.guided
    assert g.outcome_scale("fully_open") == g.outcome_scale("half_open") == 10.0
    assert g.outcome_scale("fully_closed") == g.outcome_scale("half_closed") == 0.0


def test_overrides_change_one_field_and_are_validated() -> None:
    b = HEADLINE.bidirectional
    assert overridden(b, candidates=4) == b.model_copy(update={"candidates": 4})
    assert overridden(b, candidates=None) == b  # unset options leave the protocol alone
    assert overridden(b, sampler="ddpm").steps is None  # DDPM runs the model's own steps
    assert overridden(PAPER.guided, sampler="ddim").steps == 50
    assert overridden(b, sampler="ddpm", steps=20).steps == 20
    with pytest.raises(ValidationError, match="views"):
        overridden(b, views=3)
    with pytest.raises(ValidationError, match="select"):
        overridden(HEADLINE.guided, select="medoid")
    with pytest.raises(ValidationError):
        BidirectionalProtocol(candidates=0)
