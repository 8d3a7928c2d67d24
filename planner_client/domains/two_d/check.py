"""Geometric validation of 2D plans, independent of the PDDL model."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from planner_client.domains.two_d.world import EPS, Traj, World


def simulate(world: World, plan: Sequence[tuple[str, tuple[Any, ...]]]) -> tuple[dict, list[str]]:
    """Replay ``plan`` (action name, argument *values*) on the geometry; return the final
    state ``{"poses": {block: x}, "conf": q, "held": name|None}`` and a list of violations."""
    poses: dict[str, float] = dict(world.init_poses)
    conf = tuple(world.init_conf)
    held: tuple[str, float] | None = None
    errors: list[str] = []

    def close(a: Sequence[float], b: Sequence[float]) -> bool:
        return all(abs(x - y) <= 1e-6 for x, y in zip(a, b, strict=True))

    for i, (name, args) in enumerate(plan):
        if name in ("move-free", "move-holding"):
            q1, t, q2 = args[0], args[1], args[2]
            if not isinstance(t, Traj):
                errors.append(f"step {i}: {name} without a trajectory")
                continue
            if (
                not close(q1, conf)
                or not close(t.waypoints[0], q1)
                or not close(t.waypoints[-1], q2)
            ):
                errors.append(f"step {i}: trajectory does not connect {conf} -> {q2}")
            if (t.held is None) != (held is None) or (held and t.held != held[0]):
                errors.append(f"step {i}: trajectory carries {t.held}, gripper holds {held}")
            if world.traj_hits_static(t):
                errors.append(f"step {i}: trajectory leaves the workspace or hits an obstacle")
            for b, x in poses.items():
                if world.traj_hits_block(t, b, x):
                    errors.append(f"step {i}: trajectory collides with {b}")
            conf = tuple(q2)
        elif name == "pick":
            b, p, g, q = args
            if held is not None:
                errors.append(f"step {i}: pick while holding {held[0]}")
            if b.name not in poses or abs(poses[b.name] - p) > EPS:
                errors.append(f"step {i}: {b.name} is not at {p}")
            if not close(world.kinematics(b.name, p, g), q) or not close(q, conf):
                errors.append(f"step {i}: kinematics violated for pick of {b.name}")
            if abs(g) > world.grasp_range(b.name) + EPS:
                errors.append(f"step {i}: grasp {g} off the block")
            poses.pop(b.name, None)
            held = (b.name, g)
        elif name == "place":
            b, p, g, q = args
            if held is None or held[0] != b.name or abs(held[1] - g) > EPS:
                errors.append(f"step {i}: place of {b.name} not held with grasp {g}")
            if not close(world.kinematics(b.name, p, g), q) or not close(q, conf):
                errors.append(f"step {i}: kinematics violated for place of {b.name}")
            for b2, x2 in poses.items():
                if world.blocks_overlap(b.name, p, b2, x2):
                    errors.append(f"step {i}: {b.name} placed overlapping {b2}")
            if not (world.x_min <= p - b.width / 2 and p + b.width / 2 <= world.x_max):
                errors.append(f"step {i}: {b.name} placed off the table")
            poses[b.name] = p
            held = None
        else:
            errors.append(f"step {i}: unknown action {name}")
    return {"poses": poses, "conf": conf, "held": held and held[0]}, errors


def goal_in_regions(world: World, poses: dict[str, float], goal: dict[str, str]) -> list[str]:
    """Check ``{block: region}`` containment geometrically."""
    return [
        f"{b} not in {r}"
        for b, r in goal.items()
        if b not in poses or not world.contained(b, poses[b], r)
    ]
