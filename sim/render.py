"""Figures people look at: scene PNG, observation PNG (cloud over image), trajectory GIF/PNG."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.objects.urdf_asset import ArticulatedAsset
from sim.perception.camera import Viewpoint, render
from sim.perception.degrade import NO_DEGRADE, sample_degrade
from sim.perception.observe import observe_loaded, viewpoint_for
from sim.push.execute import ExecutionResult, execute_loaded
from sim.push.scripted import PushPlan, plan_push
from sim.scene import SceneSpec, build_scene, sample_object_pose
from sim.world import World


def _save_png(img: np.ndarray, out: str | Path) -> Path:
    from PIL import Image

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(out)
    return out


def overview_viewpoint(
    center: np.ndarray, front: np.ndarray, width: int = 640, height: int = 480
) -> Viewpoint:
    """A wide view from behind-above the robot side, looking at the object."""
    f = np.asarray(front, dtype=np.float64)
    f[2] = 0
    f /= np.linalg.norm(f)
    side = np.array([-f[1], f[0], 0.0])
    eye = np.asarray(center) + 1.5 * f + 0.6 * side + np.array([0, 0, 0.9])
    return Viewpoint(tuple(eye), tuple(np.asarray(center) - 0.2 * f), width, height, fov_deg=55.0)  # type: ignore[arg-type]


def render_scene(spec: SceneSpec, out: str | Path, with_robot: bool = True) -> Path:
    """PNG of a full task scene (table, microwave, obstacles, objects, Panda on its rail)."""
    built = build_scene(spec, with_robot=with_robot)
    try:
        pose = np.asarray(spec.object_pose)
        center = pose[:3] + np.array([0, 0, 0.15])
        vp = Viewpoint(
            (0.9, -0.9, 1.5), tuple(center - np.array([0, 0.15, 0])), 640, 480, fov_deg=60.0
        )  # type: ignore[arg-type]
        img = render(built.client, vp, rgb=True)
        assert img.rgb is not None
        return _save_png(img.rgb, out)
    finally:
        built.client.disconnect()


def render_observation(
    asset: ArticulatedAsset,
    object_pose: np.ndarray,
    angle: float,
    out: str | Path,
    viewpoint: Viewpoint | int | None = 0,
    degrade: bool = True,
    seed: int = 0,
    n_points: int = 1024,
) -> Path:
    """PNG: camera image with the partial cloud projected on it, and a 3-D view of the partial
    cloud (blue) over the complete surface cloud (grey)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    world = World()
    try:
        la = world.activate(asset, object_pose, angle)
        vp = viewpoint_for(world, la, viewpoint)
        rng = np.random.default_rng(seed)
        params = sample_degrade(rng) if degrade else NO_DEGRADE
        obs = observe_loaded(world, la, vp, n_points, params, rng, rgb=True)
        full = world.full_cloud(la, 4096, rng)
        # Higher-resolution colour image from the same camera for display.
        big = Viewpoint(vp.eye, vp.target, 384, 384, vp.fov_deg, vp.near, vp.far)
        img = render(world.client, big, rgb=True).rgb
        k, t = big.intrinsics, big.extrinsics
        pc = (obs.points - t[:3, 3]) @ t[:3, :3]
        uv = pc[:, :2] / pc[:, 2:3] * [k[0, 0], k[1, 1]] + [k[0, 2], k[1, 2]]
        fig = plt.figure(figsize=(13, 4.5))
        ax = fig.add_subplot(1, 3, 1)
        ax.imshow(img)
        ax.scatter(uv[:, 0], uv[:, 1], s=2, c=pc[:, 2], cmap="viridis")
        ax.set_title(f"{asset.asset_id}  door {angle:.2f} rad  ({len(obs.points)} pts)")
        ax.axis("off")
        ax = fig.add_subplot(1, 3, 2)
        d = obs.depth.copy()
        d[~obs.mask] = np.nan
        ax.imshow(d, cmap="magma")
        ax.set_title("degraded object depth (128x128)" if degrade else "object depth")
        ax.axis("off")
        ax = fig.add_subplot(1, 3, 3, projection="3d")
        ax.scatter(*full.T, s=0.5, c="0.7")
        ax.scatter(*obs.points.T, s=1.5, c="tab:blue")
        ax.scatter(*np.asarray(vp.eye)[:, None], c="red", s=20)
        ax.set_title("partial (blue) vs complete (grey), world frame")
        lo, hi = full.min(0), full.max(0)
        m = (hi - lo).max() / 2
        c = (hi + lo) / 2
        ax.set_xlim(c[0] - m, c[0] + m)
        ax.set_ylim(c[1] - m, c[1] + m)
        ax.set_zlim(c[2] - m, c[2] + m)
        fig.tight_layout()
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=100)
        plt.close(fig)
        return out
    finally:
        world.client.disconnect()


