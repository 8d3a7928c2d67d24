"""The paper-table harnesses run end to end (PyBullet + a small untrained bundle)."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

pytest.importorskip("pybullet")

import numpy as np  # noqa: E402

from experiments import (  # noqa: E402
    bench,
    common,
    table1_bidirectional,
    table2_guided,
)
from experiments.common import (  # noqa: E402
    Branch,
    SamplingSpec,
    decoded_surfaces,
    pick_clear_start,
)
from services.models.bundle import ModelBundle  # noqa: E402
from services.models.classifiers import DOOR_RULES  # noqa: E402
from shared_schemas import ModelDims  # noqa: E402
from sim.perception.clearance import cloud_clearance, start_clearance_m  # noqa: E402


@pytest.fixture(scope="module")
def bundle() -> ModelBundle:
    torch.set_num_threads(1)
    return ModelBundle.random_init(ModelDims(d_z=16, n_points=256), seed=0)


@pytest.mark.slow
def test_table1_runs(bundle: ModelBundle, tmp_path) -> None:
    res = table1_bidirectional.run(
        bundle, episodes=2, seed=0, steps=3, candidates=2, plots=tmp_path, n_plots=1
    )
    assert set(res["results"]) == {"diffusion", "regression", "ebm"}
    assert all(v["mean_error"] >= 0 for v in res["results"].values())
    assert list(tmp_path.glob("*.png"))
    assert "Table I" in table1_bidirectional.format_table(res)
    # the default DiffPush predicts a door frame; the harness scores it against the simulator
    assert res["door_frame_error"]["origin_m"] >= 0
    assert res["surface_check"] is True  # Table I's picks also keep off the decoded surface


@pytest.mark.slow
def test_table2_runs(bundle: ModelBundle) -> None:
    res = table2_guided.run(
        bundle, "fully_closed", episodes=2, seed=0, steps=3, sampler="ddim", retries=2
    )
    assert 0.0 <= res["success_rate"] <= 1.0 and len(res["per_episode"]) == 2
    c = res["closed_loop"]
    assert c["retries"] == 2 and 1.0 <= c["mean_attempts"] <= 3.0
    # an episode the classifier never accepted used every retry
    assert c["stopped_by_classifier"] == 1.0 or c["mean_attempts"] > 1.0
    assert "closed loop" in table2_guided.format_table([res])
    assert "scripted expert" in table2_guided.format_table([res])
    # closing goals are reachable from every start
    assert res["n_infeasible_starts"] == 0 and res["success_rate_feasible"] == res["success_rate"]
    assert res["surface_check"] is False  # Table II's opening starts sit near that surface


@pytest.mark.slow
def test_table1_closed_loop(bundle: ModelBundle) -> None:
    res = table1_bidirectional.run(
        bundle, episodes=3, seed=0, steps=3, sampler="ddim", methods=("diffusion",), retries=2
    )
    c = res["results"]["diffusion"]["closed_loop"]
    assert c["retries"] == 2 and 1.0 <= c["mean_attempts"] <= 3.0
    assert c["stopped_by_test"] == 1.0 or c["mean_attempts"] > 1.0
    assert "closed loop" in table1_bidirectional.format_table(res)
    with pytest.raises(ValueError, match="select"):
        table1_bidirectional.run(bundle, episodes=1, candidates=2, select="best")


def _enclosed_retries(monkeypatch, module) -> None:
    """Make every retry's execution report an unreachable start (the first attempt's is
    what the simulator says)."""
    real = common.execute

    def fake(ep, q, theta=None, executor="tool", cloud=None):
        r = real(ep, q, theta, executor, cloud)
        if theta is not None:
            r["start_reachable"] = False
        return r

    monkeypatch.setattr(common, "execute", fake)


def test_table1_second_view(bundle: ModelBundle) -> None:
    kw = dict(episodes=2, seed=3, steps=2, sampler="ddim", candidates=2, retries=1)
    one = table1_bidirectional.run(bundle, methods=("diffusion",), **kw)
    two = table1_bidirectional.run(bundle, methods=("diffusion",), **kw, views=2)
    assert one["views"] == 1 and two["views"] == 2
    assert two["results"]["diffusion"]["closed_loop"]["retries"] == 1
    # the targets are read from both clouds: another reading of the same episodes
    assert one["target_reading_error"] != two["target_reading_error"]
    # second-view latents move where the samples are placed and how they are scored
    n, d = 2, bundle.dims.d_z
    z1, zT, extra = torch.randn(n, d), torch.randn(n, d), torch.randn(n, 2, d)
    spec = SamplingSpec("ddim", 2, candidates=2, select="outcome")
    g = [torch.Generator().manual_seed(i) for i in range(n * 2)]
    _, qa = table1_bidirectional._bidirectional(bundle, z1.repeat(2, 1), zT.repeat(2, 1), g, spec)
    g = [torch.Generator().manual_seed(i) for i in range(n * 2)]
    _, qb = table1_bidirectional._bidirectional(
        bundle, z1.repeat(2, 1), zT.repeat(2, 1), g, spec, extra=extra.repeat(2, 1, 1)
    )
    assert not torch.allclose(qa, qb)
    qs, aT = qa.view(n, 2, *qa.shape[1:]), torch.zeros(n)
    s1 = table1_bidirectional._outcome_score(bundle, [Branch(z1, zT)], aT, qs)
    s2 = table1_bidirectional._outcome_score(bundle, [Branch(z1, zT, extra)], aT, qs)
    assert s1.shape == s2.shape == (n, 2) and not np.allclose(s1, s2)
    # the initial state's second view also predicts the outcomes
    s3 = table1_bidirectional._outcome_score(bundle, [Branch(z1, zT, extra, extra[:, :1])], aT, qs)
    assert not np.allclose(s2, s3)
    with pytest.raises(ValueError, match="views"):
        table1_bidirectional.run(bundle, episodes=1, views=3)


def test_table2_second_view(bundle: ModelBundle) -> None:
    kw = dict(episodes=2, seed=3, steps=2, sampler="ddim", candidates=2, retries=1)
    one = table2_guided.run(bundle, "fully_open", **kw)
    two = table2_guided.run(bundle, "fully_open", **kw, views=2)
    assert one["views"] == 1 and two["views"] == 2 and two["closed_loop"]["retries"] == 1
    assert [r["theta1"] for r in one["per_episode"]] == [r["theta1"] for r in two["per_episode"]]
    # the same generators; the second view's latents move where the samples are placed
    z1, zb = torch.randn(2, bundle.dims.d_z), torch.randn(2, bundle.dims.d_z)
    spec = SamplingSpec("ddim", 2, candidates=2, select="classifier")
    rest = (_far_cloud(2), 0, 0, 1.0, spec)
    q1 = table2_guided._guided_samples(bundle, "fully_open", [Branch(z1)], *rest).qs
    q2 = table2_guided._guided_samples(bundle, "fully_open", [Branch(z1, extra=zb)], *rest).qs
    assert q1.shape == q2.shape and not torch.allclose(q1, q2)
    with pytest.raises(ValueError, match="views"):
        table2_guided.run(bundle, "fully_open", episodes=1, views=3)


def test_mirror_splits_candidates_and_pools_both_readings(monkeypatch) -> None:
    """--mirror: half the candidates from the reflected branch, every candidate scored by
    both branches' predictions pooled (a closed loop re-plans the same way)."""
    from experiments.common import candidate_split, mirror_branch, pool_outcomes

    assert candidate_split(8, 2) == [4, 4] and candidate_split(3, 2) == [2, 1]
    assert candidate_split(1, 2) == [1, 0] and candidate_split(5, 1) == [5]
    b = ModelBundle.random_init(ModelDims(d_z=16, n_points=256), seed=0)
    with pytest.raises(ValueError, match="mirror_plane_x"):
        mirror_branch(b, np.zeros((1, 8, 3), np.float32))
    b.encoder.cfg = replace(b.encoder.cfg, mirror_plane_x=0.0)
    kw = dict(episodes=2, seed=1, steps=2, sampler="ddim", methods=("diffusion",), retries=1)
    res = table1_bidirectional.run(b, candidates=2, mirror=True, **kw)
    assert res["mirror"] and res["results"]["diffusion"]["closed_loop"]["retries"] == 1
    # pooling: the equal mixture of the branches' Gaussians
    mu, sd = pool_outcomes(
        b, [(torch.tensor([0.0]), torch.tensor([0.1])), (torch.tensor([0.4]), torch.tensor([0.1]))]
    )
    assert torch.allclose(mu, torch.tensor([0.2])) and torch.allclose(
        sd, torch.tensor([(0.01 + 0.04) ** 0.5])
    )
    # both branches score every candidate: a reflected world q is what the reflected one reads
    seen: list[torch.Tensor] = []
    real = b.predict_outcome
    monkeypatch.setattr(b, "predict_outcome", lambda z, q, *a: seen.append(q) or real(z, q, *a))
    cloud = np.random.default_rng(0).normal(size=(2, 256, 3)).astype(np.float32)
    z = b.encode(torch.from_numpy(cloud))
    branches = [Branch(z, z), mirror_branch(b, cloud, cloud)]
    qs = torch.randn(2, 3, b.dims.horizon, 3)
    table1_bidirectional.outcome_prediction(b, branches, qs)
    assert torch.equal(seen[0], qs.flatten(0, 1))
    assert torch.allclose(seen[1][..., 0], -qs.flatten(0, 1)[..., 0])


