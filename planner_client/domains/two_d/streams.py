"""Hand-written samplers for the 2D domain, declared as streams for the TAMP engine."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from planner_client.domains.two_d.world import GRIPPER_H, Block, Region, Traj, World
from planner_client.tamp import Stream, StreamInfo, stream

MOTION_TRIES = 8  # via-heights tried per motion call before the call reports failure


def make_streams(world: World, seed: int = 0) -> list[Stream]:
    """Streams over ``world``; all randomness comes from one generator seeded by ``seed``."""
    rng = np.random.default_rng(seed)

    def sample_pose(b: Block, r: Region) -> Iterator[tuple[float] | None]:
        if r.width < b.width:
            return  # the block cannot fit: exhausted at once (lets the planner prove infeasibility)
        lo, hi = r.lo + b.width / 2, r.hi - b.width / 2
        # rejection sampler over a box wider than the region: tight regions fail often at first
        box_lo, box_hi = r.lo - b.width, r.hi + b.width
        while True:
            out = None
            for _ in range(world.sampler_attempts):
                x = float(rng.uniform(box_lo, box_hi))
                if lo <= x <= hi:
                    out = (round(x, 6),)
                    break
            yield out

    def sample_grasp(b: Block) -> Iterator[tuple[float]]:
        yield (0.0,)  # centred grasp first
        g = world.grasp_range(b.name)
        while True:
            yield (round(float(rng.uniform(-g, g)), 6),)

    def inverse_kin(b: Block, p: float, g: float) -> tuple[tuple[float, float]] | None:
        q = world.kinematics(b.name, p, g)
        return (q,) if world.in_workspace(q) else None

    def motion(held: Block | None, grasp: float, q1: tuple[float, float], q2: tuple[float, float]):
        top = world.ceiling - GRIPPER_H
        base = max(q1[1], q2[1])
        while True:
            out = None
            if rng.random() >= world.motion_fail_prob and base <= top:
                for _ in range(MOTION_TRIES):
                    y = round(float(rng.uniform(base, top)), 6)
                    wps = (q1, (q1[0], y), (q2[0], y), q2)
                    t = Traj(
                        waypoints=wps,
                        held=None if held is None else held.name,
                        grasp=grasp,
                        held_w=0.0 if held is None else held.width,
                        held_h=0.0 if held is None else held.height,
                    )
                    if not world.traj_hits_static(t):
                        out = (t,)
                        break
            yield out

    def plan_free(q1, q2):  # noqa: ANN001, ANN202
        return motion(None, 0.0, q1, q2)

    def plan_holding(b, g, p1, q1, p2, q2):  # noqa: ANN001, ANN202
        return motion(b, g, q1, q2)

    cheap = StreamInfo(p_success=0.9, overhead=0.1, eager=True)
    return [
        stream(
            "sample-pose",
            ["?b", "?r"],
            ["(block ?b)", "(region ?r)"],
            ["?p"],
            ["(pose ?b ?p)", "(contained ?b ?p ?r)"],
            sample_pose,
            info=StreamInfo(p_success=0.7, overhead=1.0),
        ),
        stream(
            "sample-grasp",
            ["?b"],
            ["(block ?b)"],
            ["?g"],
            ["(grasp ?b ?g)"],
            sample_grasp,
            info=StreamInfo(p_success=0.95, overhead=0.5),
        ),
        stream(
            "inverse-kin",
            ["?b", "?p", "?g"],
            ["(pose ?b ?p)", "(grasp ?b ?g)"],
            ["?q"],
            ["(conf ?q)", "(kin ?b ?p ?g ?q)"],
            inverse_kin,
            kind="function",
            info=StreamInfo(p_success=0.9, overhead=0.2),
        ),
        stream(
            "plan-free-motion",
            ["?q1", "?q2"],
            ["(conf ?q1)", "(conf ?q2)"],
            ["?t"],
            ["(traj ?t)", "(motion ?q1 ?t ?q2)"],
            plan_free,
            info=StreamInfo(p_success=0.8, overhead=1.0),
        ),
        stream(
            "plan-holding-motion",
            ["?b", "?g", "?p1", "?q1", "?p2", "?q2"],
            ["(kin ?b ?p1 ?g ?q1)", "(kin ?b ?p2 ?g ?q2)"],
            ["?t"],
            ["(traj ?t)", "(holdingmotion ?q1 ?t ?q2 ?b ?g)"],
            plan_holding,
            info=StreamInfo(p_success=0.8, overhead=1.0),
        ),
        stream(
            "test-cfree-pose",
            ["?b", "?p", "?b2", "?p2"],
            ["(pose ?b ?p)", "(pose ?b2 ?p2)"],
            [],
            ["(cfreepose ?b ?p ?b2 ?p2)"],
            lambda b, p, b2, p2: not world.blocks_overlap(b.name, p, b2.name, p2),
            kind="test",
            info=cheap,
        ),
        stream(
            "test-cfree-traj",
            ["?t", "?b2", "?p2"],
            ["(traj ?t)", "(pose ?b2 ?p2)"],
            [],
            ["(cfreetraj ?t ?b2 ?p2)"],
            lambda t, b2, p2: not world.traj_hits_block(t, b2.name, p2),
            kind="test",
            info=cheap,
        ),
    ]
