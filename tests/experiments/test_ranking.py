"""The ranking audit executes the tables' own candidates and splits their error."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("pybullet")

from experiments import common, ranking, table1_bidirectional, table2_guided  # noqa: E402
from experiments.ranking import AuditConfig  # noqa: E402
from experiments.table1_bidirectional import Table1Config  # noqa: E402
from experiments.table2_guided import Table2Config  # noqa: E402
from planner_client.samplers import (  # noqa: E402
    HEADLINE,
    TWO_VIEW,
    PushSampler,
    expected_error_score,
    overridden,
)
from services.models.bundle import ModelBundle  # noqa: E402
from sim.perception.clearance import pick_by_clearance  # noqa: E402

DIFFUSION = ("diffusion",)


def test_ranking_reproduces_table1_and_bounds_it(
    client, bundle, tiny, tmp_path, monkeypatch
) -> None:
    p = tiny(candidates=3, retries=0)
    kw = dict(episodes=3, seed=4, protocol=p)
    res = ranking.run(client, AuditConfig(**kw, save=tmp_path / "c.npz", plot=tmp_path / "r.png"))
    t1 = table1_bidirectional.run(client, Table1Config(**kw, methods=DIFFUSION))
    e = res["errors"]
    # the same candidates, the same choice and the same execution as Table I's open loop
    assert e["picked_by_outcome"]["mean"] == pytest.approx(t1["results"]["diffusion"]["mean_error"])
    assert e["target_reading"]["mean"] == pytest.approx(t1["target_reading_error"])
    assert res["protocol"] == t1["protocol"] == "headline" and res["candidates"] == 3
    for key in (
        "picked_by_outcome",
        "picked_with_true_target",
        "first_clear",
        "kinematic_true_geometry",
    ):
        assert e["best_in_hindsight"]["mean"] <= e[key]["mean"] + 1e-12
    d = np.load(tmp_path / "c.npz")
    assert d["final"].shape == d["mu"].shape == d["kinematic"].shape == (3, 3)
    assert d["qs"].shape == (3, 3, bundle.dims.horizon, 3)
    assert int(d["format_version"]) == ranking.NPZ_FORMAT_VERSION
    # Table I's start test read the decoded surface: its clearances are saved beside the cloud's
    assert d["surface_clearance"].shape == d["clearance"].shape == (3, 3)
    assert res["surface_check"] is True
    # the saved predictions are the outcome model's in the frame of both saved latents
    z1, zT, k = torch.from_numpy(d["z1"]), torch.from_numpy(d["zT"]), d["qs"].shape[1]
    with torch.no_grad():
        mu, _ = bundle.predict_outcome(
            z1.repeat_interleave(k, 0),
            torch.from_numpy(d["qs"]).flatten(0, 1),
            zT.repeat_interleave(k, 0),
        )
    assert np.allclose(mu.view(3, k).numpy(), d["mu"], atol=1e-5)
    _table1_picks(d, t1["per_episode"]["diffusion"])
    hind = np.abs(d["final"] - d["thetaT"][:, None]).min(1).mean()
    assert hind == pytest.approx(e["best_in_hindsight"]["mean"])
    assert e["best_in_hindsight"]["mean"] <= e["best_in_hindsight_reachable"]["mean"] + 1e-12
    assert (tmp_path / "r.png").stat().st_size > 0
    assert "best in hindsight" in ranking.format_table(res)
    es = res["enclosed_starts"]
    assert 0.0 <= es["picked"] <= 1.0 and 0.0 <= es["candidates"] <= 1.0
    # the untrained pushes all leave the door where it was: with an execution that tells the
    # candidates apart, Table I still executed each episode's pick
    monkeypatch.setattr(ranking, "execute", _stand_in)
    monkeypatch.setattr(common, "execute", _stand_in)
    kw["episodes"] = 2
    ranking.run(client, AuditConfig(**kw, kinematic=False, save=tmp_path / "s.npz", plot=None))
    t1 = table1_bidirectional.run(client, Table1Config(**kw, methods=DIFFUSION))
    d = np.load(tmp_path / "s.npz")
    assert len(set(np.round(d["final"].ravel(), 9))) == d["final"].size  # all told apart
    _table1_picks(d, t1["per_episode"]["diffusion"])


def _table1_picks(d, rows: list[dict]) -> None:
    """Table I executed each episode's pick by the start test and the outcome ranking, redone
    from the audit's saved clearances and predictions."""
    for i, row in enumerate(rows):
        score = expected_error_score(d["mu"][i], d["std"][i], d["aT"][i])
        pick = pick_by_clearance(d["clearance"][i], score, d["surface_clearance"][i])
        assert d["final"][i, pick] == pytest.approx(row["final_angle"])