def test_table2_closed_loop_counts_unreachable_retries(bundle: ModelBundle, monkeypatch) -> None:
    _enclosed_retries(monkeypatch, table2_guided)
    real = bundle.classify

    def never(z, names):  # the goal check never passes, so every episode is retried
        return {k: torch.zeros_like(v) for k, v in real(z, names).items()}

    monkeypatch.setattr(bundle, "classify", never)
    res = table2_guided.run(
        bundle, "fully_open", episodes=2, seed=0, steps=2, sampler="ddim", retries=1
    )
    c = res["closed_loop"]
    retried = round((c["mean_attempts"] - 1) * 2)
    assert retried == 2 and c["unreachable_start_episodes"] == 2
    # the strict rate never credits an episode that leaned on an enclosed start
    assert c["success_rate_reachable_starts"] == 0.0
    assert "reachable starts only" in table2_guided.format_table([res])
    # the open loop's strict rate never exceeds the plain one
    assert res["success_rate_reachable_starts"] <= res["success_rate"]


def test_table1_closed_loop_counts_unreachable_retries(bundle: ModelBundle, monkeypatch) -> None:
    _enclosed_retries(monkeypatch, table1_bidirectional)
    res = table1_bidirectional.run(
        bundle,
        episodes=2,
        seed=0,
        steps=2,
        sampler="ddim",
        methods=("diffusion",),
        retries=1,
        at_target_tol=0.0,  # never at target: both episodes are retried
    )
    c = res["results"]["diffusion"]["closed_loop"]
    assert c["mean_attempts"] == 2.0 and c["unreachable_start_episodes"] == 2
    # strict: both retries were unreachable, so each episode keeps its first attempt's result
    first = res["per_episode"]["diffusion"]
    want = np.mean(
        [r["error"] if r["start_reachable"] else abs(r["theta1"] - r["thetaT"]) for r in first]
    )
    assert c["mean_error_reachable_starts"] == pytest.approx(want)
    d = res["results"]["diffusion"]
    assert d["mean_error_reachable_starts"] == pytest.approx(want)


