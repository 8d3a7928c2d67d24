"""`dimsam sim ...` (assets, cloud, observe, push, render) and `dimsam collect`.

PyBullet and the sim package are imported inside the commands so `dimsam --help` stays fast.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer

app = typer.Typer(
    help="Simulation: assets, perception, scripted pushes, renders.", no_args_is_help=True
)


def _asset(asset: str, door_joint: str | None = None):  # type: ignore[no-untyped-def]
    from sim.objects.assets import get_asset
    from sim.objects.urdf_asset import load_urdf_asset

    if asset.endswith(".urdf"):
        return load_urdf_asset(asset, door_joint=door_joint)
    return get_asset(asset)


def _pose(asset, seed: int):  # type: ignore[no-untyped-def]
    import numpy as np

    from sim.scene import sample_object_pose
    from sim.world import get_world

    la = get_world().load(asset)
    return sample_object_pose(la, np.random.default_rng(seed))


@app.command("assets")
def assets_cmd(
    split: str = typer.Option("train", help="train or heldout"),
    as_json: bool = typer.Option(False, "--json", help="Print full JSON records."),
) -> None:
    """Generate (if needed) and list the procedural assets of a split."""
    from sim.objects.assets import asset_dir, get_assets

    assets = get_assets(split)
    if as_json:
        typer.echo(json.dumps([a.to_dict() for a in assets], indent=2))
        return
    typer.echo(f"{len(assets)} {split} assets in {asset_dir()}")
    for a in assets:
        pr = a.params
        typer.echo(
            f"  {a.asset_id}  {pr['width']:.2f}x{pr['depth']:.2f}x{pr['height']:.2f} m  "
            f"hinge={pr['hinge']:5s} panel={pr['panel_width']:.2f} handle={pr['handle']}"
        )


@app.command("cloud")
def cloud_cmd(
    depth: Path = typer.Option(..., help="16-bit PNG (mm) or .npy (m) depth image."),
    intrinsics: Path = typer.Option(..., help="3x3 K: .json (fx,fy,cx,cy or K), .npy or .txt."),
    extrinsics: Path = typer.Option(
        ..., help="4x4 camera-to-world (OpenCV axes): .json/.npy/.txt."
    ),
    mask: Path = typer.Option(..., help="Object mask: PNG (non-zero = object) or .npy."),
    out: Path = typer.Option(..., help="Output .npy, float32 [N, 3] world frame."),
    n_points: int = typer.Option(1024, help="Points after resampling."),
    seed: int = typer.Option(0, help="Resampling seed."),
) -> None:
    """Real (or any) capture -> world-frame partial point cloud, the sim's perception path."""
    import numpy as np

    from sim.perception.real_capture import cloud_from_files

    try:
        pts = cloud_from_files(depth, intrinsics, extrinsics, mask, n_points=n_points, seed=seed)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from e
    out.parent.mkdir(parents=True, exist_ok=True)
    np.save(out, pts)
    lo, hi = pts.min(0), pts.max(0)
    typer.echo(
        f"wrote {out}: {pts.shape[0]} points, bbox {lo.round(3).tolist()} .. {hi.round(3).tolist()}"
    )


@app.command("observe")
def observe_cmd(
    asset: str = typer.Option("mw_train_001000", help="Asset id or a .urdf path."),
    angle: float = typer.Option(0.8, help="Door angle, rad."),
    seed: int = typer.Option(0, help="Pose / viewpoint / degradation seed."),
    out: Path = typer.Option(Path("cloud.npy"), help="Output .npy [N, 3]."),
    n_points: int = typer.Option(1024),
    degrade: bool = typer.Option(True, help="Apply camera degradations."),
    door_joint: str | None = typer.Option(None, help="Door joint name for external URDFs."),
) -> None:
    """Simulated partial point cloud of an asset at a door angle."""
    import numpy as np

    from sim.perception.observe import observe

    a = _asset(asset, door_joint)
    pts = observe(
        a, _pose(a, seed), angle, viewpoint=seed, n_points=n_points, degrade=degrade, seed=seed
    )
    np.save(out, pts)
    typer.echo(f"wrote {out}: {pts.shape}")


