"""Stage `outcome`: the push-outcome model (z_1, q -> final door angle) on the scripted
pushes plus executed DiffPush samples (`dimsam rollouts`), and what ranking candidates by
its prediction buys."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from services.models.door_frame import frame_features, orthonormal_frame, to_door
from services.models.outcome import PushOutcome
from services.training.config import ROLLOUTS_DIR, OutcomeStageConfig
from services.training.context import StageContext
from services.training.data import RolloutData, load_rollouts, rollouts_sha256
from services.training.frame_heads import door_coordinates, fit_frame_head
from services.training.loop import pick_device, to_tensor, without_loss_curve


def rollout_rows(
    ctx: StageContext, d: Path, dev: torch.device
) -> tuple[RolloutData, Tensor, Tensor, Tensor]:
    """(rollouts, z_1 [R, d_z], door-frame q [R, T, 3] in the labelled frame, final [R])."""
    ro = load_rollouts(d)
    key = f"rollouts_{rollouts_sha256(d)[:12]}"
    ze = to_tensor(ctx.cached_latents(key, ro.cloud1), dev)
    ep = torch.from_numpy(ro.episode).to(dev)
    frame = orthonormal_frame(
        frame_features(to_tensor(ro.hinge_origin, dev)[ep], to_tensor(ro.hinge_basis, dev)[ep])
    )
    return ro, ze[ep], to_door(to_tensor(ro.q, dev), frame), to_tensor(ro.final_angle, dev)


@torch.no_grad()
def outcome_metrics(model: PushOutcome, ro: RolloutData, z1: Tensor, q_world: Tensor) -> dict:
    """Prediction error of executed outcomes, and what ranking candidates by it buys: per
    episode, the bidirectional candidate whose predicted outcome is nearest its target angle
    against the first candidate and the best one in hindsight (the tables' use)."""
    mu, std = model(z1, q_world)
    mu, std = mu.cpu().numpy(), std.cpu().numpy()
    final = ro.final_angle
    err = np.abs(mu - final)
    res: dict[str, Any] = {
        "n": len(final),
        "mae_rad": float(err.mean()),
        "median_ae_rad": float(np.median(err)),
        "within_1std": float(np.mean(err < std)),
    }
    target = ro.thetaT
    first, picked, oracle = [], [], []
    for e in np.unique(ro.episode):
        rows = np.flatnonzero((ro.episode == e) & (ro.mode == 0))
        if len(rows) < 2:
            continue
        real = np.abs(final[rows] - target[e])
        first.append(real[0])
        picked.append(real[np.argmin(np.abs(mu[rows] - target[e]))])
        oracle.append(real.min())
    if first:
        res["bidirectional_selection"] = {
            "episodes": len(first),
            "first_candidate_err_rad": float(np.mean(first)),
            "picked_by_outcome_err_rad": float(np.mean(picked)),
            "best_in_hindsight_err_rad": float(np.mean(oracle)),
        }
    return res


def run(ctx: StageContext, cfg: OutcomeStageConfig) -> dict:
    """PushOutcome on the scripted pushes plus executed DiffPush samples (`dimsam rollouts`,
    the directories cfg.outcome_rollouts under the data dir); 10 % of each directory's
    episodes are held back, and rollouts on held-out assets (when present) measure it."""
    data, z = ctx.latents()
    dev = pick_device()
    dims = ctx.dims
    torch.manual_seed(cfg.seed + 7)
    model = PushOutcome(cfg.configs(dims)["outcome"]).to(dev)
    rdirs = [ctx.data_dir / d for d in cfg.outcome_rollouts]
    for rdir in rdirs:
        if not (rdir / "manifest.json").exists():
            raise FileNotFoundError(
                f"{rdir} has no rollouts: run `dimsam rollouts --checkpoint {ctx.out} --out "
                f"{rdir}` first"
            )
    Z = to_tensor(z, dev)
    frame_m = None
    if model.frame_head is not None:
        frame_m = fit_frame_head(ctx, cfg, "outcome_frame", model.frame_head, data, Z)
    T1 = dims.horizon - 1
    # scripted pushes: z_1 and q in the labelled door frame, executed final angle
    if data.final_angle is None:
        raise ValueError("the outcome stage needs the dataset's final_angle (re-run collect)")
    door = model.frame_head is not None
    zs = Z[:, 0]
    qw = to_tensor(data.q, dev)
    qs = (door_coordinates(data, qw) if door else qw)[:, :T1]
    parts_z, parts_q, parts_f = [zs], [qs], [to_tensor(data.final_angle, dev)]
    held: list[tuple[str, RolloutData, Tensor]] = []
    for rdir in rdirs:
        ro, zr, qr, fr = rollout_rows(ctx, rdir, dev)
        qr = (qr if door else to_tensor(ro.q, dev))[:, :T1]
        # hold back whole episodes: validation candidates share no initial cloud with training
        n_ep = len(ro.theta1)
        val_ep = np.random.default_rng(cfg.seed).permutation(n_ep)[: max(1, n_ep // 10)]
        is_val = torch.isin(torch.from_numpy(ro.episode), torch.from_numpy(val_ep)).to(dev)
        parts_z.append(zr[~is_val])
        parts_q.append(qr[~is_val])
        parts_f.append(fr[~is_val])
        held.append((rdir.name, subset(ro, is_val.cpu().numpy()), zr[is_val]))
    Zt, Qt, Ft = torch.cat(parts_z), torch.cat(parts_q), torch.cat(parts_f)
    model.z_mean.copy_(Zt.mean(0))
    model.z_std.copy_(Zt.std(0).clamp_min(1e-3))
    model.q_mean.copy_(Qt.reshape(-1, Qt.shape[-1]).mean(0))
    model.q_std.copy_(Qt.reshape(-1, Qt.shape[-1]).std(0).clamp_min(1e-3))
    n = len(Zt)

    def loss_fn(g: torch.Generator) -> Tensor:
        idx = torch.randint(0, n, (256,), generator=g).to(dev)
        return model.loss(Zt[idx], Qt[idx], Ft[idx])

    ro_sha = {d.name: rollouts_sha256(d) for d in rdirs}
    m = ctx.fit(
        "outcome",
        model,
        loss_fn,
        cfg.outcome_steps,
        # other rollouts are other training data: a finished run on them must not resume
        state_key=hashlib.sha256(json.dumps(ro_sha, sort_keys=True).encode()).hexdigest()[:12],
        lr=1e-3,
        seed=cfg.seed + 7,
        weight_decay=1e-4,
    )
    m = without_loss_curve(m)
    m["train_rows"] = {"scripted": len(zs), "rollouts": int(n - len(zs))}
    m["rollouts_sha256"] = ro_sha
    model.eval()
    # metrics on world q through the model's own predicted frame, as it is used
    m["val"] = {
        name: outcome_metrics(model, sub, zv, to_tensor(sub.q, dev)) for name, sub, zv in held
    }
    hdir = ctx.data_dir / f"{ROLLOUTS_DIR}_heldout"
    if (hdir / "manifest.json").exists():
        rh, zh, _, _ = rollout_rows(ctx, hdir, dev)
        m["heldout_assets"] = outcome_metrics(model, rh, zh, to_tensor(rh.q, dev))
    if frame_m is not None:
        m["frame_head"] = frame_m
    model.save_pretrained(ctx.out / "outcome", extra={"metrics": m})
    return m


def subset(ro: RolloutData, rows: np.ndarray) -> RolloutData:
    """The rollouts under a row mask (episode arrays kept whole, so indices stay valid)."""
    return dataclasses.replace(
        ro,
        episode=ro.episode[rows],
        mode=ro.mode[rows],
        goal=ro.goal[rows],
        q=ro.q[rows],
        final_angle=ro.final_angle[rows],
    )
