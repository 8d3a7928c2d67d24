"""The ranking audit executes Table I's own candidates and splits its error."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("pybullet")

from experiments import ranking, table1_bidirectional  # noqa: E402
from services.models.bundle import ModelBundle  # noqa: E402
from shared_schemas import ModelDims  # noqa: E402


@pytest.fixture(scope="module")
def bundle() -> ModelBundle:
    torch.set_num_threads(1)
    return ModelBundle.random_init(ModelDims(d_z=16, n_points=256), seed=0)


def test_ranking_reproduces_table1_and_bounds_it(bundle: ModelBundle, tmp_path) -> None:
    kw = dict(episodes=3, seed=4, sampler="ddim", steps=2, candidates=3)
    res = ranking.run(bundle, **kw, save=tmp_path / "c.npz", plot=tmp_path / "r.png")
    t1 = table1_bidirectional.run(bundle, **kw, select="outcome", methods=("diffusion",))
    e = res["errors"]
    # the same candidates, the same choice and the same execution as Table I's open loop
    assert e["picked_by_outcome"]["mean"] == pytest.approx(t1["results"]["diffusion"]["mean_error"])
    assert e["target_reading"]["mean"] == pytest.approx(t1["target_reading_error"])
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
    hind = np.abs(d["final"] - d["thetaT"][:, None]).min(1).mean()
    assert hind == pytest.approx(e["best_in_hindsight"]["mean"])
    assert e["best_in_hindsight"]["mean"] <= e["best_in_hindsight_reachable"]["mean"] + 1e-12
    assert (tmp_path / "r.png").stat().st_size > 0
    assert "best in hindsight" in ranking.format_table(res)
    es = res["enclosed_starts"]
    assert 0.0 <= es["picked"] <= 1.0 and 0.0 <= es["candidates"] <= 1.0


@pytest.mark.slow
def test_two_view_audits_reproduce_the_two_view_tables(bundle: ModelBundle, tmp_path) -> None:
    from experiments import table2_guided

    kw = dict(episodes=3, seed=4, sampler="ddim", steps=2, candidates=3)
    res = ranking.run(bundle, **kw, views=2, save=tmp_path / "v.npz", plot=None)
    t1 = table1_bidirectional.run(bundle, **kw, select="outcome", methods=("diffusion",), views=2)
    e = res["errors"]
    assert res["views"] == 2 and "2 views" in ranking.format_table(res)
    assert e["picked_by_outcome"]["mean"] == pytest.approx(t1["results"]["diffusion"]["mean_error"])
    assert e["target_reading"]["mean"] == pytest.approx(t1["target_reading_error"])
    d = np.load(tmp_path / "v.npz")
    assert d["second_views"].shape == (3, 2, bundle.dims.d_z)
    gkw = dict(episodes=3, seed=2, scale=1.0, sampler="ddim", steps=2, candidates=3)
    g = ranking.run_guided(bundle, "fully_closed", **gkw, views=2)
    t2 = table2_guided.run(bundle, "fully_closed", **gkw, select="outcome", views=2)
    assert g["success"]["picked_by_outcome"] == pytest.approx(t2["success_rate"])


@pytest.mark.slow
def test_mirrored_audits_reproduce_the_mirrored_tables(tmp_path) -> None:
    """With the scene's mirror plane declared, half of each episode's candidates come from
    the reflected clouds (reflected back into the world) and the picks are the tables'."""
    import dataclasses

    from experiments import table2_guided
    from experiments.common import Branch, mirror_branch
    from experiments.table1_bidirectional import draw_candidates

    b = ModelBundle.random_init(ModelDims(d_z=16, n_points=256), seed=0)
    b.encoder.cfg = dataclasses.replace(b.encoder.cfg, mirror_plane_x=0.0)
    kw = dict(episodes=3, seed=4, sampler="ddim", steps=2, candidates=4)
    res = ranking.run(b, **kw, mirror=True, save=tmp_path / "m.npz", plot=None)
    t1 = table1_bidirectional.run(b, **kw, select="outcome", methods=("diffusion",), mirror=True)
    plain = table1_bidirectional.run(b, **kw, select="outcome", methods=("diffusion",))
    assert res["mirror"] and t1["mirror"] and not plain["mirror"]
    e = res["errors"]
    assert e["picked_by_outcome"]["mean"] == pytest.approx(t1["results"]["diffusion"]["mean_error"])
    d = np.load(tmp_path / "m.npz")
    assert d["branch"].tolist() == [0, 0, 1, 1]
    # the reflected branch's candidates are samples from the reflected latents, reflected back
    cloud = np.random.default_rng(0).normal(size=(2, 256, 3)).astype(np.float32)
    z = b.encode(torch.from_numpy(cloud))
    m = mirror_branch(b, cloud, cloud)
    spec = table1_bidirectional.SamplingSpec("ddim", 2, candidates=2, mirror=True)

    def g():
        return [torch.Generator().manual_seed(i) for i in range(4)]

    _, qs, src = draw_candidates(b, [Branch(z, z), m], g(), spec)
    gm = g()  # row i's reflected candidate is drawn by generator 2 i + 1
    _, q_m, _ = draw_candidates(b, [m], [gm[1], gm[3]], dataclasses.replace(spec, candidates=1))
    assert src == [0, 1] and torch.allclose(qs[:, 1], q_m[:, 0], atol=1e-5)
    gkw = dict(episodes=3, seed=2, scale=1.0, sampler="ddim", steps=2, candidates=4)
    gr = ranking.run_guided(b, "fully_closed", **gkw, mirror=True)
    t2 = table2_guided.run(b, "fully_closed", **gkw, select="outcome", mirror=True, retries=1)
    assert gr["success"]["picked_by_outcome"] == pytest.approx(t2["success_rate"])
    assert t2["mirror"] and t2["closed_loop"]["retries"] == 1
    with pytest.raises(ValueError, match="mirror_plane_x"):
        ranking.run(
            ModelBundle.random_init(ModelDims(d_z=16, n_points=256), seed=0),
            episodes=1, candidates=2, mirror=True,
        )  # fmt: skip


