"""The Zenoh error encoding's retry-after hint, and seeding requests before a retry."""

from __future__ import annotations

import random

import numpy as np

from shared_schemas import ClassifyRequest, DiffPushForwardRequest, keys
from shared_schemas.client import seeded


def test_retry_after_hint_round_trips_through_the_error_encoding() -> None:
    assert keys.error_encoding(None) == "application/json"
    assert keys.error_encoding(0.35) == "application/json;retry_after_ms=350"
    assert keys.retry_after_from_encoding(keys.error_encoding(0.35)) == 0.35
    assert keys.retry_after_from_encoding(keys.error_encoding(0.0)) == 0.0
    for junk in ("application/json", "application/json;utf-8", "text/plain;retry_after_ms=x",
                 "application/json;retry_after_ms=-5"):  # fmt: skip
        assert keys.retry_after_from_encoding(junk) is None, junk


def test_seeded_fills_an_empty_seed_once_and_keeps_a_given_one() -> None:
    z = np.zeros(8, np.float32)
    bare = DiffPushForwardRequest(z1=z)
    a = seeded(bare, random.Random(0))
    b = seeded(bare, random.Random(0))
    assert a.seed is not None and a.seed == b.seed and bare.seed is None
    assert seeded(a, random.Random(1)).seed == a.seed  # already seeded: left alone
    given = DiffPushForwardRequest(z1=z, seed=7)
    assert seeded(given) is given
    unseedable = ClassifyRequest(latents=z)
    assert seeded(unseedable) is unseedable