def render_trajectory(
    asset: ArticulatedAsset,
    object_pose: np.ndarray | None,
    start: float,
    target: float,
    out: str | Path,
    seed: int = 0,
    frames: int = 40,
) -> tuple[Path, PushPlan, ExecutionResult]:
    """Plan + execute a scripted push and write a GIF (if `out` ends in .gif) or a PNG strip
    of frames, waypoints drawn as small spheres, and the door angle per waypoint."""
    world = World()
    try:
        rng = np.random.default_rng(seed)
        la = world.load(asset)
        pose = sample_object_pose(la, rng) if object_pose is None else np.asarray(object_pose)
        world.activate(asset, pose, start)
        plan = plan_push(world, la, start, target, rng)
        path, res = _render_execution(
            world, asset, pose, start, plan.waypoints, out, target, frames
        )
        return path, plan, res
    finally:
        world.client.disconnect()


def render_execution(
    asset: ArticulatedAsset,
    object_pose: np.ndarray,
    start: float,
    waypoints: np.ndarray,
    out: str | Path,
    target: float | None = None,
    frames: int = 40,
) -> tuple[Path, ExecutionResult]:
    """Execute any waypoint sequence (e.g. sampled q_1..q_{T-1}) with the disembodied gripper
    and write a GIF (`.gif`) or a PNG strip of frames, as `render_trajectory` does."""
    world = World()
    try:
        return _render_execution(
            world, asset, np.asarray(object_pose), start, waypoints, out, target, frames
        )
    finally:
        world.client.disconnect()


def _render_execution(
    world: World,
    asset: ArticulatedAsset,
    pose: np.ndarray,
    start: float,
    waypoints: np.ndarray,
    out: str | Path,
    target: float | None,
    frames: int,
) -> tuple[Path, ExecutionResult]:
    import pybullet as p
    from PIL import Image, ImageDraw

    la = world.load(asset)
    world.activate(asset, pose, start)
    waypoints = np.asarray(waypoints, dtype=float)
    res = execute_loaded(world, la, start, waypoints, record_trace=True)
    c = world.client
    for i, wpt in enumerate(waypoints):
        col = [0.9, 0.1, 0.1, 1] if i in (0, len(waypoints) - 1) else [1.0, 0.8, 0.0, 1]
        vis = c.createVisualShape(p.GEOM_SPHERE, radius=0.008, rgbaColor=col)
        c.createMultiBody(0, -1, vis, basePosition=wpt.tolist())
    center, front = world.center_and_front(la)
    f = front / np.linalg.norm(front)
    side = np.array([-f[1], f[0], 0.0])
    eye = np.asarray(center) + 0.75 * f + 0.35 * side + np.array([0.0, 0.0, 0.55])
    vp = Viewpoint(tuple(eye), tuple(center), 480, 360, 55.0)  # type: ignore[arg-type]
    assert res.trace is not None
    idx = np.linspace(0, len(res.trace) - 1, frames).astype(int)
    imgs = []
    gvis = c.createVisualShape(p.GEOM_SPHERE, radius=0.012, rgbaColor=[0.1, 0.8, 0.2, 1])
    tip = c.createMultiBody(0, -1, gvis, basePosition=[0, 0, -5])
    label = "" if target is None else f"  (target {target:.2f})"
    for i in idx:
        ang, x, y, z = res.trace[i]
        world.set_angle(la, float(ang))
        c.resetBasePositionAndOrientation(tip, [x, y, z], [0, 0, 0, 1])
        rgb = render(c, vp, rgb=True).rgb
        assert rgb is not None
        im = Image.fromarray(rgb)
        ImageDraw.Draw(im).text((8, 8), f"door {ang:.2f} rad{label}", fill=(0, 0, 0))
        imgs.append(im)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".gif":
        imgs[0].save(out, save_all=True, append_images=imgs[1:], duration=80, loop=0)
    else:
        sel = [imgs[j] for j in np.linspace(0, len(imgs) - 1, 6).astype(int)]
        strip = Image.new("RGB", (sum(s.width for s in sel), sel[0].height))
        xo = 0
        for s in sel:
            strip.paste(s, (xo, 0))
            xo += s.width
        strip.save(out)
    return out, res
