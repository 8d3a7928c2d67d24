"""Stage `collision`: the pairwise collision model (object latent x box obstacle) on the
dataset's collision split, obstacles read in the door frame its frame head predicts.

The frame head learns from the trajectories' hinge labels, or, for a collision-only dataset
(`dimsam collect --collision-only`: no trajectories), from those the collision samples carry.
Labels made at trajectory states (`dimsam collect --collision-at-states`) are also shown at
DiffPush's renderings of those states (`rendered_latents`): the planner asks the model about
states DiffPush samples, latents the encoder never made, and a model trained on encoded
latents alone false-alarmed on them (docs/decisions/0027-collision-on-rendered-states.md).
A rendering's door frame is read from its trajectory's encoded z_1, as the planner reads a
predicted state's from the observed state it came from (the hinge does not move); the
door-frame head learns from encoded latents only.

Reported: the labels of 20 % of the training split held back (training assets), and when the
dataset has a held-out split with collision labels, those (held-out assets); each overall and
per obstacle kind (door_sweep, around, cavity, reach), at encoded latents and, where there
are labels at states, at rendered ones.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm

from services.models.checkpoint import sha256_file
from services.models.classifiers import DoorClassifiers, door_guidance, door_labels
from services.models.collision import PairwiseCollision
from services.models.diffpush import DiffPush
from services.training.config import CollisionStageConfig
from services.training.context import StageContext
from services.training.data import (
    COLLISION_KINDS,
    CollisionData,
    TrajectoryData,
    data_manifest_sha256,
    load_collision,
)
from services.training.frame_heads import fit_frame_head
from services.training.loop import pick_device, to_tensor


def run(ctx: StageContext, cfg: CollisionStageConfig) -> dict:
    # a collision-only dataset has no trajectories: the frame head then reads the labels'
    return train_collision(ctx, cfg, ctx.latents() if len(ctx.data) else None)


def auroc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Rank-based AUROC (Mann-Whitney U), ties averaged."""
    scores, labels = np.asarray(scores, float), np.asarray(labels).astype(bool)
    npos, nneg = labels.sum(), (~labels).sum()
    if npos == 0 or nneg == 0:
        return float("nan")
    order = scores.argsort()
    ranks = np.empty(len(scores))
    s = scores[order]
    i = 0
    while i < len(s):
        j = i
        while j + 1 < len(s) and s[j + 1] == s[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return float((ranks[labels].sum() - npos * (npos + 1) / 2) / (npos * nneg))


def classification_metrics(p: np.ndarray, y: np.ndarray) -> dict:
    """Accuracy, precision and recall at P > 0.5, AUROC, count and positive rate."""
    y = np.asarray(y) > 0.5
    pred = np.asarray(p) > 0.5
    tp = int((pred & y).sum())
    return {
        "accuracy": float((pred == y).mean()) if len(y) else float("nan"),
        "auroc": auroc(p, y),
        "precision": tp / int(pred.sum()) if pred.any() else float("nan"),
        "recall": tp / int(y.sum()) if y.any() else float("nan"),
        "n": int(len(y)),
        "positive_rate": float(y.mean()) if len(y) else float("nan"),
    }


def report_by_kind(p: np.ndarray, y: np.ndarray, kind: np.ndarray) -> dict:
    """`classification_metrics` of all labels ("all") and of each obstacle kind present."""
    res = {"all": classification_metrics(p, y)}
    for i, name in enumerate(COLLISION_KINDS):
        if (kind == i).any():
            res[name] = classification_metrics(p[kind == i], y[kind == i])
    return res


@torch.no_grad()
def predict(
    model: PairwiseCollision,
    z: Tensor,
    cd: CollisionData,
    batch: int = 4096,
    frame: Tensor | None = None,
) -> np.ndarray:
    """P(collision) of every label of `cd`, its clouds' latents `z` [M, d_z] (`frame`: the
    latents the door frame is read from, default z)."""
    dev = z.device
    P = to_tensor(np.concatenate([cd.obstacle_pos, cd.obstacle_yaw[:, None]], -1), dev)
    S = to_tensor(cd.obstacle_size, dev)
    f = z if frame is None else frame
    out = [
        model(z[i : i + batch], P[i : i + batch], S[i : i + batch], f[i : i + batch])
        for i in range(0, len(z), batch)
    ]
    return torch.cat(out).cpu().numpy() if out else np.zeros(0, np.float32)


def _rows(cd: CollisionData, rows: np.ndarray) -> CollisionData:
    return CollisionData(
        clouds=cd.clouds[rows],
        angles=cd.angles[rows],
        object_pose=cd.object_pose[rows],
        obstacle_pos=cd.obstacle_pos[rows],
        obstacle_yaw=cd.obstacle_yaw[rows],
        obstacle_size=cd.obstacle_size[rows],
        label=cd.label[rows],
        kind=(cd.kind if cd.kind is not None else np.zeros(len(cd), np.int64))[rows],
    )


def rendered_report(
    model: PairwiseCollision,
    cd: CollisionData,
    rend: tuple[np.ndarray, np.ndarray, np.ndarray],
    z_encoded: Tensor,
) -> dict:
    """`report_by_kind` of the labels at states at their renderings (one per strength and
    draw, located by their trajectory's observed z_1) and at their encoded latents (once
    each), side by side."""
    rows, zr, fr = rend
    dev = z_encoded.device
    once = np.unique(rows)
    res = {}
    for name, r, z, f in (
        ("rendered", rows, to_tensor(zr, dev), to_tensor(fr, dev)),
        ("encoded", once, z_encoded[to_tensor(once, dev)], None),
    ):
        sub = _rows(cd, r)
        p = predict(model, z, sub, frame=f)
        res[name] = report_by_kind(p, sub.label, sub.kind)  # type: ignore[arg-type]
    return res


def collision_latents(ctx: StageContext, split: str, cd: CollisionData) -> np.ndarray:
    """The frozen encoder's latents of a split's collision clouds, cached in the work dir."""
    key = f"collision_{split}_{data_manifest_sha256(ctx.data_dir, split)[:12]}"
    return ctx.cached_latents(key, cd.clouds)


RENDER_BATCH = 256  # trajectories rendered per DiffPush call
RENDER_GOALS = ("fully_closed", "fully_open")  # what a rendering is guided towards


@torch.no_grad()
def rendered_latents(
    ctx: StageContext, cfg: CollisionStageConfig, split: str, cd: CollisionData
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """DiffPush's renderings of the states labels were made at: (rows [K] into `cd`, their
    latents [K, d_z], and the encoded z_1 of each one's trajectory [K, d_z], the observed
    state its door frame is read from, as the planner reads a predicted state's).

    Each trajectory of the split is noised to each `collision_render_strengths` fraction of
    the schedule and denoised forward from its encoded z_1 (DDIM, `collision_render_steps`;
    `DiffPush.sample`'s `init`): drawn as a push from the observed state is, but near the
    states the trajectory passed through, whose labels the renderings keep. One ending in a
    RENDER_GOALS predicate is guided towards it (`collision_render_guidance`), as the
    planner's conditional pushes are, and its labels at the last state are also shown at the
    z_T of `collision_render_goal_draws` guided draws from its z_1 alone. None when there
    are no labels at states or no strengths. Cached in the work dir by data, encoder,
    DiffPush, door classifiers and settings."""
    if not cfg.collision_render_strengths or cd.traj_slot is None:
        return None
    tdata, tz = ctx.latents(split)
    if tdata.slot is None or not len(tdata):
        raise ValueError(f"{split}: collision labels name trajectory states, but no trajectories")
    dp_dir, door_dir = ctx.out / "diffpush", ctx.out / "door_classifiers"
    # the predicate each trajectory's last state satisfies, if any (guided renderings)
    goal = np.full(len(tdata), -1)
    if cfg.collision_render_guidance > 0:
        ends = door_labels(torch.from_numpy(tdata.angles[:, -1]), RENDER_GOALS).numpy()
        for gi in range(len(RENDER_GOALS)):
            goal[ends[:, gi] > 0.5] = gi
        if (goal >= 0).any() and not (door_dir / "model.safetensors").exists():
            raise FileNotFoundError(
                f"guided renderings need the door classifiers ({door_dir}; `dimsam train "
                "classifiers`), or collision_render_guidance = 0"
            )
    settings = [
        list(cfg.collision_render_strengths),
        cfg.collision_render_steps,
        cfg.collision_render_guidance,
        cfg.collision_render_goal_draws,
        cfg.seed,
        "frame: z_1",
    ]
    shas = [sha256_file(d / "model.safetensors") for d in (dp_dir, door_dir) if d.exists()]
    key = hashlib.sha256(
        json.dumps(
            [
                data_manifest_sha256(ctx.data_dir, split),
                sha256_file(ctx.out / "encoder" / "model.safetensors"),
                shas,
                settings,
            ]
        ).encode()
    ).hexdigest()[:16]
    cache = ctx.work / "cache" / f"rendered_{split}_{key}.npz"
    if cache.exists():
        with np.load(cache) as f:
            return f["rows"], f["z"], f["frame"]
    row_of = {int(s): i for i, s in enumerate(tdata.slot)}
    idx = np.flatnonzero(cd.traj_slot >= 0)
    missing = sorted({int(s) for s in cd.traj_slot[idx]} - set(row_of))
    if missing:
        raise ValueError(f"{split}: labels name trajectory slots with no trajectory: {missing[:5]}")
    traj = np.array([row_of[int(s)] for s in cd.traj_slot[idx]])
    step = cd.traj_step[idx]  # type: ignore[index]
    dev = pick_device()
    dp = DiffPush.from_pretrained(dp_dir, dev)
    door = DoorClassifiers.from_pretrained(door_dir, dev) if (goal >= 0).any() else None
    Z, Q = to_tensor(tz, dev), to_tensor(tdata.q, dev)
    scale = cfg.collision_render_guidance

    def draw(which: np.ndarray, seed0: int, gi: int, strength: float | None) -> np.ndarray:
        """DiffPush's samples [len(which), T, d_z] of trajectories `which` from their z_1,
        row i seeded seed0 + i; guided towards RENDER_GOALS[gi] (gi >= 0); near the
        trajectory (`init`) at `strength`, or from z_1 alone (None)."""
        guide = None if gi < 0 else door_guidance(dp, door, [(RENDER_GOALS[gi], scale)])  # type: ignore[arg-type]
        zs = []
        for a in range(0, len(which), RENDER_BATCH):
            t = to_tensor(which[a : a + RENDER_BATCH], dev)
            gens = [torch.Generator().manual_seed(seed0 + int(i)) for i in t]
            near = {} if strength is None else {"init": (Z[t], Q[t]), "strength": strength}
            z, _ = dp.sample("guided" if guide is not None else "forward", Z[t, 0], None, gens,
                             steps=cfg.collision_render_steps, sampler="ddim", guidance=guide,
                             **near)  # fmt: skip
            zs.append(z.cpu().numpy())
        return np.concatenate(zs) if zs else np.zeros((0, *tz.shape[1:]), np.float32)

    rows, out, frames = [], [], []
    for si, strength in enumerate(tqdm(cfg.collision_render_strengths, f"render {split}",
                                       disable=not cfg.progress)):  # fmt: skip
        zr = np.zeros(tz.shape, np.float32)
        for gi in np.unique(goal):  # one guidance per DiffPush call
            which = np.flatnonzero(goal == gi)
            zr[which] = draw(which, cfg.seed * 1_000_003 + si * 100_003, int(gi), float(strength))
        rows.append(idx)
        out.append(zr[traj, step])
        frames.append(tz[traj, 0])
    # labels at the last state of pushes ending in a goal, at the z_T of guided draws
    last = np.flatnonzero((step == tdata.angles.shape[1] - 1) & (goal[traj] >= 0))
    for k in range(cfg.collision_render_goal_draws if len(last) else 0):
        zt = np.zeros((len(tdata), tz.shape[-1]), np.float32)
        for gi in np.unique(goal[traj[last]]):
            which = np.flatnonzero(goal == gi)
            zt[which] = draw(which, cfg.seed * 1_000_003 + (k + 1) * 7_919_993, int(gi), None)[
                :, -1
            ]
        rows.append(idx[last])
        out.append(zt[traj[last]])
        frames.append(tz[traj[last], 0])
    res = (
        np.concatenate(rows),
        np.concatenate(out).astype(np.float32),
        np.concatenate(frames).astype(np.float32),
    )
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_suffix(".tmp.npz")
    np.savez(tmp, rows=res[0], z=res[1], frame=res[2])
    tmp.replace(cache)
    return res


def _frame_labels(cd: CollisionData) -> TrajectoryData:
    """The collision samples as one-step "trajectories", for the frame head's hinge labels."""
    m = len(cd)
    return TrajectoryData(
        clouds=np.zeros((m, 1, 0, 3), np.float32),  # the head reads latents only
        full_clouds=np.zeros((m, 1, 0, 3), np.float32),
        angles=cd.angles[:, None],
        q=np.zeros((m, 1, 3), np.float32),
        object_pose=cd.object_pose,
        asset_index=np.zeros(m, np.int64),
        traj_seed=np.zeros(m, np.int64),
        direction=np.zeros(m, np.int64),
        hinge_origin=cd.hinge_origin,
        hinge_basis=cd.hinge_basis,
    )


def train_collision(
    ctx: StageContext,
    cfg: CollisionStageConfig,
    traj: tuple[TrajectoryData, np.ndarray] | None,
) -> dict:
    """`traj`: the trajectory split and its latents, whose hinge labels the door-frame head
    learns from; None (no trajectories) uses the hinge labels of the collision samples."""
    dev = pick_device()
    torch.manual_seed(cfg.seed + 3)
    model = PairwiseCollision(cfg.configs(ctx.dims)["collision"]).to(dev)
    cd = load_collision(ctx.data_dir, "train")
    if cd is None:
        raise FileNotFoundError(f"no collision_*.npz under {ctx.data_dir / 'train'}")
    # rows [R] into cd: every label at its encoded latent, then labels at states rendered
    rows = np.arange(len(cd))
    Ze = collision_latents(ctx, "train", cd)
    Zn, Fn = Ze, Ze  # latents, and those their door frame is read from
    rend = rendered_latents(ctx, cfg, "train", cd)
    if rend is not None:
        rows = np.concatenate([rows, rend[0]])
        Zn, Fn = np.concatenate([Ze, rend[1]]), np.concatenate([Ze, rend[2]])
    rendered = np.arange(len(rows)) >= len(cd)
    Z, F = to_tensor(Zn, dev), to_tensor(Fn, dev)
    P = to_tensor(np.concatenate([cd.obstacle_pos, cd.obstacle_yaw[:, None]], -1)[rows], dev)
    S, Y = to_tensor(cd.obstacle_size[rows], dev), to_tensor(cd.label[rows], dev)
    frame_m = None
    if model.frame_head is not None:
        # the head reads observations only (a rendered state is located by its z_1); with
        # labels at states the collision samples' hinge labels are the ones it serves
        use_labels = rend is not None and cd.has_frames
        if not use_labels and traj is not None and len(traj[0]):
            tdata, tz = traj
        elif cd.has_frames:
            tdata, tz = _frame_labels(cd), Ze[:, None]
            use_labels = True
        else:
            raise ValueError(
                "the door-frame head needs hinge labels: the dataset has no trajectories and "
                "its collision samples none (collected before they recorded them)"
            )
        frame_m = fit_frame_head(
            ctx, cfg, "collision_frame", model.frame_head, tdata, to_tensor(tz, dev)
        )
        if use_labels:
            frame_m["labels"] = "collision samples"
    rng = np.random.default_rng(cfg.seed)
    perm = rng.permutation(len(cd))
    nval = max(1, len(cd) // 5)
    # a label's renderings go where the label goes: none of a held-back label is trained on
    held = np.isin(rows, perm[:nval])
    va, tr = to_tensor(np.flatnonzero(held), dev), to_tensor(np.flatnonzero(~held), dev)
    model.z_mean.copy_(Z[tr].mean(0))
    model.z_std.copy_(Z[tr].std(0).clamp_min(1e-3))
    with torch.no_grad():
        Pm = model.obstacle_coordinates(Z[tr], P[tr], F[tr])
    model.pos_mean.copy_(Pm[:, :3].mean(0))
    model.pos_std.copy_(Pm[:, :3].std(0).clamp_min(1e-3))
    model.size_mean.copy_(S[tr].mean(0))
    model.size_std.copy_(S[tr].std(0).clamp_min(1e-3))
    pos_w = (Y[tr] == 0).sum() / (Y[tr] == 1).sum().clamp_min(1)

    def loss_fn(g: torch.Generator) -> Tensor:
        idx = tr[torch.randint(0, len(tr), (cfg.batch,), generator=g).to(dev)]
        lg = model.logits(Z[idx], P[idx], S[idx], F[idx])
        return nn.functional.binary_cross_entropy_with_logits(
            lg, Y[idx], pos_weight=pos_w.clamp(0.2, 5.0)
        )

    m = ctx.fit(
        "collision",
        model,
        loss_fn,
        cfg.collision_steps,
        lr=1e-3,
        seed=cfg.seed + 3,
        weight_decay=1e-4,
    )
    with torch.no_grad():
        p = model(Z[va], P[va], S[va], F[va]).cpu().numpy()
    vi = np.flatnonzero(held)
    y = cd.label[rows[vi]]
    kind = cd.kind if cd.kind is not None else np.zeros(len(cd), np.int64)
    enc = ~rendered[vi]
    val = classification_metrics(p[enc], y[enc])
    m["val"] = {k: val[k] for k in ("accuracy", "auroc", "n", "positive_rate")}
    m["val_by_kind"] = report_by_kind(p[enc], y[enc], kind[rows[vi]][enc])
    if rend is not None:
        m["val_rendered_by_kind"] = report_by_kind(p[~enc], y[~enc], kind[rows[vi]][~enc])
    hd = load_collision(ctx.data_dir, "heldout") if ctx.has_heldout else None
    if hd is not None and len(hd):
        zh = to_tensor(collision_latents(ctx, "heldout", hd), dev)
        hk = hd.kind if hd.kind is not None else np.zeros(len(hd), np.int64)
        m["heldout_assets"] = report_by_kind(predict(model, zh, hd), hd.label, hk)
        hr = rendered_latents(ctx, cfg, "heldout", hd)
        if hr is not None:
            m["heldout_states"] = rendered_report(model, hd, hr, zh)
    if frame_m is not None:
        m["frame_head"] = frame_m
    model.save_pretrained(ctx.out / "collision", extra={"metrics": m})
    return m