def test_table1_strict_error_leaves_unreachable_pushes_unexecuted(bundle, monkeypatch) -> None:
    real = common.execute

    def never(ep, q, theta=None, executor="tool", cloud=None):
        return {**real(ep, q, theta, executor, cloud), "start_reachable": False}

    monkeypatch.setattr(common, "execute", never)
    res = table1_bidirectional.run(
        bundle, episodes=2, seed=1, steps=2, sampler="ddim", methods=("diffusion",), retries=1,
        at_target_tol=0.0,
    )  # fmt: skip
    still = np.mean([abs(r["theta1"] - r["thetaT"]) for r in res["per_episode"]["diffusion"]])
    d = res["results"]["diffusion"]
    assert d["unreachable_start_rate"] == 1.0
    assert d["mean_error_reachable_starts"] == pytest.approx(still)
    assert d["closed_loop"]["mean_error_reachable_starts"] == pytest.approx(still)
    assert "with an unreachable start" in table1_bidirectional.format_table(res)


def test_door_points_count_the_cloud_on_the_door_panel() -> None:
    from experiments.common import door_points, load_assets, make_episodes
    from sim.push.scripted import door_extent, door_faces
    from sim.world import get_world

    ep = make_episodes(load_assets(None), 1, seed=0)[0]
    world = get_world()
    la = world.activate(ep.asset, ep.pose, ep.theta1)
    length, h0, h1 = door_extent(la)
    origin, basis = world.door_basis(la)
    r = np.linspace(0.05, length - 0.01, 20)
    on = origin + r[:, None] * basis[:, 0] + (0.5 * (h0 + h1)) * basis[:, 2]
    assert door_points(ep, on, ep.theta1) == 20
    # on the door's outer face too, however thick the door (the camera mostly sees that face)
    outer = door_faces(la)[1]
    assert outer > 0.03
    assert door_points(ep, on + outer * basis[:, 1], ep.theta1) == 20
    # the same points 10 cm off the panel's plane, or with the door elsewhere, are not on it
    assert door_points(ep, on + 0.1 * basis[:, 1], ep.theta1) == 0
    assert door_points(ep, on, ep.theta1 + 0.5 if ep.theta1 < 1.0 else ep.theta1 - 0.5) < 5


