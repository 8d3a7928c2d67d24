"""The learned collision check against a box stowed in the cavity, at encoded and at sampled
states.

`dimsam eval collision-stowed --task stow-close --seeds 0,1,2`: for each seed the planner's
own streams (`planning_streams`) draw cavity poses for the task's box at the observed state
and pushes from it (guided towards fully_closed, and forward). The simulator's geometry says
whether the box at a pose meets the object at any door angle of its sweep (judging only; the
planner never sees it). The learned check (as `cfree-push` and `cfree-stow` ask it) is scored
at
- encoded states: the task's observation rendered again with the door at `angles` and read
  by the encoder, as the observed state is;
- sampled states: each push's z_2..z_T, as a plan checks them.
A pair (state or push, pose) is flagged when the check says the box is hit (a push: at any
of its states); against a pose the truth clears, a flag is a false alarm, and one vetoes the
push in a plan.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
from tqdm import tqdm

from experiments.tamp import problem_of
from planner_client.domains.microwave import PlannerConfig
from planner_client.domains.microwave.learned_collision import (
    push_states_hit_box,
    states_hit_box,
    upright,
)
from planner_client.domains.microwave.planner import planning_streams, read_initial
from planner_client.domains.microwave.world import BoxPose
from shared_schemas.client import SamplerClientBase
from sim.dataset.labels import box_intersects
from sim.objects.urdf_asset import ArticulatedAsset
from sim.tasks import TaskInstance, box_inside, closed_bounds, sample_task
from sim.world import get_world

SWEEP = 9  # door angles from closed to the asset's limit the truth is checked at


@dataclass(frozen=True)
class CollisionStowedConfig:
    task: str = "stow-close"
    seeds: tuple[int, ...] = (0, 1, 2)
    stows: int = 3  # stow-pose calls at the observed state
    pushes: int = 4  # pushes of each kind (guided, forward) drawn
    angles: tuple[float, ...] = (0.0, 0.3, 0.6, 0.9, 1.2, 1.5)  # rad, the encoded states

    def __post_init__(self) -> None:
        for name in ("stows", "pushes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.seeds:
            raise ValueError("seeds: give at least one")


def truth(task: TaskInstance, poses: list[np.ndarray], size: np.ndarray) -> list[dict[str, bool]]:
    """Per pose: inside the cavity, and hit by the object at any door angle of its sweep."""
    asset = ArticulatedAsset.from_dict(dict(task.scene.asset))
    world = get_world()
    la = world.load(asset)
    world.activate(asset, np.asarray(task.scene.object_pose), 0.0)
    bounds = closed_bounds(asset)
    out = []
    for pose in poses:
        u = upright(pose)
        hit = False
        for a in np.linspace(0.0, asset.theta_max, SWEEP):
            world.set_angle(la, float(a))
            hit |= box_intersects(world, la, u[:3], float(u[3]), size)
        out.append(
            {
                "inside": bool(box_inside(np.asarray(task.scene.object_pose), bounds, pose, size)),
                "hit": bool(hit),
            }
        )
    return out


def _flags(client, states, box, poses, push: bool = False) -> np.ndarray:  # type: ignore[no-untyped-def]
    """[len(poses), len(states)]: the learned check's verdict per pose and state (`push`:
    the states of one push, as `cfree-push` asks them)."""
    check = push_states_hit_box if push else states_hit_box
    return np.array([check(client, states, box, p) for p in poses], dtype=bool)


def run_seed(client: SamplerClientBase, cfg: CollisionStowedConfig, seed: int) -> dict[str, Any]:
    task = sample_task(cfg.task, seed)
    problem = problem_of(task)
    if not problem.goal_stowed:
        raise ValueError(f"task {cfg.task!r} stows nothing")
    box = problem.boxes[problem.goal_stowed[0]]
    row: dict[str, Any] = {"seed": seed, "door_angle": float(task.scene.door_angle)}
    with planning_streams(problem, client, PlannerConfig(seed=seed)) as st:
        z0 = st.z0
        gen = st.stow_pose_gen(box, BoxPose(box.name, box.pose, "initial"), problem.object_name, z0)
        poses = [out[0].pose for out in (next(gen) for _ in range(cfg.stows)) if out is not None]
        row["poses"] = len(poses)
        row["truth"] = truth(task, poses, box.size)
        if not poses:
            return row
        encoded = []
        for a in cfg.angles:
            seen = problem_of(replace(task, scene=replace(task.scene, door_angle=float(a))))
            z, reading = read_initial(st.sampler, seen)
            z.surface = np.asarray(reading.cloud, dtype=np.float64)
            encoded.append(z)
        f = _flags(st.client, encoded, box, poses)
        row["encoded"] = {"pairs": int(f.size), "flagged": int(f.sum())}
        for kind, goal in (("guided", "fully_closed"), ("forward", None)):
            pushes = st.push_gen(goal)(problem.object_name, z0)
            drawn = [out[0] for out in (next(pushes) for _ in range(2 * cfg.pushes))
                     if out is not None][: cfg.pushes]  # fmt: skip
            per_state = [
                _flags(st.client, st.push_states(tr), box, poses, push=True) for tr in drawn
            ]
            row[kind] = {
                "pushes": len(drawn),
                "pairs": len(drawn) * len(poses),
                "flagged": int(sum(f.any(1).sum() for f in per_state)),
                "states": int(sum(f.size for f in per_state)),
                "states_flagged": int(sum(f.sum() for f in per_state)),
            }
    return row


def run(
    client: SamplerClientBase, cfg: CollisionStowedConfig, progress: bool = True
) -> dict[str, Any]:
    rows = [run_seed(client, cfg, s) for s in tqdm(cfg.seeds, "seeds", disable=not progress)]
    total: dict[str, Any] = {}
    for kind in ("encoded", "guided", "forward"):
        got = [r[kind] for r in rows if kind in r]
        total[kind] = {k: int(sum(g[k] for g in got)) for k in (got[0] if got else {})}
    truths = [t for r in rows for t in r["truth"]]
    total["poses"] = len(truths)
    total["inside"] = sum(t["inside"] for t in truths)
    total["hit"] = sum(t["hit"] for t in truths)
    return {"config": asdict(cfg), "seeds": rows, "total": total}


def format_table(res: dict[str, Any]) -> str:
    lines = [
        "seed | door rad | poses (inside / truly hit) | encoded flagged | guided pushes x poses "
        "flagged (states) | forward pushes x poses flagged (states)"
    ]

    def frac(d: dict[str, int] | None, a: str, b: str) -> str:
        return "-" if not d else f"{d[a]}/{d[b]}"

    for r in [*res["seeds"], {"seed": "all", **res["total"]}]:
        if r["seed"] == "all":
            n, inside, hit = r["poses"], r["inside"], r["hit"]
            angle = "-"
        else:
            n, angle = r["poses"], f"{r['door_angle']:.2f}"
            inside = sum(t["inside"] for t in r["truth"])
            hit = sum(t["hit"] for t in r["truth"])
        g, f = r.get("guided"), r.get("forward")
        lines.append(
            f"{r['seed']} | {angle} | {n} ({inside} / {hit}) | "
            f"{frac(r.get('encoded'), 'flagged', 'pairs')} | "
            f"{frac(g, 'flagged', 'pairs')} ({frac(g, 'states_flagged', 'states')}) | "
            f"{frac(f, 'flagged', 'pairs')} ({frac(f, 'states_flagged', 'states')})"
        )
    return "\n".join(lines)
