"""Shared pieces of the paper-table harnesses: episodes on held-out assets, observation,
execution in PyBullet, summary statistics and plots. How candidates are drawn and chosen is
not here: the harnesses call planner_client.samplers.PushSampler through a client."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from shared_schemas.client import SamplerClientBase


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
# is read from the body alone (45 of 600 held-out initial clouds were read 0.109 rad off on
# average, against 0.019-0.021 with 30 or more door points; docs/decisions/0006)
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


def observe_cloud(ep: Episode, theta: float, view: int, n_points: int) -> np.ndarray:
    from sim.perception.observe import observe

    return observe(ep.asset, ep.pose, theta, viewpoint=view, n_points=n_points, seed=view)


# offset of a second view's seed from the first's: another camera pose and its own noise
SECOND_VIEW = 104_729


def observe_views(
    ep: Episode, theta: float, view: int, n_points: int, views: int = 1
) -> list[np.ndarray]:
    """One observation of the episode's door at `theta`: the cloud from viewpoint `view`,
    and with views = 2 a second one from a viewpoint drawn from it (another camera pose and
    its own sensor noise)."""
    if views not in (1, 2):
        raise ValueError(f"views must be 1 or 2, got {views}")
    clouds = [observe_cloud(ep, theta, view, n_points)]
    if views == 2:
        clouds.append(observe_cloud(ep, theta, int(view + SECOND_VIEW) % (2**31), n_points))
    return clouds


def episode_seeds(seed: int, n: int, k: int, offset: int = 0) -> list[int]:
    """The sampling seed of each of n decisions of k candidates: decision i's candidate j
    draws from seed * 1_000_003 + offset + i * k + j (the service seeds sample j of a
    request with seed + j), so every episode's samples are its own whatever the batch."""
    return [seed * 1_000_003 + offset + i * k for i in range(n)]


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
    """Execute an episode's preferred candidate of qs [k, >=T-1, 3] (waypoints q_1..; `order`:
    the candidates an executor may try, best first, PushCandidates.preferred): the floating
    tool executes order[0]; the arm the first of them it can plan around the observed
    `cloud`. Returns the execution's row and the executed candidate (order[0] when the arm
    could plan none)."""
    first = int(order[0])
    if executor != "arm":
        return execute(ep, qs[first], theta, executor), first
    tried = np.asarray(order, dtype=int)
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
    """Generators for in-process models the service does not serve (the Table I baselines),
    seeded like episode_seeds' candidates."""
    return [torch.Generator().manual_seed(seed * 1_000_003 + offset + i) for i in range(n)]


def mean_se(x: list[float] | np.ndarray) -> tuple[float, float]:
    a = np.asarray(x, dtype=float)
    if len(a) == 0:
        return float("nan"), float("nan")
    return float(a.mean()), float(a.std(ddof=1) / math.sqrt(len(a))) if len(a) > 1 else 0.0


def plot_trajectory(
    client: SamplerClientBase,
    z: np.ndarray,
    q: np.ndarray,
    path: Path,
    title: str,
    executed: list[float] | None = None,
    plane_x: float | None = None,
) -> None:
    """Decoded clouds of z_1..z_T (top and side views, colour = step) and the waypoints;
    `plane_x`: z was drawn from the mirror reading, and so are its decoded clouds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    T = z.shape[0]
    pts = np.asarray(client.decode(np.asarray(z), 512, seed=0).points)
    if plane_x is not None:
        pts = pts.copy()
        pts[..., 0] = 2 * plane_x - pts[..., 0]
    qq = np.asarray(q)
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