def test_table1_reports_door_visibility(bundle: ModelBundle) -> None:
    kw = dict(episodes=3, seed=0, steps=2, sampler="ddim", methods=("diffusion",))
    res = table1_bidirectional.run(bundle, **kw)
    dv = res["door_visibility"]
    assert 0 <= dv["initial_clouds_without_door"] <= 3 and dv["min_door_points"] > 0
    split = dv["mean_error_by_initial_view"]["diffusion"]
    errs = [r["error"] for r in res["per_episode"]["diffusion"]]
    seen = [
        r["initial_door_points"] >= dv["min_door_points"] for r in res["per_episode"]["diffusion"]
    ]
    if any(seen):
        shown = [e for e, s in zip(errs, seen, strict=True) if s]
        assert split["door_in_view"] == pytest.approx(np.mean(shown))
    assert "door" in table1_bidirectional.format_table(res)
    assert res["scripted_expert"]["mean_error"] >= 0
    assert "scripted expert" in table1_bidirectional.format_table(res)


def test_scripted_expert_reference() -> None:
    """The data's demonstrator, given the true state, lands Table I's pushes near their
    targets and closes every door; it refuses to open a closed handle-less door."""
    from experiments.common import load_assets, make_episodes, scripted_expert
    from sim.push.scripted import handle_extent
    from sim.world import get_world

    eps = make_episodes(load_assets(None), 6, seed=0)
    errs = [abs(scripted_expert(e, e.thetaT, 0, 8)["final_angle"] - e.thetaT) for e in eps]
    assert np.median(errs) < 0.05, errs
    res = table1_bidirectional._scripted_expert(eps, 0, 8)
    assert res["mean_error"] == pytest.approx(np.mean(errs)) and res["refused"] == 0
    closing = table2_guided._scripted_expert("fully_closed", eps, 0, 8)
    assert closing["success_rate"] == 1.0 and closing["refused"] == 0
    plain = next(e for e in eps if handle_extent(get_world().load(e.asset)) is None)
    shut = replace(plain, theta1=0.0)
    assert scripted_expert(shut, 1.4, 0, 8) is None
    opening = table2_guided._scripted_expert("fully_open", [shut], 0, 8)
    assert opening == {"success_rate": 0.0, "success_rate_reachable_starts": 0.0, "refused": 1}


def test_pick_clear_start() -> None:
    cloud = np.random.default_rng(0).uniform(-0.1, 0.1, (200, 3)) * [1, 1, 0]  # a flat patch
    q = torch.zeros(3, 4, 3)
    q[0, 0] = torch.tensor([0.0, 0.0, 0.005])  # pre-contact waypoint inside the observed surface
    q[1, 0] = torch.tensor([0.0, 0.0, 0.05])
    q[2, 0] = torch.tensor([0.0, 0.0, 0.08])
    d = cloud_clearance(q[:, 0], cloud)
    assert d[0] < start_clearance_m() < d[1] < d[2]
    assert pick_clear_start(q, cloud) == 1  # first clear candidate in seed order
    assert pick_clear_start(q, cloud, np.array([0.9, 0.1, 0.5])) == 2  # best clear score
    q[1, 0, 2], q[2, 0, 2] = 0.002, 0.012  # none clear: the one with the most clearance
    assert pick_clear_start(q, cloud) == 2


