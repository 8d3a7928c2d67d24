"""The paper-table harnesses run end to end through the in-process sampler client (PyBullet +
a small untrained bundle), and PushSampler draws and chooses what the protocol says."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

pytest.importorskip("pybullet")

from experiments import (  # noqa: E402
    bench,
    common,
    table1_bidirectional,
    table2_guided,
)
from experiments.table1_bidirectional import Table1Config  # noqa: E402
from experiments.table2_guided import Table2Config  # noqa: E402
from planner_client.samplers import (  # noqa: E402
    HEADLINE,
    SURFACE_SEED,
    TWO_VIEW,
    PushSampler,
    Reading,
    medoid,
    overridden,
)
from services.models.bundle import ModelBundle  # noqa: E402
from services.models.classifiers import DOOR_RULES  # noqa: E402
from shared_schemas.client import SamplerError  # noqa: E402
from sim.perception.clearance import (  # noqa: E402
    SURFACE_POINTS,
    cloud_clearance,
    start_clearance_m,
)

DIFFUSION = ("diffusion",)
GOAL = "fully_open"
# the untrained outcome model's guidance of the opening goals' waypoints (the headline's)
# leaves them metres off, ~10 s of PyBullet per episode: the harness runs without it
UNGUIDED_WAYPOINTS = {"opening_outcome_scale": 0.0}
# a cloud every sampled q_1 is clear of
FAR = np.full((64, 3), 50.0, np.float32)


def _readings(n: int, d_z: int, seed: int = 0, cloud: np.ndarray = FAR) -> list[Reading]:
    """n one-view readings of random latents, each seen as `cloud`."""
    z = np.random.default_rng(seed).normal(size=(n, 1, d_z)).astype(np.float32)
    return [Reading((cloud,), z[i]) for i in range(n)]


def _views(n: int, seed: int = 0) -> list[list[np.ndarray]]:
    """n observations of two views each (random clouds around the object's place)."""
    rng = np.random.default_rng(seed)
    return [
        [(rng.normal(size=(256, 3)) * 0.2 + [0.3, 0.0, 0.3]).astype(np.float32) for _ in range(2)]
        for _ in range(n)
    ]


def _decide(sampler: PushSampler, table: str, r1: list[Reading], seeds: list[int], target=1.0):
    """One decision per reading: towards a target observation (Table I, the readings reversed,
    aimed at `target` rad) or towards GOAL (Table II)."""
    if table == "bidirectional":
        return sampler.toward_target(r1, r1[::-1], seeds, [target] * len(r1))
    return sampler.toward_goal(r1, GOAL, seeds)


def _rank_by(monkeypatch, bundle: ModelBundle, table: str, score, n: int, target=1.0) -> None:
    """The push-outcome model ranks candidate j of each of n decisions by score[j] (higher is
    better): Table I's expected error to `target` falls, Table II's P(GOAL) rises with it."""
    s = torch.as_tensor(score, dtype=torch.float32).repeat(n)
    std = 0.1
    if table == "bidirectional":
        mu = target - (1.0 - s)  # expected squared error (1 - s)^2 + std^2
    else:
        mu = DOOR_RULES[GOAL][1] + (s - 0.5) * 4 * std

    def predict(z1, q, frame_latents=None, initial_views=None):
        assert len(q) == len(mu)
        return mu.clone(), torch.full_like(mu, std)

    monkeypatch.setattr(bundle, "predict_outcome", predict)


def _place_starts(monkeypatch, bundle: ModelBundle, starts: dict[str, list[float]]) -> None:
    """Candidate j of every decision starts at q_1 = (starts["x"][j], 0, 0) (the sampler's
    draw otherwise)."""
    real = bundle.sample_trajectories

    def placed(*a, **kw):
        z, q = real(*a, **kw)
        q = q.detach().clone()
        k = len(starts["x"])
        q[:, 0] = torch.tensor([[x, 0.0, 0.0] for x in starts["x"]] * (len(q) // k))
        return z, q

    monkeypatch.setattr(bundle, "sample_trajectories", placed)


@pytest.mark.slow
def test_table1_runs(client, tiny, tmp_path) -> None:
    cfg = Table1Config(
        episodes=2, seed=0, protocol=tiny(steps=3, candidates=2), plots=tmp_path, n_plots=1
    )
    res = table1_bidirectional.run(client, cfg)
    assert set(res["results"]) == {"diffusion", "regression", "ebm"}
    assert all(v["mean_error"] >= 0 for v in res["results"].values())
    assert list(tmp_path.glob("*.png"))
    assert "Table I" in table1_bidirectional.format_table(res)
    assert res["protocol"] == "headline" and res["steps"] == 3 and res["candidates"] == 2
    assert res["surface_check"] is True  # Table I's picks also keep off the decoded surface
    assert res["results"]["diffusion"]["closed_loop"]["retries"] == 3  # the headline's


@pytest.mark.slow
def test_table2_runs(client, tiny) -> None:
    cfg = Table2Config(goal="fully_closed", episodes=2, seed=0, protocol=tiny(steps=3, retries=2))
    res = table2_guided.run(client, cfg)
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
    assert res["candidates"] == 8 and res["outcome_guidance_scale"] == 0.0  # a closing goal


@pytest.mark.slow
def test_table1_closed_loop(client, tiny) -> None:
    cfg = Table1Config(episodes=3, seed=0, protocol=tiny(steps=3, retries=2), methods=DIFFUSION)
    res = table1_bidirectional.run(client, cfg)
    c = res["results"]["diffusion"]["closed_loop"]
    assert c["retries"] == 2 and 1.0 <= c["mean_attempts"] <= 3.0
    assert c["stopped_by_test"] == 1.0 or c["mean_attempts"] > 1.0
    assert "closed loop" in table1_bidirectional.format_table(res)
    with pytest.raises(ValueError, match="select"):
        overridden(HEADLINE.bidirectional, select="best")


def _enclosed_retries(monkeypatch) -> None:
    """Make every retry's execution report an unreachable start (the first attempt's is
    what the simulator says)."""
    real = common.execute

    def fake(ep, q, theta=None, executor="tool", cloud=None):
        r = real(ep, q, theta, executor, cloud)
        if theta is not None:
            r["start_reachable"] = False
        return r

    monkeypatch.setattr(common, "execute", fake)


def _never_at_target(monkeypatch) -> None:
    """The closed loop's at-target test never passes: every episode is retried."""
    monkeypatch.setattr(PushSampler, "at_target", lambda self, readings, a: [False] * len(a))


def test_table1_second_view(client, bundle, tiny, monkeypatch) -> None:
    kw = dict(episodes=2, seed=3, methods=DIFFUSION)
    one = table1_bidirectional.run(
        client, Table1Config(protocol=tiny(candidates=2, retries=1), **kw)
    )
    two = table1_bidirectional.run(
        client, Table1Config(protocol=tiny(TWO_VIEW, candidates=2, retries=1), **kw)
    )
    assert one["views"] == 1 and two["views"] == 2 and two["protocol"] == "two-view"
    assert two["results"]["diffusion"]["closed_loop"]["retries"] == 1
    # the targets are read from both clouds: another reading of the same episodes
    assert one["target_reading_error"] != two["target_reading_error"]
    # second-view latents move where the samples are placed and how they are scored
    d = bundle.dims.d_z
    s1 = PushSampler(client, tiny(candidates=2, surface_check=False))
    s2 = PushSampler(client, tiny(TWO_VIEW, candidates=2, surface_check=False))
    obs = _views(2)
    v1, v2 = s1.read([[o[0]] for o in obs]), s2.read(obs)
    np.testing.assert_allclose(v1[0].z[0], v2[0].z[0], atol=1e-5)  # the same first views
    seen: list[tuple] = []
    real = bundle.predict_outcome

    def spy(z1, q, frames=None, views=None):
        seen.append((frames, views))
        return real(z1, q, frames, views)

    monkeypatch.setattr(bundle, "predict_outcome", spy)
    (a,) = s1.toward_target(v1[:1], v1[1:], [0], [0.5])
    (b,) = s2.toward_target(v2[:1], v2[1:], [0], [0.5])
    assert not np.allclose(a.q, b.q) and not np.allclose(a.predicted_angle, b.predicted_angle)
    # one view: the target's latent alone locates the door frame
    np.testing.assert_allclose(seen[0][0].numpy(), np.broadcast_to(v1[1].z[0], (2, d)), atol=1e-6)
    assert seen[0][1] is None
    # two: so do both observations' second views, and the initial state's second view also
    # predicts the outcomes
    want = np.stack([v2[1].z[0], v2[0].z[1], v2[1].z[1]])
    np.testing.assert_allclose(seen[1][0].numpy(), np.broadcast_to(want, (2, 3, d)), atol=1e-6)
    np.testing.assert_allclose(seen[1][1].numpy(), np.broadcast_to(v2[0].z[1:], (2, 1, d)))
    with pytest.raises(ValueError, match="views"):
        overridden(HEADLINE.bidirectional, views=3)
    with pytest.raises(ValueError, match="view"):  # one-view readings, a two-view protocol
        s2.toward_target(v1[:1], v1[1:], [0], [0.5])
    ep = common.make_episodes(common.load_assets(None), 1, seed=0)[0]
    with pytest.raises(ValueError, match="views"):
        common.observe_views(ep, ep.theta1, ep.view1, 64, views=3)


def test_table2_second_view(client, tiny) -> None:
    kw = dict(goal=GOAL, episodes=2, seed=3)
    fast = dict(candidates=2, retries=1, guided=UNGUIDED_WAYPOINTS)
    one = table2_guided.run(client, Table2Config(protocol=tiny(**fast), **kw))
    two = table2_guided.run(client, Table2Config(protocol=tiny(TWO_VIEW, **fast), **kw))
    assert one["views"] == 1 and two["views"] == 2 and two["closed_loop"]["retries"] == 1
    assert [r["theta1"] for r in one["per_episode"]] == [r["theta1"] for r in two["per_episode"]]
    # the same seeds; the second view's latents move where the samples are placed
    s1 = PushSampler(client, tiny(candidates=2))
    s2 = PushSampler(client, tiny(TWO_VIEW, candidates=2))
    obs = _views(1, seed=1)
    (a,) = s1.toward_goal(s1.read([[obs[0][0]]]), GOAL, [0])
    (b,) = s2.toward_goal(s2.read(obs), GOAL, [0])
    assert a.q.shape == b.q.shape and not np.allclose(a.q, b.q)
    with pytest.raises(ValueError, match="views"):
        overridden(HEADLINE.guided, views=3)


def test_mirror_splits_candidates_and_pools_both_readings(
    client, mirror_client, tiny, monkeypatch
) -> None:
    """The mirror reading: half the candidates from the reflected reading, every candidate
    scored by both readings' predictions pooled (a closed loop re-plans the same way)."""
    clouds = np.stack(_views(1)[0])
    # the headline asks for it, and it is used where the service declares the plane
    assert HEADLINE.bidirectional.mirror and HEADLINE.guided.mirror
    assert not PushSampler(client, HEADLINE).mirror
    with pytest.raises(SamplerError, match="mirror"):
        client.encode(clouds, mirror=True)
    assert PushSampler(mirror_client, HEADLINE).mirror
    assert not PushSampler(mirror_client, tiny(mirror=False)).mirror
    r = PushSampler(mirror_client, HEADLINE).read([[c] for c in clouds])
    assert r[0].z_mirrored is not None and not np.allclose(r[0].z, r[0].z_mirrored)
    # the last half of the candidates (rounded down) come from the reflected reading
    for k, m in ((4, 2), (3, 1), (1, 0)):
        s = PushSampler(mirror_client, tiny(candidates=k))
        (c,) = s.toward_target(r[:1], r[1:], [0], [0.5])
        assert c.branches == ("observed",) * (k - m) + ("mirrored",) * m, k
        assert c.mirror_plane_x == 0.0 and c.plane_of(k - 1) == (0.0 if m else None)
    cfg = Table1Config(
        episodes=2, seed=1, protocol=tiny(candidates=2, retries=1), methods=DIFFUSION
    )
    res = table1_bidirectional.run(mirror_client, cfg)
    assert res["mirror"] and res["results"]["diffusion"]["closed_loop"]["retries"] == 1
    # both readings predict every candidate's outcome: their equal mixture is the prediction
    seen: list[np.ndarray] = []

    def predict(z1, q, frames=None, views=None):
        seen.append(q.detach().numpy().copy())
        v = 0.0 if len(seen) % 2 else 0.4  # the observed reading's, then the reflected one's
        return torch.full((len(q),), v), torch.full((len(q),), 0.1)

    monkeypatch.setattr(mirror_client.bundle, "predict_outcome", predict)
    (c,) = PushSampler(mirror_client, tiny(candidates=4)).toward_target(r[:1], r[1:], [0], [0.5])
    np.testing.assert_allclose(c.predicted_angle, 0.2, atol=1e-6)
    np.testing.assert_allclose(c.predicted_std, (0.01 + 0.04) ** 0.5, atol=1e-6)
    # each reading reads the candidates as drawn in its own latent space: a reflected world q
    # is what the reflected reading sees
    own, other = seen
    flip = np.array([-1.0, 1.0, 1.0])  # the plane x = 0
    obs = np.array([b == "observed" for b in c.branches])
    np.testing.assert_allclose(own[obs], c.q[obs], atol=1e-6)
    np.testing.assert_allclose(own[~obs], c.q[~obs] * flip, atol=1e-6)
    np.testing.assert_allclose(other, own * flip, atol=1e-6)


def test_table2_closed_loop_counts_unreachable_retries(client, bundle, tiny, monkeypatch) -> None:
    _enclosed_retries(monkeypatch)
    real = bundle.classify

    def never(z, names=None):  # the goal check never passes, so every episode is retried
        return {k: torch.zeros_like(v) for k, v in real(z, names).items()}

    monkeypatch.setattr(bundle, "classify", never)
    p = tiny(candidates=2, retries=1, guided=UNGUIDED_WAYPOINTS)
    cfg = Table2Config(goal=GOAL, episodes=2, seed=0, protocol=p)
    res = table2_guided.run(client, cfg)
    c = res["closed_loop"]
    retried = round((c["mean_attempts"] - 1) * 2)
    assert retried == 2 and c["unreachable_start_episodes"] == 2
    assert c["stopped_by_classifier"] == 0.0
    # the strict rate never credits an episode that leaned on an enclosed start
    assert c["success_rate_reachable_starts"] == 0.0
    assert "reachable starts only" in table2_guided.format_table([res])
    # the open loop's strict rate never exceeds the plain one
    assert res["success_rate_reachable_starts"] <= res["success_rate"]


def test_table1_closed_loop_counts_unreachable_retries(client, tiny, monkeypatch) -> None:
    _enclosed_retries(monkeypatch)
    _never_at_target(monkeypatch)
    cfg = Table1Config(
        episodes=2, seed=0, protocol=tiny(candidates=2, retries=1), methods=DIFFUSION
    )
    res = table1_bidirectional.run(client, cfg)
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


def test_table1_strict_error_leaves_unreachable_pushes_unexecuted(
    client, tiny, monkeypatch
) -> None:
    real = common.execute

    def never(ep, q, theta=None, executor="tool", cloud=None):
        return {**real(ep, q, theta, executor, cloud), "start_reachable": False}

    monkeypatch.setattr(common, "execute", never)
    _never_at_target(monkeypatch)
    cfg = Table1Config(
        episodes=2, seed=1, protocol=tiny(candidates=2, retries=1), methods=DIFFUSION
    )
    res = table1_bidirectional.run(client, cfg)
    still = np.mean([abs(r["theta1"] - r["thetaT"]) for r in res["per_episode"]["diffusion"]])
    d = res["results"]["diffusion"]
    assert d["unreachable_start_rate"] == 1.0
    assert d["mean_error_reachable_starts"] == pytest.approx(still)
    assert d["closed_loop"]["mean_error_reachable_starts"] == pytest.approx(still)
    assert d["closed_loop"]["mean_attempts"] == 2.0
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


def test_table1_reports_door_visibility(client, tiny) -> None:
    cfg = Table1Config(
        episodes=3, seed=0, protocol=tiny(candidates=2, retries=0), methods=DIFFUSION
    )
    res = table1_bidirectional.run(client, cfg)
    dv = res["door_visibility"]
    assert 0 <= dv["initial_clouds_without_door"] <= 3 and dv["min_door_points"] > 0
    split = dv["mean_error_by_initial_view"]["diffusion"]
    rows = res["per_episode"]["diffusion"]
    errs = [r["error"] for r in rows]
    seen = [r["initial_door_points"] >= dv["min_door_points"] for r in rows]
    assert dv["initial_clouds_without_door"] == seen.count(False)
    if any(seen):
        shown = [e for e, s in zip(errs, seen, strict=True) if s]
        assert split["door_in_view"] == pytest.approx(np.mean(shown))
    if not all(seen):
        hidden = [e for e, s in zip(errs, seen, strict=True) if not s]
        assert split["no_door"] == pytest.approx(np.mean(hidden))
    assert "door" in table1_bidirectional.format_table(res)
    assert res["scripted_expert"]["mean_error"] >= 0
    assert "scripted expert" in table1_bidirectional.format_table(res)


def test_table1_reads_the_targets_through_the_service(client, bundle, tiny, monkeypatch) -> None:
    """The target angles and the closed loop's at-target test are the service's reading of
    the clouds (the checkpoint's angle read-out), never the simulator's."""
    calls: list[int] = []

    def read_angle(points, latents=None):
        calls.append(len(points))
        return torch.full((len(points),), 0.3)

    monkeypatch.setattr(bundle, "read_angle", read_angle)
    cfg = Table1Config(
        episodes=2, seed=0, protocol=tiny(candidates=2, retries=1), methods=DIFFUSION
    )
    res = table1_bidirectional.run(client, cfg)
    t = [r["thetaT"] for r in res["per_episode"]["diffusion"]]
    assert res["target_reading_error"] == pytest.approx(np.mean(np.abs(0.3 - np.array(t))))
    # every new observation reads 0.3, the targets' reading: the first check stops the loop
    c = res["results"]["diffusion"]["closed_loop"]
    assert c["stopped_by_test"] == 1.0 and c["mean_attempts"] == 1.0
    assert calls == [2, 2, 2]  # the initial clouds, the targets, the closed loop's check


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


def test_table1_outcome_selection_picks_the_predicted_nearest(
    client, bundle, tiny, monkeypatch
) -> None:
    n, k = 2, 4
    r1, rT = _readings(n, bundle.dims.d_z, 0), _readings(n, bundle.dims.d_z, 1)
    aT = [0.4, 1.1]
    # predicted outcomes: candidate j of decision i ends at aT_i + offsets[j]
    offsets = torch.tensor([0.3, -0.05, 0.2, -0.4])
    frames: list[torch.Tensor] = []

    def predict(z1, q, frame_latents=None, initial_views=None):
        frames.append(frame_latents)
        assert initial_views is None  # one view
        return torch.tensor(aT).repeat_interleave(k) + offsets.repeat(n), torch.full((n * k,), 0.05)

    monkeypatch.setattr(bundle, "predict_outcome", predict)
    picks = {}
    for select in ("outcome", "clearance", "medoid"):
        p = tiny(candidates=k, surface_check=False, bidirectional=dict(select=select))
        picks[select] = PushSampler(client, p).toward_target(r1, rT, [0, 100], aT)
    for cands in picks.values():  # the same candidates, chosen by another rule
        for a, b in zip(cands, picks["outcome"], strict=True):
            np.testing.assert_array_equal(a.q, b.q)
    # the nearest predicted end first, then the others by expected error
    assert [c.order.tolist() for c in picks["outcome"]] == [[1, 2, 0, 3]] * n
    assert [c.best for c in picks["clearance"]] == [0, 0]  # seed order
    assert [c.best for c in picks["medoid"]] == [medoid(c.q) for c in picks["medoid"]]
    # scored in the frame of both states: the target's latent locates the door frame
    zT = np.stack([r.z[0] for r in rT]).repeat(k, 0)
    np.testing.assert_allclose(frames[0].numpy(), zT, atol=1e-6)
    # auto: by outcome when the service has a push-outcome model
    assert PushSampler(client, HEADLINE).bidirectional_select() == "outcome"


@pytest.mark.parametrize("table", ["bidirectional", "guided"])
def test_the_start_test_keeps_q1_off_the_observed_cloud(
    client, bundle, tiny, monkeypatch, table: str
) -> None:
    """Both tables execute the best-ranked candidate whose q_1 clears the observed cloud,
    never one inside it while another is clear; when none clears it, the one with the most
    clearance."""
    n, k = 2, 3
    c = start_clearance_m()
    starts = {"x": [2 * c, 0.5 * c, 3 * c]}  # candidate 1 starts inside the observed points
    _place_starts(monkeypatch, bundle, starts)
    _rank_by(monkeypatch, bundle, table, [0.2, 0.9, 0.5], n)  # 1 is best, then 2, then 0
    sampler = PushSampler(client, tiny(candidates=k, surface_check=False))
    r1 = _readings(n, bundle.dims.d_z, cloud=np.zeros((16, 3), np.float32))
    for cand in _decide(sampler, table, r1, [0, 100]):
        np.testing.assert_allclose(cand.cloud_clearance, starts["x"], rtol=1e-5)
        assert cand.order.tolist() == [2, 0, 1]
    starts["x"] = [0.2 * c, 0.9 * c, 0.5 * c]  # none clears it: the most clearance first
    for cand in _decide(sampler, table, r1, [0, 100]):
        assert cand.order.tolist() == [1, 2, 0]


def test_the_start_test_reads_the_decoders_reproducible_surface(client, bundle, tiny) -> None:
    n = 3
    r1, rT = _readings(n, bundle.dims.d_z, 0), _readings(n, bundle.dims.d_z, 1)
    s = PushSampler(client, tiny(candidates=2))  # the headline's Table I reads the surface
    a = s.toward_target(r1, rT, [0, 10, 20], [1.0] * n)
    b = s.toward_target(r1, rT, [0, 10, 20], [1.0] * n)
    z = torch.from_numpy(np.stack([r.z[0] for r in r1]))
    g = [torch.Generator().manual_seed(SURFACE_SEED + m) for m in range(n)]
    surfaces = bundle.decode(z, SURFACE_POINTS, g).numpy()
    for m in range(n):
        np.testing.assert_array_equal(a[m].surface_clearance, b[m].surface_clearance)
        want = cloud_clearance(a[m].q[:, 0], surfaces[m])
        np.testing.assert_allclose(a[m].surface_clearance, want, atol=1e-6)
    # the headline's Table II and a single candidate read no surface
    assert all(c.surface_clearance is None for c in s.toward_goal(r1, GOAL, [0, 10, 20]))
    one = PushSampler(client, tiny(candidates=1)).toward_target(r1, rT, [0, 10, 20], [1.0] * n)
    assert all(c.surface_clearance is None for c in one)


@pytest.mark.parametrize("table", ["bidirectional", "guided"])
def test_the_pick_keeps_off_the_decoded_surface(client, bundle, tiny, monkeypatch, table) -> None:
    """Both tables' picks avoid a start inside the decoded surface of z_1 (surface_check),
    and ignore that surface without it."""
    n, k = 2, 3
    _place_starts(monkeypatch, bundle, {"x": [0.5, 1.0, 1.5]})  # all clear of FAR
    _rank_by(monkeypatch, bundle, table, [0.2, 0.9, 0.5], n)  # 1 is best, then 2, then 0
    # the decoded complete surface: points right on candidate 1's q_1
    surface = torch.tensor([1.0, 0.0, 0.0]).repeat(n, 8, 1)
    monkeypatch.setattr(bundle, "decode", lambda z, num_points, gens=None: surface[: len(z)])
    r1 = _readings(n, bundle.dims.d_z)
    for check, want in ((True, [2, 2]), (False, [1, 1])):
        sampler = PushSampler(client, tiny(candidates=k, surface_check=check))
        cands = _decide(sampler, table, r1, [0, 100])
        assert [c.best for c in cands] == want, check
        if check:
            for c in cands:
                np.testing.assert_allclose(c.surface_clearance, [0.5, 0.0, 0.5], atol=1e-6)


def test_table2_outcome_selection_picks_the_most_likely_success(
    client, bundle, tiny, monkeypatch
) -> None:
    n, k = 2, 3
    r1 = _readings(n, bundle.dims.d_z)
    probs = torch.tensor([0.2, 0.9, 0.5, 0.7, 0.1, 0.8])
    # predicted outcomes whose P(fully_open) are `probs`
    std, thr = 0.1, DOOR_RULES[GOAL][1]
    mu = {"v": torch.distributions.Normal(0.0, 1.0).icdf(probs) * std + thr}
    monkeypatch.setattr(
        bundle, "predict_outcome", lambda z, q, *views: (mu["v"], torch.full_like(mu["v"], std))
    )
    sampler = PushSampler(client, tiny(candidates=k, surface_check=False))
    assert sampler.guided_select() == "outcome"
    cands = sampler.toward_goal(r1, GOAL, [0, 100])
    assert [c.best for c in cands] == [1, 2]
    np.testing.assert_allclose(np.stack([c.p_goal for c in cands]), probs.view(n, k), atol=1e-5)
    # confident candidates whose P rounds to 1.0 are still ranked by their margin
    mu["v"] = thr + torch.tensor([6.0, 9.0, 7.0, 8.0, 6.5, 8.5]) * std
    cands = sampler.toward_goal(r1, GOAL, [0, 100])
    assert all((c.p_goal == 1.0).all() for c in cands) and [c.best for c in cands] == [1, 2]
    # select classifier: the clean classifier's probability of the sampled z_T ranks
    p = torch.tensor([0.1, 0.3, 0.2, 0.9, 0.5, 0.4])
    monkeypatch.setattr(bundle, "classify", lambda z, names=None: {g: p for g in names})
    sampler = PushSampler(
        client, tiny(candidates=k, surface_check=False, guided={"select": "classifier"})
    )
    cands = sampler.toward_goal(r1, GOAL, [0, 100])
    assert [c.best for c in cands] == [1, 0]
    with pytest.raises(ValueError, match="select"):
        overridden(HEADLINE.guided, select="vote")


def test_table2_executed_by_the_panda(client, tiny) -> None:
    """--executor arm: the Panda plans and executes every push (the sampled ones and the
    scripted pusher's); a push it cannot plan leaves the door where it was; the Panda is
    unloaded afterwards so later floating-tool pushes keep their speed."""
    from sim.push.arm import _ARMS
    from sim.world import get_world

    kw = dict(goal="fully_closed", episodes=3, seed=1, protocol=tiny(candidates=2, retries=1))
    tool = table2_guided.run(client, Table2Config(**kw))
    arm = table2_guided.run(client, Table2Config(**kw, executor="arm"))
    assert tool["executor"] == "tool" and tool["arm_plan_failures"] is None
    assert arm["executor"] == "arm" and isinstance(arm["arm_plan_failures"], dict)
    assert isinstance(arm["arm_fallbacks"], int)
    assert [r["theta1"] for r in arm["per_episode"]] == [r["theta1"] for r in tool["per_episode"]]
    for r in arm["per_episode"]:
        assert "arm_failure" in r and "arm_orientation" in r
        assert r["arm_tried"] <= HEADLINE.guided.fallbacks  # only the preferred ones
        if r["arm_failure"] is not None:  # none of them could be planned
            assert r["arm_choice"] is None
            assert r["final_angle"] == r["theta1"] and not r["start_reachable"]
    # the scripted pusher's waypoints are feasible: the Panda closes the two open doors
    assert [r["theta1"] > 1.0 for r in arm["per_episode"]] == [False, True, True]
    assert arm["scripted_expert"]["success_rate"] == 1.0
    assert get_world() not in _ARMS
    assert "executed by the Panda" in table2_guided.format_table([arm])
    with pytest.raises(ValueError, match="executor"):
        table2_guided.run(client, Table2Config(episodes=1, executor="hand"))


def test_table1_executed_by_the_panda(client, tiny) -> None:
    """Table I's --executor arm: the scripted pusher's pushes, executed by the Panda, reach
    their targets; pushes the arm cannot plan leave the door where it was."""
    from sim.push.arm import _ARMS
    from sim.world import get_world

    p = tiny(candidates=2, retries=1)
    cfg = Table1Config(episodes=3, seed=0, protocol=p, methods=DIFFUSION, executor="arm")
    res = table1_bidirectional.run(client, cfg)
    assert res["executor"] == "arm"
    assert isinstance(res["results"]["diffusion"]["arm_plan_failures"], dict)
    for r in res["per_episode"]["diffusion"]:
        if r["arm_failure"] is not None:
            assert r["final_angle"] == r["theta1"] and not r["start_reachable"]
    # three pushes of 0.4-0.7 rad, each executed by the arm to within 0.05 rad
    assert res["scripted_expert"]["mean_error"] < 0.05 and res["scripted_expert"]["refused"] == 0
    assert get_world() not in _ARMS
    assert "executed by the Panda" in table1_bidirectional.format_table(res)
    with pytest.raises(ValueError, match="executor"):
        table1_bidirectional.run(client, Table1Config(episodes=1, executor="hand"))