@app.command("push")
def push_cmd(
    asset: str = typer.Option("mw_train_001000", help="Asset id or a .urdf path."),
    start: float = typer.Option(1.2, help="Initial door angle, rad."),
    target: float = typer.Option(0.0, help="Target door angle, rad."),
    seed: int = typer.Option(0),
    door_joint: str | None = typer.Option(None, help="Door joint name for external URDFs."),
) -> None:
    """Plan a scripted push and execute it; prints angles per waypoint as JSON."""
    import numpy as np

    from sim.push.execute import execute_waypoints
    from sim.push.scripted import plan_push
    from sim.world import get_world

    a = _asset(asset, door_joint)
    pose = _pose(a, seed)
    world = get_world()
    la = world.activate(a, pose, start)
    plan = plan_push(world, la, start, target, np.random.default_rng(seed))
    res = execute_waypoints(a, pose, start, plan.waypoints)
    typer.echo(
        json.dumps(
            {
                "asset": a.asset_id,
                "direction": plan.direction,
                "start": start,
                "target": target,
                "states": np.round(res.states, 4).tolist(),
                "final_angle": round(res.final_angle, 4),
                "waypoints": np.round(plan.waypoints, 4).tolist(),
                "max_penetration": res.max_penetration,
                "stable": res.stable,
            },
            indent=1,
        )
    )


@app.command("render")
def render_cmd(
    what: str = typer.Option("observation", help="scene | observation | trajectory"),
    asset: str = typer.Option("mw_train_001000", help="Asset id or a .urdf path."),
    seed: int = typer.Option(0),
    angle: float = typer.Option(0.9, help="Door angle (scene / observation) or start angle."),
    target: float = typer.Option(0.0, help="Target angle (trajectory)."),
    out: Path = typer.Option(Path("render.png"), help=".png, or .gif for a trajectory."),
    degrade: bool = typer.Option(True),
    door_joint: str | None = typer.Option(None),
) -> None:
    """Write a PNG / GIF of a scene, an observation or an executed push trajectory."""
    import numpy as np

    from sim import render

    a = _asset(asset, door_joint)
    if what == "scene":
        from sim.scene import sample_scene

        spec = sample_scene(
            a, np.random.default_rng(seed), n_obstacles=2, n_objects=2, door_angle=angle
        )
        path = render.render_scene(spec, out)
    elif what == "observation":
        path = render.render_observation(
            a, _pose(a, seed), angle, out, viewpoint=seed, degrade=degrade, seed=seed
        )
    elif what == "trajectory":
        path, _, res = render.render_trajectory(a, None, angle, target, out, seed=seed)
        typer.echo(f"states {np.round(res.states, 3).tolist()}")
    else:
        raise typer.BadParameter(f"what must be scene, observation or trajectory, got {what!r}")
    typer.echo(f"wrote {path}")


