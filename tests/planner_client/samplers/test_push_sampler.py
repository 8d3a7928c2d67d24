"""The choice rule on a small random bundle, through the in-process client: readings,
candidates, the start test, the ranking, seeds, the mirror and two-view protocols."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from planner_client.samplers import (
    HEADLINE,
    PAPER,
    TWO_VIEW,
    PushSampler,
    expected_error_score,
    medoid,
    overridden,
)
from planner_client.samplers.readings import Reading
from services.engine.engine import SamplerEngine
from services.inprocess import InProcessSamplerClient
from services.models.bundle import ModelBundle
from shared_schemas import ModelDims
from sim.perception.clearance import start_clearance_m

DIMS = ModelDims(d_z=16, n_points=64)


def _protocol(base=HEADLINE, **fields):
    """`base` with a short DDIM and few candidates (fast) and `fields` on both decisions
    (a bidirectional-only selection, medoid or clearance, on that decision alone)."""
    small = {"steps": 2, "candidates": 4, **fields}
    guided = {
        k: v for k, v in small.items() if not (k == "select" and v in ("medoid", "clearance"))
    }
    return base.model_copy(
        update={
            "bidirectional": overridden(base.bidirectional, **small),
            "guided": overridden(base.guided, **guided),
        }
    )


@pytest.fixture(scope="module")
def client() -> InProcessSamplerClient:
    torch.set_num_threads(1)
    b = ModelBundle.random_init(DIMS, seed=0)
    b.encoder.cfg = replace(b.encoder.cfg, mirror_plane_x=0.0)  # serve the mirror reading
    return InProcessSamplerClient(SamplerEngine({"microwave": b}))


def _clouds(n: int, views: int = 1, seed: int = 0) -> list[list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [
        [
            (rng.normal(0.0, 0.1, (DIMS.n_points, 3)) + [0.0, 0.6, 0.4]).astype(np.float32)
            for _ in range(views)
        ]
        for _ in range(n)
    ]


def test_readings_carry_each_views_latents_the_mirror_reading_and_the_angle(client) -> None:
    s = PushSampler(client, _protocol())
    (one,) = s.read(_clouds(1))
    assert one.z.shape == (1, DIMS.d_z) and one.z_mirrored.shape == (1, DIMS.d_z)
    assert one.angle is not None and one.cloud.shape == (DIMS.n_points, 3)
    assert not np.allclose(one.z, one.z_mirrored)  # another reading of the same cloud
    (two,) = s.read(_clouds(1, views=2))
    assert two.z.shape == (2, DIMS.d_z) and two.cloud.shape == (2 * DIMS.n_points, 3)
    # the paper's protocol reads no mirror
    (plain,) = PushSampler(client, PAPER).read(_clouds(1))
    assert plain.z_mirrored is None
    with pytest.raises(ValueError, match="same number"):
        s.read([_clouds(1)[0], _clouds(1, views=2)[0]])


def test_candidates_are_ranked_and_seeded(client) -> None:
    s = PushSampler(client, _protocol())
    r1 = s.read(_clouds(2))
    a = s.toward_goal(r1, "fully_closed", [11, 50])
    b = s.toward_goal(r1, "fully_closed", [11, 51])
    for c in a:
        assert c.q.shape == (4, DIMS.horizon, 3) and sorted(c.order) == [0, 1, 2, 3]
        assert c.p_goal is not None and c.score is not None and c.predicted_angle is not None
        assert c.branches == ("observed", "observed", "mirrored", "mirrored")
    # the same seed gives the same candidates whatever the batch; another seed others
    np.testing.assert_allclose(a[0].q, b[0].q, atol=1e-5)
    assert not np.allclose(a[1].q, b[1].q)
    (alone,) = s.toward_goal(r1[1:], "fully_closed", [50])
    np.testing.assert_allclose(alone.q, a[1].q, atol=1e-4)
    with pytest.raises(ValueError, match="unknown goal"):
        s.toward_goal(r1, "ajar", [0, 1])
    with pytest.raises(ValueError, match="seeds"):
        s.toward_goal(r1, "fully_closed", [0])


def test_the_start_test_puts_starts_inside_the_observed_cloud_last(client) -> None:
    s = PushSampler(client, _protocol(select="outcome"))
    (r1,) = s.read(_clouds(1))
    (c,) = s.toward_goal([r1], "fully_closed", [3])
    # observe a cloud that covers every start but the worst-ranked one: it must go first
    last = int(c.order[-1])
    covered = np.concatenate([c.q[j, :1] for j in range(len(c)) if j != last])
    cloud = np.concatenate([r1.clouds[0], covered.astype(np.float32)])
    (c2,) = s.toward_goal([Reading((cloud,), r1.z, r1.z_mirrored, r1.angle)], "fully_closed", [3])
    assert c2.best == last
    assert c2.cloud_clearance[last] >= start_clearance_m()
    assert all(c2.cloud_clearance[j] < start_clearance_m() for j in c2.order[1:])


def test_bidirectional_ranks_clear_starts_by_the_expected_error(client) -> None:
    s = PushSampler(client, _protocol(select="outcome", surface_check=False))
    r1, rT = s.read(_clouds(3)), s.read(_clouds(3, seed=1))
    for c, r in zip(s.toward_target(r1, rT, [0, 10, 20]), rT, strict=True):
        clear = c.cloud_clearance >= start_clearance_m()
        score = expected_error_score(c.predicted_angle, c.predicted_std, r.angle)
        np.testing.assert_allclose(c.score, score)
        if clear.any():
            assert clear[c.best] and score[c.best] == score[clear].max()
    # explicit target angles replace the readings'
    (c,) = s.toward_target(r1[:1], rT[:1], [0], target_angles=[1.2])
    np.testing.assert_allclose(
        c.score, expected_error_score(c.predicted_angle, c.predicted_std, 1.2)
    )


def test_the_surface_check_reads_the_decoded_surface(client) -> None:
    on = PushSampler(client, _protocol(surface_check=True))
    off = PushSampler(client, _protocol(surface_check=False))
    r1, rT = on.read(_clouds(2)), on.read(_clouds(2, seed=1))
    a, b = on.toward_target(r1, rT, [5, 6]), off.toward_target(r1, rT, [5, 6])
    assert all(c.surface_clearance is not None for c in a)
    assert all(c.surface_clearance is None for c in b)
    np.testing.assert_allclose(a[0].q, b[0].q)  # the same candidates, another test


def test_medoid_and_single_sample_rules(client) -> None:
    s = PushSampler(client, _protocol(select="medoid"))
    r1, rT = s.read(_clouds(1)), s.read(_clouds(1, seed=1))
    (c,) = s.toward_target(r1, rT, [0])
    assert c.best == medoid(c.q)
    one = PushSampler(client, _protocol(candidates=1))
    (c,) = one.toward_target(r1, rT, [0])
    assert len(c) == 1 and c.best == 0


def test_two_views_locate_the_frame_and_join_the_prediction(client) -> None:
    s1, s2 = PushSampler(client, _protocol()), PushSampler(client, _protocol(TWO_VIEW))
    obs = _clouds(1, views=2)
    (r2,) = s2.read(obs)
    (r1,) = s1.read([o[:1] for o in obs])
    (a,) = s1.toward_goal([r1], "fully_open", [0])
    (b,) = s2.toward_goal([r2], "fully_open", [0])
    # the same diffusion draws, placed in another door frame and scored from both views
    assert not np.allclose(a.q, b.q) and not np.allclose(a.predicted_angle, b.predicted_angle)
    with pytest.raises(ValueError, match="view"):
        s2.toward_goal([r1], "fully_open", [0])


def test_goal_and_target_checks(client) -> None:
    s = PushSampler(client, _protocol())
    rs = s.read(_clouds(3))
    p = client.classify(np.stack([r.z[0] for r in rs]), ["half_open"]).probabilities["half_open"]
    assert s.goal_holds(rs, "half_open") == [x > 0.5 for x in p]
    tol = HEADLINE.bidirectional.at_target_tol
    assert s.at_target(rs, [r.angle for r in rs]) == [True] * 3
    assert s.at_target(rs, [r.angle + 2 * tol for r in rs]) == [False] * 3
