"""experiments/bench_components.py: both backends measured on every component, same outputs."""

from __future__ import annotations

from experiments.bench_components import component_figures, format_components
from services.models.bundle import ModelBundle
from tests.service_fixtures import DIMS


def test_every_component_on_both_backends() -> None:
    b = ModelBundle.random_init(DIMS)
    rows = component_figures(b, ceiling_gflops=50.0, reps=1, steps=2)
    names = {(r["component"], r["batch"]) for r in rows}
    for comp in ("encoder", "denoising step", "outcome", "collision"):
        assert {(comp, 1), (comp, 32)} <= names
    assert ("request (32, DDIM-2)", 32) in names
    for r in rows:
        # the request's first DDIM step divides the network's ~1e-6 round-off by
        # sqrt(abar) = 2e-4 at the last training step (then clips); untrained weights keep it there
        assert r["max_abs_diff"] < (1e-3 if r["component"].startswith("request") else 1e-4)
        for backend in ("reference", "fast"):
            assert r[backend]["ms"] > 0 and r[backend]["flops"] > 0
    assert b.backend == "fast"  # left as it was
    assert len(format_components(rows, 50.0)) == len(rows) + 3
