"""The closing push the arm tests share: a held-out door open 1.0 rad and the scripted
pusher's waypoints closing it to 0.3 (a push the floating tool completes)."""

from __future__ import annotations

from typing import Any

import numpy as np

from sim.objects.assets import get_assets
from sim.push.scripted import plan_push
from sim.scene import sample_object_pose
from sim.world import World

START, TARGET = 1.0, 0.3


def closing_push(world: World) -> dict[str, Any]:
    """Pose the first held-out asset in `world` at START; its asset, loaded asset, pose and
    the push's 7 waypoints."""
    asset = get_assets("heldout")[0]
    la = world.load(asset)
    rng = np.random.default_rng(3)
    pose = sample_object_pose(la, rng)
    world.activate(asset, pose, START)
    plan = plan_push(world, la, START, TARGET, rng, radius_frac=0.7, height_frac=0.5)
    return {"asset": asset, "la": la, "pose": pose, "wps": plan.waypoints[:7]}
