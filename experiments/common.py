"""Shared pieces of the paper-table harnesses: episodes on held-out assets, observation,
sampling with each method, execution in PyBullet, summary statistics and plots."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from services.models.bundle import ModelBundle
from services.models.mirror import reflect_x
from sim.perception.clearance import SURFACE_POINTS, cloud_clearance, rank_by_clearance


@dataclass
class Episode:
    index: int
    asset: Any  # sim.objects.urdf_asset.ArticulatedAsset
    pose: np.ndarray
    theta1: float
    thetaT: float
    view1: int
    viewT: int


def load_assets(asset_paths: list[str] | None, n_heldout: int | None = None) -> list[Any]:
    if asset_paths:
        from sim.objects.urdf_asset import load_urdf_asset

        return [load_urdf_asset(p) for p in asset_paths]
    from sim.objects.assets import get_assets

    return get_assets("heldout", n_heldout)


def make_episodes(assets: list[Any], n: int, seed: int, need_target: bool = True) -> list[Episode]:
    """Random pose, initial / target angles (the data collection's distribution) and views."""
    from sim.push.scripted import PushConfig, sample_angles
    from sim.scene import sample_object_pose
    from sim.world import get_world

    world = get_world()
    cfg = PushConfig()
    eps = []
    for i in range(n):
        rng = np.random.default_rng(np.random.SeedSequence([seed, i, 0xE7A]))
        asset = assets[i % len(assets)]
        la = world.activate(asset, np.array([0, 0, 0, 0, 0, 0, 1.0]), 0.0)
        pose = sample_object_pose(la, rng)
        tmax = min(asset.theta_max, cfg.max_angle)
        if need_target:
            _, t1, tT = sample_angles(rng, cfg, asset.theta_max)
        else:
            t1, tT = float(rng.uniform(0.0, tmax)), float("nan")
        v1, vT = (int(x) for x in rng.integers(0, 2**31, 2))
        eps.append(Episode(i, asset, pose, float(t1), float(tT), v1, vT))
    return eps


def hinge_frame(ep: Episode) -> tuple[np.ndarray, np.ndarray]:
    """True closed-door frame (origin, basis columns e_r, e_v, axis) of an episode's object."""
    from sim.world import get_world

    world = get_world()
    la = world.activate(ep.asset, ep.pose, 0.0)
    return world.door_basis(la)


# a cloud with fewer points than this on the door panel does not show the door: its angle
# is read from the body alone (session 10: 45 of 600 held-out initial clouds, read 0.109 rad
# off on average against 0.019-0.021 with 30 or more door points)
DOOR_VISIBLE_POINTS = 10


def door_points(ep: Episode, cloud: np.ndarray, theta: float) -> int:
    """How many points of `cloud` [N, 3] lie on the episode's door panel with the door at
    `theta`: between its inner and outer faces (1 cm margin) and inside its extent.
    Simulator truth, a diagnostic the robot does not have."""
    from sim.push.scripted import door_extent, door_faces
    from sim.world import get_world

    world = get_world()
    la = world.activate(ep.asset, ep.pose, theta)
    length, h_min, h_max = door_extent(la)
    inner, outer = door_faces(la)  # a thick door's outer face lies 4-6 cm off its plane
    origin, basis = world.door_basis(la)  # the door's current frame
    r, v, h = ((np.asarray(cloud, dtype=np.float64) - origin) @ basis).T
    slab = (v > inner - 0.01) & (v < outer + 0.01)
    on = (r > 0.02) & (r < length) & (h > h_min) & (h < h_max) & slab
    return int(on.sum())


def frame_report(bundle: ModelBundle, eps: list[Episode], z1, zT) -> dict[str, float] | None:
    """Errors of DiffPush's door-frame estimate against the simulator's, when it has one."""
    from services.models.door_frame import frame_errors

    dp = bundle.diffpush
    if getattr(dp, "frame_head", None) is None:
        return None
    truth = [hinge_frame(e) for e in eps]
    o = torch.from_numpy(np.stack([t[0] for t in truth])).float()
    b = torch.from_numpy(np.stack([t[1] for t in truth])).float()
    with torch.no_grad():
        return frame_errors(dp.predict_frame(z1, zT), o, b)


def observe_cloud(ep: Episode, theta: float, view: int, n_points: int) -> np.ndarray:
    from sim.perception.observe import observe

    return observe(ep.asset, ep.pose, theta, viewpoint=view, n_points=n_points, seed=view)


# offset of a second view's seed from the first's: another camera pose and its own noise
SECOND_VIEW = 104_729


def second_view(
    bundle: ModelBundle, eps: list[Episode], thetas: list[float], views: list[int]
) -> tuple[torch.Tensor, np.ndarray]:
    """(latents, clouds) of each episode's door at `thetas` from a second viewpoint, drawn
    from its first view's seed (another camera pose and its own sensor noise)."""
    n = bundle.dims.n_points
    c = np.stack(
        [
            observe_cloud(e, t, int(v + SECOND_VIEW) % (2**31), n)
            for e, t, v in zip(eps, thetas, views, strict=True)
        ]
    )
    return bundle.encode(torch.from_numpy(c)), c


def observe_episodes(bundle: ModelBundle, eps: list[Episode], target: bool = True) -> dict:
    """Partial clouds of the initial (and target) states and their latents."""
    n = bundle.dims.n_points
    c1 = np.stack([observe_cloud(e, e.theta1, e.view1, n) for e in eps])
    out: dict[str, Any] = {"cloud1": c1, "z1": bundle.encode(torch.from_numpy(c1))}
    if target:
        cT = np.stack([observe_cloud(e, e.thetaT, e.viewT, n) for e in eps])
        out.update(cloudT=cT, zT=bundle.encode(torch.from_numpy(cT)))
    return out


def resolve_selection(bundle: ModelBundle, select: str, choices: dict, fallback: str) -> str:
    """'auto' -> "outcome" when the bundle has a push-outcome model, else `fallback`; checks
    that the selection exists and that outcome selection has its model."""
    if select == "auto":
        select = "outcome" if bundle.outcome is not None else fallback
    if select not in choices:
        raise ValueError(f"select must be auto or one of {sorted(choices)}, got {select!r}")
    if select == "outcome" and bundle.outcome is None:
        raise ValueError("--select outcome needs a checkpoint with a push-outcome model")
    return select


def rank_clear_starts(
    q: torch.Tensor,
    cloud: np.ndarray,
    score: np.ndarray | None = None,
    surface: np.ndarray | None = None,
) -> np.ndarray:
    """Candidates q [k, T, 3] in order of preference [k]: those whose pre-contact waypoint
    q_1 is clear of the observed initial cloud first (the paper checks the initial state
    against the partial cloud), by `score` (default: seed order); then the others, most
    clearance first. `surface` [P, 3]: the initial state's decoded complete surface
    (`decoded_surfaces`); clear starts that also keep off it go first
    (sim.perception.clearance.rank_by_clearance, the demo's rule too)."""
    q1 = q[:, 0].detach().cpu().numpy()
    sc = None if surface is None else cloud_clearance(q1, surface)
    return rank_by_clearance(cloud_clearance(q1, cloud), score, sc)


def pick_clear_start(
    q: torch.Tensor,
    cloud: np.ndarray,
    score: np.ndarray | None = None,
    surface: np.ndarray | None = None,
) -> int:
    """The candidate to execute: the first of rank_clear_starts."""
    return int(rank_clear_starts(q, cloud, score, surface)[0])


def start_surfaces(
    bundle: ModelBundle, branches: list[Branch], spec: SamplingSpec
) -> np.ndarray | None:
    """The decoded surfaces of the observed initial latents (branches[0].z1) when
    spec.surface_check, else None."""
    return decoded_surfaces(bundle, branches[0].z1) if spec.surface_check else None


# the decoder's noise seeds of the start test's surfaces
SURFACE_SEED = 0x5EED_D0C


def decoded_surfaces(bundle: ModelBundle, z: torch.Tensor) -> np.ndarray:
    """The complete surface [n, SURFACE_POINTS, 3] the decoder reconstructs from each latent
    of z [n, d_z]: what the start test checks beside the partial cloud. Row i's decoder
    noise is seeded by i alone: reproducible, and apart from the sampling generators."""
    g = [torch.Generator().manual_seed(SURFACE_SEED + i) for i in range(len(z))]
    with torch.no_grad():
        return bundle.decode(z, SURFACE_POINTS, g).cpu().numpy().astype(np.float64)


def execute(
    ep: Episode,
    q: np.ndarray,
    theta: float | None = None,
    executor: str = "tool",
    cloud: np.ndarray | None = None,
) -> dict[str, Any]:
    """Execute q_1..q_{T-1} from theta1 (or `theta`); returns final angle and diagnostics.
    `executor` "arm": the Panda executes them (experiments.arm_execution), planned around
    the observed `cloud` when given, and `q` may be candidates [k, T-1, 3] in order of
    preference (it executes the first it can plan); else the floating tool teleported to
    q_1."""
    from sim.push.execute import execute_waypoints

    start = ep.theta1 if theta is None else theta
    if executor == "arm":
        from experiments.arm_execution import execute_with_arm

        return execute_with_arm(ep.asset, ep.pose, start, q, seed=ep.index, cloud=cloud)
    r = execute_waypoints(ep.asset, ep.pose, start, np.asarray(q, dtype=np.float64))
    return {
        "final_angle": float(r.final_angle),
        "states": [float(s) for s in r.states],
        "contact": bool(r.contact),
        "blocked": bool(r.blocked),
        "max_penetration": float(r.max_penetration),
        "start_enclosed": bool(r.start_enclosed),
        "start_penetration": float(r.start_penetration),
        # teleported where no free-space move leads: behind a too-narrow gap, or with the
        # tool's centre inside the object (sim.push.execute.ExecutionResult.start_reachable)
        "start_reachable": bool(r.start_reachable),
    }


def execute_preferred(
    ep: Episode,
    qs: np.ndarray,
    order: np.ndarray,
    theta: float | None = None,
    executor: str = "tool",
    cloud: np.ndarray | None = None,
) -> tuple[dict[str, Any], int]:
    """Execute an episode's preferred candidate of qs [k, >=T-1, 3] (waypoints q_1..; `order`
    from rank_clear_starts, best first): the floating tool executes order[0]; the arm the
    first of order[:ARM_FALLBACKS] it can plan around the observed `cloud`. Returns the
    execution's row and the executed candidate (order[0] when the arm could plan none)."""
    first = int(order[0])
    if executor != "arm":
        return execute(ep, qs[first], theta, executor), first
    from experiments.arm_execution import ARM_FALLBACKS

    tried = np.asarray(order[:ARM_FALLBACKS], dtype=int)
    r = execute(ep, qs[tried], theta, executor, cloud=cloud)
    return r, first if r["arm_choice"] is None else int(tried[r["arm_choice"]])


def scripted_expert(
    ep: Episode, target: float, seed: int, horizon: int, executor: str = "tool"
) -> dict[str, Any] | None:
    """The data's scripted pusher (sim.push.scripted.plan_push, default PushConfig) fed the
    simulator's *true* door geometry and angle, pushing from ep.theta1 towards `target`; its
    q_1..q_{T-1} executed like a learned sample (`execute`). None when it refuses: it opens a
    handle-less door only from a gap the tool fits in with margin (`narrow_open_floor`; the
    default data demonstrate such openings from 0.12 rad only). A reference the robot does not
    have."""
    from sim.push.scripted import plan_push
    from sim.world import get_world

    world = get_world()
    la = world.activate(ep.asset, ep.pose, ep.theta1)
    rng = np.random.default_rng(np.random.SeedSequence([seed, ep.index, 0x5C1]))
    try:
        plan = plan_push(world, la, ep.theta1, target, rng)
    except ValueError:
        return None
    return execute(ep, plan.waypoints[: horizon - 1], executor=executor)


def gens(seed: int, n: int, offset: int = 0) -> list[torch.Generator]:
    return [torch.Generator().manual_seed(seed * 1_000_003 + offset + i) for i in range(n)]


def mean_se(x: list[float] | np.ndarray) -> tuple[float, float]:
    a = np.asarray(x, dtype=float)
    if len(a) == 0:
        return float("nan"), float("nan")
    return float(a.mean()), float(a.std(ddof=1) / math.sqrt(len(a))) if len(a) > 1 else 0.0


@dataclass(frozen=True)
class SamplingSpec:
    """How a harness draws DiffPush samples and picks the one it executes, the same for the
    open-loop push and every closed-loop retry."""

    sampler: str = "ddpm"
    steps: int | None = None  # None: the model's own number of diffusion steps
    candidates: int = 1  # samples per decision; `select` picks the executed one
    select: str = "auto"  # a key of the table's SELECTIONS (resolved before sampling)
    outcome_scale: float = 0.0  # push-outcome guidance on q (0: none)
    batch: int = 64  # rows per sampling call
    # also read every observation through the scene's mirror plane (`mirror_branch`): half
    # the candidates are drawn from the reflected latents, and every candidate's outcome is
    # predicted from both readings
    mirror: bool = False
    # prefer starts that also keep off the initial state's decoded complete surface
    # (pick_clear_start's `surface`), not only off the partial cloud. Table I's default; off
    # for Table II, whose opening starts must sit in a narrow gap near that surface
    surface_check: bool = False


@dataclass(frozen=True)
class Branch:
    """The latents a decision is drawn from and scored with: the observations as seen, or
    their reflection through the scene's mirror plane (`plane_x`, services/models/mirror.py),
    whose samples are reflected back before they are executed or scored."""

    z1: torch.Tensor  # [n, d_z] the initial state
    zT: torch.Tensor | None = None  # [n, d_z] the target state (bidirectional sampling)
    extra: torch.Tensor | None = None  # [n, (V,) d_z] other observations locating the frame
    views1: torch.Tensor | None = None  # [n, V', d_z] other views of the initial state
    plane_x: float | None = None  # set on a reflected branch

    def world(self, q: torch.Tensor) -> torch.Tensor:
        """Waypoints drawn in this branch as world waypoints (and, the reflection being its
        own inverse, world waypoints as this branch sees them)."""
        return q if self.plane_x is None else reflect_x(q, self.plane_x)


def check_views(views: int) -> None:
    """The harnesses' `views`: 1 (the paper's protocol) or 2."""
    if views not in (1, 2):
        raise ValueError(f"views must be 1 or 2, got {views}")


def mirror_branch(
    bundle: ModelBundle,
    cloud1: np.ndarray,
    cloudT: np.ndarray | None = None,
    extra: list[np.ndarray] | None = None,
    views1: list[np.ndarray] | None = None,
) -> Branch:
    """The reflected branch of observations given as clouds (cloud1 / cloudT [n, N, 3];
    `extra` and `views1`: lists of [n, N, 3], stacked like Branch's fields)."""
    plane = bundle.mirror_plane_x
    if plane is None:
        raise ValueError("--mirror needs a checkpoint whose encoder declares mirror_plane_x")

    def enc(c: np.ndarray) -> torch.Tensor:
        return bundle.encode_mirrored(torch.from_numpy(np.ascontiguousarray(c)))

    def stack(cs: list[np.ndarray] | None) -> torch.Tensor | None:
        return None if cs is None else torch.stack([enc(c) for c in cs], 1)

    zT = None if cloudT is None else enc(cloudT)
    return Branch(enc(cloud1), zT, stack(extra), stack(views1), plane)


def candidate_split(k: int, branches: int) -> list[int]:
    """How many of k candidates each branch draws: as evenly as possible, the first
    branches first (k = 8, 2 branches: 4 + 4; one candidate: the observed branch's)."""
    return [k // branches + (1 if b < k % branches else 0) for b in range(branches)]


def draw_by_branch(
    branches: list[Branch],
    k: int,
    g: list[torch.Generator],
    draw: Callable[[Branch, int, list[torch.Generator]], tuple[torch.Tensor, torch.Tensor]],
) -> tuple[torch.Tensor, torch.Tensor, list[int]]:
    """k candidates per row, split between the branches (candidate_split: the observed
    branch's first). Generator i * k + j draws row i's candidate j whichever branch it comes
    from. `draw(branch, c, gens)` returns (zs, qs) [n * c, T, .] of c candidates per row, the
    rows' c together. Returns (zs [n, k, T, d_z] in each branch's own latent space, world
    q [n, k, T, 3], the branch of each candidate [k])."""
    n = len(branches[0].z1)
    zs_all, qs_all, src = [], [], []
    start = 0
    for b, (branch, c) in enumerate(zip(branches, candidate_split(k, len(branches)), strict=True)):
        if c == 0:
            continue
        zs, qs = draw(branch, c, [g[i * k + start + j] for i in range(n) for j in range(c)])
        zs_all.append(zs.view(n, c, *zs.shape[1:]))
        qs_all.append(branch.world(qs.view(n, c, *qs.shape[1:])))
        src += [b] * c
        start += c
    return torch.cat(zs_all, 1), torch.cat(qs_all, 1), src


def pool_outcomes(
    bundle: ModelBundle, predictions: list[tuple[torch.Tensor, torch.Tensor]]
) -> tuple[torch.Tensor, torch.Tensor]:
    """One (mean, std) from the outcome predictions of several branches: their equal-weight
    mixture, the same as pooling every branch's ensemble members."""
    if len(predictions) == 1:
        return predictions[0]
    assert bundle.outcome is not None
    mu = torch.stack([m for m, _ in predictions])
    std = torch.stack([s for _, s in predictions])
    return bundle.outcome.mixture(mu, std)


def batched(fn, n: int, batch: int):
    outs = [fn(i, min(n, i + batch)) for i in range(0, n, batch)]
    return [torch.cat([o[k] for o in outs]) for k in range(len(outs[0]))]


def plot_trajectory(
    bundle: ModelBundle,
    z: torch.Tensor,
    q: torch.Tensor,
    path: Path,
    title: str,
    executed: list[float] | None = None,
    plane_x: float | None = None,
) -> None:
    """Decoded clouds of z_1..z_T (top and side views, colour = step) and the waypoints;
    `plane_x`: z was drawn from reflected observations (Branch), so are its decoded clouds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    T = z.shape[0]
    pts = bundle.decode(z, 512, [torch.Generator().manual_seed(t) for t in range(T)]).cpu().numpy()
    if plane_x is not None:
        pts = reflect_x(pts, plane_x)
    qq = q.cpu().numpy()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
    cmap = plt.get_cmap("viridis")
    for ax, (a, b), lab in zip(axes, ((0, 1), (0, 2)), ("top (x-y)", "side (x-z)"), strict=True):
        for t in range(T):
            ax.scatter(pts[t, :, a], pts[t, :, b], s=1, color=cmap(t / max(T - 1, 1)), alpha=0.35)
        ax.plot(qq[: T - 1, a], qq[: T - 1, b], "-s", color="tab:green", ms=6, label="q_1..q_{T-1}")
        ax.plot(qq[T - 1, a], qq[T - 1, b], "x", color="tab:red", ms=8, label="q_T (retreat)")
        ax.set_aspect("equal")
        ax.set_title(lab)
    axes[0].legend(loc="best", fontsize=7)
    sub = f"  executed angles: {', '.join(f'{s:.2f}' for s in executed)}" if executed else ""
    fig.suptitle(title + "\n" + sub, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def load_bundle(checkpoint: str | None, device: str = "cpu") -> ModelBundle:
    return ModelBundle.from_pretrained(checkpoint, device)
