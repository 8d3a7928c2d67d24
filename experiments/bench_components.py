"""Per-component model figures, reference vs fast backend in one process (`dimsam bench sampler`).

For the encoder, one denoising step (DiffPush's eps), the push-outcome model, the collision
model and the whole 32-sample bidirectional DDIM request: the time at batch 1 and 32 on each
backend (services/models/backend.py), the FLOPs each backend executes (FlopCounterMode), what
that is of the machine's matmul ceiling, and the largest difference between the two outputs.
The backends are timed alternately, repetition by repetition (and in alternating order), so a
load change on shared cores hits both alike.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from services.models.backend import BACKENDS
from services.models.bundle import ModelBundle

CLOUD_POINTS = 1024  # an observed cloud (the encoder averages 4 subsets of 512)


@dataclass
class Case:
    """One timed call: `run` returns the tensors compared across backends."""

    component: str
    batch: int
    run: Callable[[], Any]
    reps: int


def _tensors(out: Any) -> list[Tensor]:
    if isinstance(out, Tensor):
        return [out]
    return [t for o in out for t in _tensors(o)]


def cases(bundle: ModelBundle, reps: int, steps: int, seed: int = 0) -> list[Case]:
    """The calls measured, with fixed inputs drawn from `seed`."""
    rng = np.random.default_rng(seed)
    dev, dz, T = bundle.device, bundle.dims.d_z, bundle.dims.horizon
    dp = bundle.diffpush
    out: list[Case] = []
    for b in (1, 32):
        # a cloud about the scenes' object position (the encoder normalises it)
        pts = torch.from_numpy(
            (rng.normal(size=(b, CLOUD_POINTS, 3)) * 0.15 + [0.0, 0.55, 0.15]).astype(np.float32)
        )
        z = torch.from_numpy(rng.normal(size=(b, dz)).astype(np.float32)).to(dev)
        x = torch.from_numpy(rng.normal(size=(b, T, dp.x_dz + dp.cfg.d_q)).astype(np.float32))
        x = x.to(dev)
        t = torch.full((b,), dp.cfg.n_steps // 2, dtype=torch.long, device=dev)
        cm = dp.z_mask(b, True, True, dev)
        q = torch.from_numpy(rng.normal(size=(b, T - 1, 3)).astype(np.float32) * 0.2)
        pose = torch.from_numpy(rng.normal(size=(b, 4)).astype(np.float32) * 0.3)
        size = torch.from_numpy(rng.uniform(0.05, 0.3, size=(b, 3)).astype(np.float32))
        out.append(Case("encoder", b, lambda p=pts: bundle.encode(p), reps))

        def step(x=x, t=t, cm=cm) -> Tensor:
            with torch.no_grad():
                return dp.eps(x, t, cm)

        out.append(Case("denoising step", b, step, reps * 3))
        if bundle.outcome is not None:
            out.append(Case("outcome", b, lambda z=z, q=q: bundle.predict_outcome(z, q), reps * 3))
        out.append(
            Case("collision", b, lambda z=z, p=pose, s=size: bundle.collision(z, p, s), reps * 3)
        )
    z1 = torch.from_numpy(rng.normal(size=(32, dz)).astype(np.float32))
    zT = torch.from_numpy(rng.normal(size=(32, dz)).astype(np.float32))

    def request() -> tuple[Tensor, Tensor]:
        gens = [torch.Generator().manual_seed(i) for i in range(32)]
        return bundle.sample_trajectories(
            "bidirectional", z1, zT, gens, steps=steps, sampler="ddim"
        )

    out.append(Case(f"request (32, DDIM-{steps})", 32, request, max(3, reps // 2)))
    return out


def _flops(run: Callable[[], Any]) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter, torch.no_grad():
        run()
    return float(counter.get_total_flops())


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def component_figures(
    bundle: ModelBundle, ceiling_gflops: float, reps: int = 10, steps: int = 10
) -> list[dict[str, Any]]:
    """One row per case: median ms, executed FLOPs, GFLOP/s and share of the ceiling on each
    backend, the speedup, and the largest |reference - fast| of the outputs."""
    previous = bundle.backend
    rows = []
    try:
        for case in cases(bundle, reps, steps):
            outs, flops, times = {}, {}, {b: [] for b in BACKENDS}
            for b in BACKENDS:
                bundle.set_backend(b)
                outs[b] = _tensors(case.run())  # warm: builds the fast forms, oneDNN kernels
                flops[b] = _flops(case.run)
            for rep in range(case.reps):
                # alternate which backend goes first: the second of a pair runs on warmer caches
                for b in BACKENDS if rep % 2 == 0 else BACKENDS[::-1]:
                    bundle.set_backend(b)
                    _sync(bundle.device)
                    t0 = time.perf_counter()
                    case.run()
                    _sync(bundle.device)
                    times[b].append(time.perf_counter() - t0)
            diff = max(
                float((r.float() - f.float()).abs().max())
                for r, f in zip(outs["reference"], outs["fast"], strict=True)
            )
            row: dict[str, Any] = {"component": case.component, "batch": case.batch}
            for b in BACKENDS:
                ms = float(np.median(times[b])) * 1e3
                gflops = flops[b] / (ms / 1e3) / 1e9
                row[b] = {
                    "ms": ms,
                    "flops": flops[b],
                    "gflops": gflops,
                    "share_of_ceiling": gflops / ceiling_gflops,
                }
            # the same function at the reference's FLOP count: what the fast form's time is
            # worth in the reference's arithmetic (it does less of it at short horizons)
            row["fast"]["reference_flops_share"] = (
                flops["reference"] / (row["fast"]["ms"] / 1e3) / 1e9 / ceiling_gflops
            )
            row["speedup"] = row["reference"]["ms"] / row["fast"]["ms"]
            row["max_abs_diff"] = diff
            rows.append(row)
    finally:
        bundle.set_backend(previous)
    return rows


def format_components(rows: list[dict[str, Any]], ceiling: float) -> list[str]:
    lines = [
        f"models in process, reference vs fast backend (medians; matmul ceiling {ceiling:.1f} "
        "GFLOP/s; % = executed FLOPs / time / ceiling; ref-% = the reference's FLOPs / fast time)"
    ]
    head = (
        f"{'component':22s} {'batch':>5s} {'ref ms':>9s} {'fast ms':>9s} {'speedup':>7s} "
        f"{'ref %':>6s} {'fast %':>6s} {'ref-%':>6s} {'ref MFLOP':>10s} {'fast MFLOP':>10s} "
        f"{'max|diff|':>9s}"
    )
    lines += [head, "-" * len(head)]
    for r in rows:
        ref, fast = r["reference"], r["fast"]
        lines.append(
            f"{r['component']:22s} {r['batch']:5d} {ref['ms']:9.2f} {fast['ms']:9.2f} "
            f"{r['speedup']:6.2f}x {100 * ref['share_of_ceiling']:5.1f}% "
            f"{100 * fast['share_of_ceiling']:5.1f}% {100 * fast['reference_flops_share']:5.1f}% "
            f"{ref['flops'] / 1e6:10.1f} {fast['flops'] / 1e6:10.1f} {r['max_abs_diff']:9.1e}"
        )
    return lines