def test_open_goal_feasibility() -> None:
    rows = [
        {"theta1": 0.04, "trivial": False, "edge_gap": 0.02},  # narrower than the tool
        {"theta1": 0.06, "trivial": False, "edge_gap": 0.03},  # a 2.4 cm tool fits
        {"theta1": 0.5, "trivial": False, "edge_gap": 0.24},
        {"theta1": 1.5, "trivial": True, "edge_gap": 0.5},
        {"theta1": 0.0, "trivial": False, "handle": True, "edge_gap": 0.0},  # by the handle
    ]
    assert table2_guided._feasible("fully_open", rows).tolist() == [False, True, True, True, True]
    assert table2_guided._feasible("fully_closed", rows).all()


def test_bench_latency(bundle: ModelBundle) -> None:
    r = bench.latency(bundle, "ddim", 3, 2, repeats=1)
    assert r["samples_per_s"] > 0 and r["batch"] == 2
    o = bench.outcome_latency(bundle, 8, repeats=1)
    assert o is not None and o["batch"] == 8 and o["latency_ms"] > 0


def test_bench_diversity_reports_diffusion_and_the_ebm(bundle: ModelBundle) -> None:
    r = bench.diversity(bundle, None, k=3, n_cond=1)
    assert r["regression"] == 0.0 and r["k"] == 3 and r["conditions"] == 1
    # seeded random searches and samples differ from each other
    assert r["mean_pairwise_rms_waypoint_distance_m"] > 0 and r["ebm"] > 0


@pytest.mark.slow
def test_bench_executed_quality(bundle: ModelBundle) -> None:
    r = bench.executed_quality(bundle, "ddim", 3, episodes=2)
    assert r["episodes"] == 2 and r["mean_angle_error_rad"] >= 0 and r["steps"] == 3


def _far_cloud(n: int) -> np.ndarray:
    return np.full((n, 64, 3), 50.0, np.float32)  # every candidate's q_1 is clear of it


def test_table1_outcome_selection_picks_the_predicted_nearest(bundle, monkeypatch) -> None:
    n, k = 2, 4
    z1, zT = torch.randn(n, bundle.dims.d_z), torch.randn(n, bundle.dims.d_z)
    aT = torch.tensor([0.4, 1.1])
    # predicted outcomes: candidate j of row i ends at aT_i + offsets[j]
    offsets = torch.tensor([0.3, -0.05, 0.2, -0.4])

    def fake(z, q, zT=None, initial_views=None):
        assert zT is not None and zT.shape == z.shape  # scored in the frame of both states
        assert initial_views is None  # one view
        return aT.repeat_interleave(k) + offsets.repeat(n), torch.full((n * k,), 0.05)

    monkeypatch.setattr(bundle, "predict_outcome", fake)

    def g():  # generators are consumed by sampling: a fresh, identical set per call
        return [torch.Generator().manual_seed(i) for i in range(n * k)]

    spec = SamplingSpec("ddim", 2, candidates=k)
    _, qs_all = table1_bidirectional._bidirectional(
        bundle, z1.repeat_interleave(k, 0), zT.repeat_interleave(k, 0), g(), spec
    )
    qs_all = qs_all.view(n, k, *qs_all.shape[1:])
    for select, j in (("outcome", 1), ("clearance", 0)):
        _, q, planes, _ = table1_bidirectional._candidates(
            bundle, [Branch(z1, zT)], aT, _far_cloud(n), g(), replace(spec, select=select)
        )
        assert torch.equal(q, qs_all[:, j]) and planes == [None, None], select


