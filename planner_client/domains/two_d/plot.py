"""PNG of a 2D plan: regions, obstacles, blocks (start dashed, end filled), gripper paths."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from planner_client.domains.two_d.check import simulate
from planner_client.domains.two_d.world import GRIPPER_H, GRIPPER_W, Traj, World


def plot_plan(
    world: World,
    plan: Sequence[tuple[str, tuple[Any, ...]]] | None,
    path: str | Path,
    title: str | None = None,
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    plan = list(plan or [])
    fig, ax = plt.subplots(figsize=(11, 5), dpi=110)
    ax.axhline(0.0, color="black", lw=1.5)
    for r in world.regions.values():
        ax.add_patch(Rectangle((r.lo, -0.25), r.width, 0.2, color=r.color, ec="k", lw=0.5))
        ax.text((r.lo + r.hi) / 2, -0.45, r.name, ha="center", va="top", fontsize=9)
    for o in world.obstacles:
        ax.add_patch(
            Rectangle(
                (o.x_lo, o.y_lo), o.x_hi - o.x_lo, o.y_hi - o.y_lo, color="dimgray", alpha=0.8
            )
        )
    ax.axhline(world.ceiling, color="dimgray", lw=1, ls=":")
    for b, x in world.init_poses.items():
        blk = world.blocks[b]
        ax.add_patch(
            Rectangle(
                (x - blk.width / 2, 0),
                blk.width,
                blk.height,
                fill=False,
                ec=blk.color,
                ls="--",
                lw=1.5,
            )
        )
        ax.text(x, blk.height + 0.05, f"{b} (start)", ha="center", fontsize=7, color=blk.color)
    final, errors = simulate(world, plan)
    for b, x in final["poses"].items():
        blk = world.blocks[b]
        ax.add_patch(
            Rectangle((x - blk.width / 2, 0), blk.width, blk.height, color=blk.color, alpha=0.75)
        )
        ax.text(x, blk.height / 2, b, ha="center", va="center", fontsize=9, color="white")
    cmap = plt.get_cmap("viridis")
    moves = [(i, args) for i, (n, args) in enumerate(plan) if n.startswith("move")]
    for k, (i, args) in enumerate(moves):
        t = args[1]
        if not isinstance(t, Traj):
            continue
        c = cmap(k / max(1, len(moves) - 1))
        xs, ys = zip(*t.waypoints, strict=True)
        ax.plot(
            xs,
            ys,
            "-",
            color=c,
            lw=2,
            label=f"{k + 1}: {plan[i][0]}" + (f" ({t.held})" if t.held else ""),
        )
        ax.annotate(
            "",
            xy=t.waypoints[-1],
            xytext=t.waypoints[-2],
            arrowprops={"arrowstyle": "->", "color": c, "lw": 2},
        )
        if t.held:  # the carried block at mid-path
            mid = ((t.waypoints[1][0] + t.waypoints[2][0]) / 2, t.waypoints[1][1])
            ax.add_patch(
                Rectangle(
                    (mid[0] - t.grasp - t.held_w / 2, mid[1] - t.held_h),
                    t.held_w,
                    t.held_h,
                    fill=False,
                    ec=c,
                    lw=1,
                    ls=":",
                )
            )
    q = world.init_conf
    ax.add_patch(
        Rectangle((q[0] - GRIPPER_W / 2, q[1]), GRIPPER_W, GRIPPER_H, color="black", alpha=0.3)
    )
    q = final["conf"]
    ax.add_patch(Rectangle((q[0] - GRIPPER_W / 2, q[1]), GRIPPER_W, GRIPPER_H, color="black"))
    ax.set_xlim(world.x_min, world.x_max)
    ax.set_ylim(-0.9, world.ceiling + 0.2)
    ax.set_aspect("equal")
    status = (
        "no plan"
        if not plan
        else f"{len(plan)} actions" + (f", {len(errors)} violations" if errors else ", valid")
    )
    ax.set_title(title or f"{world.name}: {status}")
    if moves:
        ax.legend(loc="upper left", fontsize=7, ncol=2)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