def test_ranking_refuses_what_it_cannot_rank(bundle: ModelBundle) -> None:
    with pytest.raises(ValueError, match="views"):
        ranking.run(bundle, episodes=1, views=3)
    with pytest.raises(ValueError, match="views"):
        ranking.run_guided(bundle, "fully_closed", episodes=1, views=0)
    with pytest.raises(ValueError, match="candidates"):
        ranking.run(bundle, episodes=1, candidates=1)
    b = ModelBundle(bundle.dims, {k: v for k, v in bundle.models.items() if k != "outcome"})
    with pytest.raises(ValueError, match="push-outcome"):
        ranking.run(b, episodes=1)


def test_guided_ranking_reproduces_table2_and_bounds_it(bundle: ModelBundle, tmp_path) -> None:
    from experiments import table2_guided

    kw = dict(episodes=3, seed=2, scale=1.0, sampler="ddim", steps=2, candidates=3)
    res = ranking.run_guided(bundle, "fully_closed", **kw, save=tmp_path / "g.npz")
    t2 = table2_guided.run(bundle, "fully_closed", **kw, select="outcome")
    s = res["success"]
    assert s["picked_by_outcome"] == pytest.approx(t2["success_rate"])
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
    from sim.perception.clearance import pick_by_clearance

    assert d["z1"].shape == (3, bundle.dims.d_z) and "surface_clearance" not in d.files
    assert np.allclose(np.exp(d["score"]), d["p_goal"], atol=1e-6)
    redo = [pick_by_clearance(d["clearance"][i], d["score"][i]) for i in range(3)]
    assert redo == d["picked"].tolist()
    with pytest.raises(ValueError, match="ajar"):
        ranking.run_guided(bundle, "ajar", episodes=1)
    # with outcome guidance (the headline's for opening goals) it is still Table II's pick
    kw["outcome_scale"] = 2.0
    res = ranking.run_guided(bundle, "fully_open", **kw)
    t2 = table2_guided.run(bundle, "fully_open", **kw, select="outcome")
    assert res["outcome_guidance_scale"] == t2["outcome_guidance_scale"] == 2.0
    assert res["success"]["picked_by_outcome"] == pytest.approx(t2["success_rate"])
    assert res["enclosed_starts"]["picked"] == pytest.approx(t2["enclosed_start_rate"])
