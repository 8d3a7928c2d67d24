"""The in-process client: the service's engine behind the client interface, with the
service's validation, seeding and batching, and the new view / outcome-target fields."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from services.engine.engine import SamplerEngine
from services.inprocess import InProcessSamplerClient
from services.models.bundle import ModelBundle
from shared_schemas import ModelDims, Operation
from shared_schemas.client import SamplerError

DIMS = ModelDims(d_z=16, n_points=64)
RNG = np.random.default_rng(0)
Z1, ZT, ZB = (RNG.normal(size=DIMS.d_z).astype(np.float32) for _ in range(3))


@pytest.fixture(scope="module")
def client() -> InProcessSamplerClient:
    torch.set_num_threads(1)
    b = ModelBundle.random_init(DIMS, seed=0)
    b.encoder.cfg = replace(b.encoder.cfg, mirror_plane_x=0.0)
    return InProcessSamplerClient(SamplerEngine({"microwave": b}), batch_rows=8)


def test_same_answers_as_the_engine_it_wraps(client: InProcessSamplerClient) -> None:
    from shared_schemas import DiffPushBidirectionalRequest

    got = client.bidirectional(Z1, ZT, num_samples=3, seed=5, steps=2, sampler="ddim")
    req = DiffPushBidirectionalRequest(z1=Z1, zT=ZT, num_samples=3, seed=5, steps=2, sampler="ddim")
    ref = client.engine.run(Operation.DIFFPUSH_BIDIRECTIONAL, req)
    np.testing.assert_array_equal(got.q, ref.q)
    assert got.predicted_final_angle == ref.predicted_final_angle
    assert client.health().ready and client.models().dims == DIMS


def test_merged_requests_answer_as_alone(client: InProcessSamplerClient) -> None:
    fields = [
        {"z1": Z1, "guidance": [("fully_open", 2.0)], "num_samples": 3, "seed": s, "steps": 2}
        for s in (0, 10, 20, 30)
    ]  # 12 rows: two passes of at most 8 rows
    many = client.sample_many(Operation.DIFFPUSH_GUIDED, fields)
    for f, m in zip(fields, many, strict=True):
        alone = client.guided(**f)
        np.testing.assert_allclose(m.q, alone.q, atol=1e-4)
        assert m.seed == f["seed"]
    from shared_schemas import GuidedDiffPushRequest

    reqs = [
        GuidedDiffPushRequest.model_validate(
            {**f, "guidance": [{"classifier": "fully_open", "scale": 2.0}]}
        )
        for f in fields
    ]
    groups = client._groups(Operation.DIFFPUSH_GUIDED, reqs)
    assert sorted(i for g in groups for i in g) == [0, 1, 2, 3]
    assert [len(g) for g in groups] == [2, 2]  # 3 rows each, at most 8 rows per pass


def test_other_views_move_the_samples_and_their_predicted_outcomes(
    client: InProcessSamplerClient,
) -> None:
    kw = dict(num_samples=2, seed=1, steps=2, sampler="ddim")
    plain = client.bidirectional(Z1, ZT, **kw)
    framed = client.bidirectional(Z1, ZT, frame_latents=ZB[None], **kw)
    viewed = client.bidirectional(Z1, ZT, frame_latents=ZB[None], initial_views=ZB[None], **kw)
    assert not np.allclose(plain.q, framed.q)  # placed in another door frame
    np.testing.assert_array_equal(framed.q, viewed.q)  # initial views only join the prediction
    assert framed.predicted_final_angle != viewed.predicted_final_angle
    # mirrored samples need every other view's mirrored reading too
    with pytest.raises(SamplerError) as e:
        client.bidirectional(Z1, ZT, z1_mirrored=ZB, zT_mirrored=ZB, frame_latents=ZB[None], **kw)
    assert e.value.field == "frame_latents_mirrored"
    both = client.guided(
        Z1, [("fully_open", 1.0)], z1_mirrored=ZB, frame_latents=ZT, frame_latents_mirrored=ZB, **kw
    )
    assert both.branches == ["observed", "mirrored"]


def test_outcome_guidance_towards_an_angle(client: InProcessSamplerClient) -> None:
    kw = dict(num_samples=2, seed=1, steps=2, sampler="ddim")
    plain = client.bidirectional(Z1, ZT, **kw)
    guided = client.bidirectional(Z1, ZT, outcome_target=1.2, outcome_scale=50.0, **kw)
    assert not np.allclose(plain.q, guided.q)
    with pytest.raises(SamplerError) as e:
        client.bidirectional(Z1, ZT, outcome_scale=5.0, **kw)
    assert e.value.field == "outcome_target"


def test_bad_requests_name_their_field(client: InProcessSamplerClient) -> None:
    with pytest.raises(SamplerError) as e:
        client.bidirectional(Z1[:4], ZT, num_samples=1, steps=2)
    assert e.value.field == "z1" and e.value.code == "invalid_argument"
    with pytest.raises(SamplerError) as e:
        client.guided(Z1, [("ajar", 1.0)], steps=2)
    assert e.value.field == "guidance.0.classifier"
    with pytest.raises(SamplerError) as e:
        client.guided(Z1, [("fully_open", 1.0)], frame_latents=np.zeros((9, DIMS.d_z)), steps=2)
    assert e.value.field == "frame_latents"
    with pytest.raises(ValueError):
        InProcessSamplerClient(client.engine, batch_rows=0)