def test_decoded_surfaces_are_the_decoders_reproducible_reconstruction(bundle) -> None:
    z = torch.randn(3, bundle.dims.d_z, generator=torch.Generator().manual_seed(0))
    a, b = decoded_surfaces(bundle, z), decoded_surfaces(bundle, z)
    assert a.shape == (3, common.SURFACE_POINTS, 3) and a.dtype == np.float64
    np.testing.assert_array_equal(a, b)
    g = [torch.Generator().manual_seed(common.SURFACE_SEED + i) for i in range(3)]
    np.testing.assert_allclose(a, bundle.decode(z, common.SURFACE_POINTS, g).numpy(), atol=1e-6)


@pytest.mark.parametrize("table", ["bidirectional", "guided"])
def test_the_pick_keeps_off_the_decoded_surface(bundle, monkeypatch, table: str) -> None:
    """Both tables' picks avoid a start inside the decoded surface of z_1 (surface_check),
    and ignore that surface without it."""
    n, k = 2, 3
    z1, zT = torch.randn(n, bundle.dims.d_z), torch.randn(n, bundle.dims.d_z)
    seen: dict[str, torch.Tensor] = {}
    real = bundle.sample_trajectories

    def keep(*a, **kw):  # the candidates sampled, to put the surface on one of them
        zs, qs = real(*a, **kw)
        seen["q1"] = qs[:, 0].view(n, k, 3)
        return zs, qs

    monkeypatch.setattr(bundle, "sample_trajectories", keep)
    # the best-scored candidate is 1, then 2, then 0
    score = torch.tensor([0.2, 0.9, 0.5]).repeat(n)
    mu = torch.distributions.Normal(0.0, 1.0).icdf(score) * 0.1 + DOOR_RULES["fully_open"][1]
    aT = torch.full((n,), 1.0)
    if table == "bidirectional":
        mu = aT[0] - (1.0 - score)  # expected error 1 - score
    monkeypatch.setattr(bundle, "predict_outcome", lambda z, q, *v: (mu, torch.full_like(mu, 0.1)))
    # the decoded surface: points right on candidate 1's q_1
    monkeypatch.setattr(
        common,
        "decoded_surfaces",
        lambda b, z: seen["q1"][:, 1:2].repeat(1, 8, 1).double().numpy(),
    )
    for check, want in ((True, [2, 2]), (False, [1, 1])):
        spec = SamplingSpec("ddim", 2, candidates=k, select="outcome", surface_check=check)
        g = [torch.Generator().manual_seed(i) for i in range(n * k)]
        if table == "bidirectional":
            q = table1_bidirectional._candidates(
                bundle, [Branch(z1, zT)], aT, _far_cloud(n), g, spec
            ).q
            pick = [int((seen["q1"][i] == q[i, 0]).all(-1).nonzero()[0]) for i in range(n)]
        else:
            pick = table2_guided._guided_samples(
                bundle, "fully_open", [Branch(z1)], _far_cloud(n), 0, 0, 1.0, spec
            ).pick.tolist()
        assert pick == want, (check, pick)


def test_table2_outcome_selection_picks_the_most_likely_success(bundle, monkeypatch) -> None:
    n, k = 2, 3
    z1 = torch.randn(n, bundle.dims.d_z)
    probs = torch.tensor([0.2, 0.9, 0.5, 0.7, 0.1, 0.8])
    # predicted outcomes whose P(fully_open) are `probs`
    std = 0.1
    mu = torch.distributions.Normal(0.0, 1.0).icdf(probs) * std + DOOR_RULES["fully_open"][1]
    monkeypatch.setattr(
        bundle, "predict_outcome", lambda z, q, *views: (mu, torch.full_like(mu, std))
    )
    spec = SamplingSpec("ddim", 2, candidates=k, select="outcome")
    draw = table2_guided._guided_samples(
        bundle, "fully_open", [Branch(z1)], _far_cloud(n), 0, 0, 1.0, spec
    )
    assert draw.pick.tolist() == [1, 2] and torch.allclose(draw.p, probs.view(n, k), atol=1e-5)
    # confident candidates whose P rounds to 1.0 are still ranked by their margin
    margins = torch.tensor([6.0, 9.0, 7.0, 8.0, 6.5, 8.5])
    mu = DOOR_RULES["fully_open"][1] + margins * std
    draw = table2_guided._guided_samples(
        bundle, "fully_open", [Branch(z1)], _far_cloud(n), 0, 0, 1.0, spec
    )
    assert (draw.p == 1.0).all() and draw.pick.tolist() == [1, 2]
    with pytest.raises(ValueError, match="select"):
        table2_guided.run(bundle, "fully_open", episodes=1, select="vote")