@pytest.mark.slow
def test_two_view_audits_reproduce_the_two_view_tables(client, bundle, tiny, tmp_path) -> None:
    kw = dict(episodes=3, seed=4, protocol=tiny(TWO_VIEW, candidates=3, retries=0))
    res = ranking.run(client, AuditConfig(**kw, save=tmp_path / "v.npz", plot=None))
    t1 = table1_bidirectional.run(client, Table1Config(**kw, methods=DIFFUSION))
    e = res["errors"]
    assert res["views"] == 2 and "2 views" in ranking.format_table(res)
    assert e["picked_by_outcome"]["mean"] == pytest.approx(t1["results"]["diffusion"]["mean_error"])
    assert e["target_reading"]["mean"] == pytest.approx(t1["target_reading_error"])
    d = np.load(tmp_path / "v.npz")
    assert d["second_views"].shape == (3, 2, bundle.dims.d_z)
    gp = tiny(TWO_VIEW, candidates=3, retries=0, guided={"scale": 1.0})
    gkw = dict(episodes=3, seed=2, protocol=gp)
    g = ranking.run_guided(client, AuditConfig(**gkw, goal="fully_closed"))
    t2 = table2_guided.run(client, Table2Config(**gkw, goal="fully_closed"))
    assert g["views"] == t2["views"] == 2
    assert g["success"]["picked_by_outcome"] == pytest.approx(t2["success_rate"])


@pytest.mark.slow
def test_mirrored_audits_reproduce_the_mirrored_tables(
    client, mirror_client, tiny, tmp_path
) -> None:
    """With the scene's mirror plane declared, half of each episode's candidates come from
    the reflected clouds (reflected back into the world) and the picks are the tables'."""
    kw = dict(episodes=3, seed=4, protocol=tiny(candidates=4, retries=0))
    res = ranking.run(mirror_client, AuditConfig(**kw, save=tmp_path / "m.npz", plot=None))
    t1 = table1_bidirectional.run(mirror_client, Table1Config(**kw, methods=DIFFUSION))
    unmirrored = {**kw, "protocol": tiny(candidates=4, retries=0, mirror=False)}
    plain = table1_bidirectional.run(mirror_client, Table1Config(**unmirrored, methods=DIFFUSION))
    assert res["mirror"] and t1["mirror"] and not plain["mirror"]
    e = res["errors"]
    assert e["picked_by_outcome"]["mean"] == pytest.approx(t1["results"]["diffusion"]["mean_error"])
    d = np.load(tmp_path / "m.npz")
    assert d["branch"].tolist() == [0, 0, 1, 1]
    # the reflected reading's candidates are samples from the reflected latents, reflected
    # back: sample j of a request seeded s draws from seed s + j
    sampler = PushSampler(mirror_client, kw["protocol"])
    cloud = np.random.default_rng(0).normal(size=(2, 256, 3)).astype(np.float32) * 0.2
    r1, rT = sampler.read([[c] for c in cloud])
    (c,) = sampler.toward_target([r1], [rT], [7], [0.5])
    assert c.branches == ("observed", "observed", "mirrored", "mirrored")
    alone = mirror_client.bidirectional(
        r1.z_mirrored[0], rT.z_mirrored[0], num_samples=1, seed=7 + 2, steps=2, sampler="ddim"
    )
    back = np.asarray(alone.q)[0] * [-1.0, 1.0, 1.0]  # the plane x = 0
    np.testing.assert_allclose(c.q[2], back, atol=1e-5)
    gp = tiny(candidates=4, retries=0, guided={"scale": 1.0})
    gkw = dict(episodes=3, seed=2, goal="fully_closed")
    gr = ranking.run_guided(mirror_client, AuditConfig(**gkw, protocol=gp))
    closed = tiny(candidates=4, retries=1, guided={"scale": 1.0})  # and a closed loop
    t2 = table2_guided.run(mirror_client, Table2Config(**gkw, protocol=closed))
    assert gr["success"]["picked_by_outcome"] == pytest.approx(t2["success_rate"])
    assert t2["mirror"] and t2["closed_loop"]["retries"] == 1
    # a checkpoint that declares no plane reads observations as they are
    assert not PushSampler(client, kw["protocol"]).mirror


def test_ranking_refuses_what_it_cannot_rank(client, bundle, tiny, serve_bundle) -> None:
    with pytest.raises(ValueError, match="views"):
        overridden(HEADLINE.bidirectional, views=3)
    with pytest.raises(ValueError, match="views"):
        overridden(HEADLINE.guided, views=0)
    with pytest.raises(ValueError, match="candidates"):
        ranking.run(client, AuditConfig(episodes=1, protocol=tiny(candidates=1)))
    with pytest.raises(ValueError, match="candidates"):
        ranking.run_guided(
            client, AuditConfig(episodes=1, goal="fully_closed", protocol=tiny(candidates=1))
        )
    b = ModelBundle(bundle.dims, {k: v for k, v in bundle.models.items() if k != "outcome"})
    with pytest.raises(ValueError, match="push-outcome"):
        ranking.run(serve_bundle(b), AuditConfig(episodes=1))


