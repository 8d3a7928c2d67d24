"""Scripted pushes executed by the floating tool and by the Panda on its rail, side by side.

For each episode: a held-out asset at a random table pose (`sim.scene.sample_object_pose`),
door angles drawn as the dataset draws them (`sample_angles`: opening and closing, handle
pushes on handled doors), and the scripted push from the true door state (`plan_push`), of
which q_1..q_{T-1} are executed
  (a) by the floating tool (`sim.push.execute.execute_waypoints`), and
  (b) by the Panda's push tool: `planner_client.motion.push.plan_arm_push` (IK chain of
      the tool tip + an approach around the microwave at its true state) then
      `sim.push.arm.execute_arm_path`.
Success: final door angle within `--tol` of the scripted target. The Panda waits at its
home configuration on the rail (y = 0, as in sim.scene) at the object's x.

The order "auto" tries the tool orientations in (AUTO_ORDER) was checked on `--seed 1`
(100 episodes, Panda success 93 %), so report figures from other seeds.

    python -m experiments.arm_push --episodes 100 --seed 0
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from experiments.arm_execution import plan_and_execute
from planner_client.motion.push import AUTO_ORDER, TOOL_AXES, PushMotionConfig
from sim.objects.assets import get_assets
from sim.objects.urdf_asset import ArticulatedAsset
from sim.push.arm import unload_arm
from sim.push.execute import execute_waypoints
from sim.push.scripted import PushConfig, door_extent, handle_extent, plan_push, sample_angles
from sim.scene import sample_object_pose
from sim.world import get_world


@dataclass
class Row:
    direction: int
    primitive: str
    float_ok: bool
    arm_outcome: str  # "success", "ik", "deviation", "approach", "missed"
    plan_s: float
    exec_s: float
    float_exec_s: float
    orientation: str
    unexpected_links: tuple[str, ...]
    approach_contact: bool
    max_deviation: float


def run_episode(
    index: int, seed: int, cfg: PushMotionConfig, tol: float, assets: list[ArticulatedAsset]
) -> Row:
    """One episode: the same scripted push executed by the floating tool and by the Panda."""
    world = get_world()
    rng = np.random.default_rng(np.random.SeedSequence([seed, index, 0xA4]))
    pcfg = PushConfig()
    for _ in range(50):  # redraw when the scripted pusher refuses (as collection does)
        asset = assets[int(rng.integers(len(assets)))]
        la = world.load(asset)
        pose = sample_object_pose(la, rng)
        has_handle = handle_extent(la) is not None
        _, start, target = sample_angles(rng, pcfg, asset.theta_max, has_handle, door_extent(la)[0])
        world.activate(asset, pose, start)
        try:
            plan = plan_push(world, la, start, target, rng, pcfg)
            break
        except ValueError:
            continue
    else:
        raise RuntimeError(f"episode {index}: no scripted push in 50 draws")
    wps = plan.waypoints[: pcfg.horizon - 1]  # q_1 .. q_{T-1}, as the samplers output

    t0 = time.perf_counter()
    res_f = execute_waypoints(asset, pose, start, wps)
    float_exec = time.perf_counter() - t0
    float_ok = abs(res_f.final_angle - plan.target_angle) < tol

    run = plan_and_execute(asset, pose, start, wps, cfg)
    ap, res_a, exec_s = run.plan, run.result, run.exec_s
    outcome, approach_contact = str(ap.failure), False
    unexpected: tuple[str, ...] = ()
    if res_a is not None:
        ok = abs(res_a.final_angle - plan.target_angle) < tol
        outcome = "success" if ok else "missed"
        unexpected = tuple(res_a.unexpected_links)
        approach_contact = (
            res_a.first_contact_row is not None and res_a.first_contact_row <= ap.push_start
        )
    return Row(
        direction=plan.direction,
        primitive=plan.primitive,
        float_ok=bool(float_ok),
        arm_outcome=outcome,
        plan_s=ap.total_time_s,
        exec_s=exec_s,
        float_exec_s=float_exec,
        orientation=ap.orientation,
        unexpected_links=unexpected,
        approach_contact=approach_contact,
        max_deviation=ap.max_deviation,
    )


def orientation_name(name: str) -> str:
    """`name` as PushMotionConfig takes it: a bare tool axis (the names from before the tool)
    becomes the first orientation of AUTO_ORDER with that axis."""
    if name in TOOL_AXES:
        return next(o for o in AUTO_ORDER if o.split("/")[0] == name)
    return name


def _rate(flags: list[bool]) -> str:
    return f"{sum(flags)}/{len(flags)} ({100.0 * sum(flags) / max(len(flags), 1):.0f} %)"


def summarize(rows: list[Row]) -> str:
    lines = []
    groups = [
        ("all", rows),
        ("closing", [r for r in rows if r.direction < 0]),
        ("opening (face)", [r for r in rows if r.direction > 0 and r.primitive == "face"]),
        ("opening (handle)", [r for r in rows if r.primitive == "handle"]),
    ]
    kinds = ("ik", "deviation", "approach", "missed")
    head = f"{'episodes':<18}{'n':>4}  {'floating tool':>15}  {'Panda':>15}  " + "  ".join(
        f"{k:>9}" for k in kinds
    )
    lines.append(head)
    lines.append("-" * len(head))
    for name, rs in groups:
        if not rs:
            continue
        c = Counter(r.arm_outcome for r in rs)
        lines.append(
            f"{name:<18}{len(rs):>4}  {_rate([r.float_ok for r in rs]):>15}  "
            f"{_rate([r.arm_outcome == 'success' for r in rs]):>15}  "
            + "  ".join(f"{c.get(k, 0):>9}" for k in kinds)
        )
    both = [r for r in rows if r.float_ok]
    lines.append(
        f"Panda success where the floating tool succeeded: "
        f"{_rate([r.arm_outcome == 'success' for r in both])}"
    )
    planned = [r for r in rows if r.arm_outcome in ("success", "missed")]
    if planned:
        lines.append(
            "median time: planning (IK + approach) "
            f"{np.median([r.plan_s for r in rows]):.3f} s (all), "
            f"{np.median([r.plan_s for r in planned]):.3f} s (planned); Panda execution "
            f"{np.median([r.exec_s for r in planned]):.3f} s; floating tool execution "
            f"{np.median([r.float_exec_s for r in rows]):.3f} s"
        )
        lines.append(
            f"push end-point deviation (planned): median "
            f"{1000 * np.median([r.max_deviation for r in planned]):.1f} mm, max "
            f"{1000 * np.max([r.max_deviation for r in planned]):.1f} mm"
        )
        other = Counter(n for r in planned for n in r.unexpected_links)
        lines.append(
            f"executed pushes touching with links other than the tool, fingers and hand: "
            f"{sum(bool(r.unexpected_links) for r in planned)}/{len(planned)} {dict(other)}; "
            f"first contact during the approach: {sum(r.approach_contact for r in planned)}"
        )
    orient = Counter(r.orientation for r in planned)
    lines.append(f"orientations used (planned): {dict(orient)}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--orientation",
        default="auto",
        help="auto, AXIS/FINGERS (planner_client.motion.push.ORIENTATIONS), or a bare AXIS "
        "(push, side+, side-, down): the first of AUTO_ORDER with that tool axis",
    )
    ap.add_argument("--margin", type=float, default=PushMotionConfig().approach_margin)
    ap.add_argument("--tol", type=float, default=0.1, help="success tolerance (rad)")
    args = ap.parse_args(argv)
    args.orientation = orientation_name(args.orientation)
    assets = get_assets("heldout")
    rows = []
    try:
        for i in tqdm(range(args.episodes), desc="episodes"):
            cfg = PushMotionConfig(
                orientation=args.orientation,
                approach_margin=args.margin,
                seed=args.seed * 7919 + i,
            )
            rows.append(run_episode(i, args.seed, cfg, args.tol, assets))
    finally:
        # a parked Panda still costs every later floating-tool push in this process ~3x
        unload_arm(get_world())
    print(
        f"\n{args.episodes} episodes, seed {args.seed}, orientation {args.orientation}, "
        f"approach margin {args.margin} m, success = |final - target| < {args.tol} rad"
    )
    print(summarize(rows))


if __name__ == "__main__":
    main()