def test_table1_reads_targets_with_the_angle_estimator(bundle: ModelBundle, monkeypatch) -> None:
    """Target angles and the closed loop's at-target test come from bundle.read_angle (the
    estimator when present); the result reports the reader and its error on the targets."""
    from services.models.angle_estimator import DoorAngleEstimator

    kw = dict(episodes=2, seed=0, steps=2, sampler="ddim", methods=("diffusion",), retries=1)
    res = table1_bidirectional.run(bundle, **kw)
    assert res["angle_reader"] == "encoder angle head" and res["target_reading_error"] >= 0
    b = ModelBundle(bundle.dims, dict(bundle.models), metrics={})
    b.models["angle_estimator"] = DoorAngleEstimator.from_encoder(bundle.encoder)
    calls: list[int] = []
    read = b.read_angle
    monkeypatch.setattr(
        b, "read_angle", lambda x, latents=None: calls.append(len(x)) or read(x, latents)
    )
    res = table1_bidirectional.run(b, **kw)
    assert res["angle_reader"] == "angle estimator"
    assert calls[0] == 2 and len(calls) >= 2  # the targets, then each closed-loop check
    assert "angle estimator" in table1_bidirectional.format_table(res)


def test_table2_executed_by_the_panda(bundle: ModelBundle) -> None:
    """--executor arm: the Panda plans and executes every push (the sampled ones and the
    scripted pusher's); a push it cannot plan leaves the door where it was; the Panda is
    unloaded afterwards so later floating-tool pushes keep their speed."""
    from sim.push.arm import _ARMS
    from sim.world import get_world

    kw = dict(episodes=3, seed=1, steps=2, sampler="ddim", candidates=2, retries=1)
    tool = table2_guided.run(bundle, "fully_closed", **kw)
    arm = table2_guided.run(bundle, "fully_closed", **kw, executor="arm")
    assert tool["executor"] == "tool" and tool["arm_plan_failures"] is None
    assert arm["executor"] == "arm" and isinstance(arm["arm_plan_failures"], dict)
    assert [r["theta1"] for r in arm["per_episode"]] == [r["theta1"] for r in tool["per_episode"]]
    for r in arm["per_episode"]:
        assert "arm_failure" in r and "arm_orientation" in r
        if r["arm_failure"] is not None:
            assert r["final_angle"] == r["theta1"] and not r["start_reachable"]
    # the scripted pusher's waypoints are feasible: the Panda closes the two open doors
    assert [r["theta1"] > 1.0 for r in arm["per_episode"]] == [False, True, True]
    assert arm["scripted_expert"]["success_rate"] == 1.0
    assert get_world() not in _ARMS
    assert "executed by the Panda" in table2_guided.format_table([arm])
    with pytest.raises(ValueError, match="executor"):
        table2_guided.run(bundle, "fully_closed", episodes=1, executor="hand")


def test_table1_executed_by_the_panda(bundle: ModelBundle) -> None:
    """Table I's --executor arm: the scripted pusher's pushes, executed by the Panda, reach
    their targets; pushes the arm cannot plan leave the door where it was."""
    from sim.push.arm import _ARMS
    from sim.world import get_world

    kw = dict(episodes=3, seed=0, steps=2, sampler="ddim", methods=("diffusion",), retries=1)
    res = table1_bidirectional.run(bundle, **kw, executor="arm")
    assert res["executor"] == "arm"
    assert isinstance(res["results"]["diffusion"]["arm_plan_failures"], dict)
    for r in res["per_episode"]["diffusion"]:
        if r["arm_failure"] is not None:
            assert r["final_angle"] == r["theta1"] and not r["start_reachable"]
    # three pushes of 0.4-0.7 rad, each executed by the arm to within 0.05 rad
    assert res["scripted_expert"]["mean_error"] < 0.05 and res["scripted_expert"]["refused"] == 0
    assert get_world() not in _ARMS
    assert "executed by the Panda" in table1_bidirectional.format_table(res)