def test_guided_ranking_reproduces_table2_and_bounds_it(
    client, bundle, tiny, tmp_path, monkeypatch
) -> None:
    p = tiny(candidates=3, retries=0, guided={"scale": 1.0})
    kw = dict(episodes=3, seed=2, protocol=p)
    res = ranking.run_guided(
        client, AuditConfig(**kw, goal="fully_closed", save=tmp_path / "g.npz")
    )
    t2 = table2_guided.run(client, Table2Config(**kw, goal="fully_closed"))
    s = res["success"]
    assert s["picked_by_outcome"] == pytest.approx(t2["success_rate"])
    _same_picks(np.load(tmp_path / "g.npz"), t2["per_episode"])
    for key in ("picked_by_outcome", "first_clear", "kinematic_true_geometry"):
        assert s[key] <= s["best_in_hindsight"]
    d = np.load(tmp_path / "g.npz")
    assert d["final"].shape == d["p_goal"].shape == (3, 3)
    assert "Table II goal fully_closed" in ranking.format_table(res)
    assert res["enclosed_starts"]["picked"] == pytest.approx(t2["enclosed_start_rate"])
    # the strict rows are Table II's strict rate and bounded by their plain counterparts
    assert s["picked_by_outcome_reachable"] == pytest.approx(t2["success_rate_reachable_starts"])
    assert s["picked_by_outcome_reachable"] <= s["best_in_hindsight_reachable"]
    assert s["best_in_hindsight_reachable"] <= s["best_in_hindsight"]
    assert d["reachable"].shape == (3, 3)
    # the start test's inputs are saved: the pick redone from them is the audit's
    assert d["z1"].shape == (3, bundle.dims.d_z) and "surface_clearance" not in d.files
    assert np.allclose(np.exp(d["score"]), d["p_goal"], atol=1e-6)
    redo = [pick_by_clearance(d["clearance"][i], d["score"][i]) for i in range(3)]
    assert redo == d["picked"].tolist()
    with pytest.raises(ValueError, match="ajar"):
        ranking.run_guided(client, AuditConfig(episodes=1, goal="ajar"))
    # with outcome guidance (the headline's for opening goals) it is still Table II's pick
    # (the untrained model's guidance leaves the waypoints metres off, which PyBullet takes
    # ~5 s each to execute: a stand-in execution, a function of the waypoints, tells the
    # candidates apart instead)
    monkeypatch.setattr(ranking, "execute", _stand_in)
    monkeypatch.setattr(common, "execute", _stand_in)
    p = tiny(
        candidates=3,
        retries=0,
        guided={"scale": 1.0, "opening_outcome_scale": 2.0, "closing_outcome_scale": 2.0},
    )
    kw = dict(episodes=3, seed=2, protocol=p, goal="fully_open")
    res = ranking.run_guided(client, AuditConfig(**kw, kinematic=False, save=tmp_path / "o.npz"))
    t2 = table2_guided.run(client, Table2Config(**kw))
    assert res["outcome_guidance_scale"] == t2["outcome_guidance_scale"] == 2.0
    d = np.load(tmp_path / "o.npz")
    assert len(set(np.round(d["final"].ravel(), 9))) == d["final"].size  # all told apart
    _same_picks(d, t2["per_episode"])
    assert res["success"]["picked_by_outcome"] == pytest.approx(t2["success_rate"])
    assert res["enclosed_starts"]["picked"] == pytest.approx(t2["enclosed_start_rate"])


def _same_picks(d, rows: list[dict]) -> None:
    """Table II executed each episode's audited pick (its saved outcome)."""
    final = d["final"][np.arange(len(rows)), d["picked"]]
    assert final.tolist() == pytest.approx([r["final_angle"] for r in rows])


def _stand_in(ep, q, theta=None, executor="tool", cloud=None) -> dict:
    """An execution without PyBullet: the door ends where a function of the waypoints says."""
    start = ep.theta1 if theta is None else theta
    end = float(np.abs(np.asarray(q, dtype=np.float64)).sum() * 997.0 % 1.6)  # in [0, 1.6)
    return {
        "final_angle": end, "states": [start, end], "contact": True, "blocked": False,
        "max_penetration": 0.0, "start_enclosed": False, "start_penetration": 0.0,
        "start_reachable": True,
    }  # fmt: skip