def collect(
    out: Path = typer.Option(Path("data/push"), help="Dataset root; shards go to OUT/<split>/."),
    split: str = typer.Option(
        "train", help="train or heldout (asset set), or a name with --asset-urdf."
    ),
    trajectories: int = typer.Option(1000, help="Trajectory slots (each retried until valid)."),
    seed: int = typer.Option(0, help="Dataset seed; same seed -> identical arrays."),
    workers: int = typer.Option(2, help="Worker processes (does not change the output)."),
    shard_size: int = typer.Option(50, help="Trajectories per shard."),
    n_points: int = typer.Option(1024, help="Partial-cloud points N."),
    n_full: int = typer.Option(1024, help="Complete-cloud points K."),
    degrade: bool = typer.Option(True, help="Camera degradations on the partial clouds."),
    collision_per_traj: int = typer.Option(2, help="Collision-label samples per slot."),
    n_assets: int | None = typer.Option(None, help="Use only the first n assets of the split."),
    asset_urdf: list[Path] = typer.Option(
        [], help="External URDF(s) to use instead of the split's assets."
    ),
    door_joint: str | None = typer.Option(None, help="Door joint name for --asset-urdf."),
    narrow_open_p: float = typer.Option(
        0.0,
        min=0.0,
        max=1.0,
        help="Chance a handle-less opening starts from a gap narrower than 0.12 rad "
        "(PushConfig.narrow_open_p).",
    ),
    min_standoff: float = typer.Option(
        0.3,
        min=0.0,
        help="Nearest the camera may come to the object, in m (CameraConfig.min_standoff; "
        "0 = the viewpoints of data collected before it).",
    ),
    collision_mix: str = typer.Option(
        "door_sweep=1",
        help="Proportions of the collision labels' obstacle kinds, e.g. "
        "door_sweep=1,around=1,cavity=1,reach=1 (sim/dataset/labels.py, COLLISION_KINDS).",
    ),
    collision_only: bool = typer.Option(
        False, help="Collision labels only, no push trajectories (minutes, not hours)."
    ),
    collision_at_states: bool = typer.Option(
        False,
        help="Collision labels at the states z_2..z_T of each slot's own trajectory, observed "
        "in its clouds (the collision model then also learns from DiffPush's renderings of "
        "them). Not with --collision-only.",
    ),
    progress: bool = typer.Option(True, help="Show a progress bar."),
    shard: str | None = typer.Option(
        None,
        "--shard",
        metavar="K/N",
        help="Collect only part K of N (K from 0; one per machine, same other options): the "
        "file shards k with k % N == K. Parts written to one directory merge when the last "
        "finishes; see --merge for parts collected elsewhere.",
    ),
    merge: list[Path] = typer.Option(
        [],
        "--merge",
        metavar="ROOT",
        help="Merge the --shard parts under ROOT/<split>/ (repeatable) into OUT/<split>/, "
        "copying their files; the result is the dataset one run writes. Collects nothing.",
    ),
) -> None:
    """Collect scripted push trajectories + collision labels (sharded npz, resumable)."""
    from sim.dataset.collect import CollectConfig, ShardPart, merge_parts
    from sim.dataset.collect import collect as run
    from sim.dataset.labels import COLLISION_KINDS
    from sim.objects.urdf_asset import load_urdf_asset
    from sim.perception.camera import CameraConfig
    from sim.push.scripted import PushConfig

    if merge:
        if shard is not None:
            raise typer.BadParameter("--merge collects nothing; drop --shard", param_hint="--merge")
        try:
            merged = merge_parts(out / split, [root / split for root in merge])
        except (ValueError, FileNotFoundError) as e:
            raise typer.BadParameter(str(e), param_hint="--merge") from e
        c = merged["manifest"]["counts"]
        typer.echo(
            f"merged into {merged['path']}: {c['trajectories']} trajectories, "
            f"{c['collision']} collision samples"
        )
        return
    try:
        part = ShardPart.parse(shard) if shard is not None else None
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--shard") from e
    mix = dict.fromkeys(COLLISION_KINDS, 0.0)
    for item in filter(None, collision_mix.split(",")):
        k, _, v = item.partition("=")
        if k.strip() not in mix:
            raise typer.BadParameter(f"unknown obstacle kind {k!r}; expected {COLLISION_KINDS}")
        mix[k.strip()] = float(v)
    cfg = CollectConfig(
        collision_mix=tuple(mix.values()),  # type: ignore[arg-type]
        collision_only=collision_only,
        collision_at_states=collision_at_states,
        split=split,
        trajectories=trajectories,
        seed=seed,
        shard_size=shard_size,
        n_points=n_points,
        n_full=n_full,
        degrade=degrade,
        collision_per_traj=collision_per_traj,
        n_assets=n_assets,
        workers=workers,
        push=PushConfig(narrow_open_p=narrow_open_p),
        camera=CameraConfig(min_standoff=min_standoff),
    )
    assets = [load_urdf_asset(str(u), door_joint=door_joint) for u in asset_urdf] or None
    if assets is None and split not in ("train", "heldout"):
        raise typer.BadParameter("split must be train or heldout unless --asset-urdf is given")
    if collision_only and collision_at_states:
        raise typer.BadParameter(
            "labels at the trajectories' states need the trajectories: drop --collision-only",
            param_hint="--collision-at-states",
        )
    try:
        m = run(out, cfg, assets=assets, progress=progress, part=part)
    except ValueError as e:
        if part is None:
            raise
        raise typer.BadParameter(str(e), param_hint="--shard") from e
    c = m["counts"]
    typer.echo(
        f"{out / split}: {c['trajectories']} valid trajectories from {c['attempts']} attempts "
        f"(valid rate {c['valid_rate']:.1%}), open/close {c['open']}/{c['close']} "
        f"({c.get('handle', 0)} by the handle), "
        f"{c['collision']} collision samples ({c['collision_positive_rate']:.0%} positive), "
        f"{m['timing']['this_run_seconds']:.1f} s"
    )
    kinds = [f"{k} {v['n']} ({v['positive_rate']:.0%})" for k, v in c["collision_kinds"].items()]
    typer.echo("collision samples by kind: " + ", ".join(kinds))
    if part is not None:
        from sim.dataset.collect import missing_parts

        if m["merged"]:
            typer.echo(f"part {part} done; all {part.count} parts here, merged: {m['merged']}")
        else:
            left = missing_parts(out / split, part.count, m["config_hash"])
            typer.echo(
                f"part {part} done; parts still to collect or copy here: "
                + ", ".join(f"{k}/{part.count}" for k in left)
            )
