"""Geometry of the 2D pick-and-place world.

Blocks rest on the table (y = 0); a block pose is the x of its centre. Regions are intervals
of the table. The gripper is a ``GRIPPER_W x GRIPPER_H`` rectangle whose configuration
``q = (x, y)`` is the middle of its bottom edge; a grasp is the x offset ``dx`` of the gripper
from the block centre, with the gripper resting on the block top. Static obstacles are
rectangles (e.g. hanging from the ceiling). The gripper works inside ``reach`` (x) and below
the ceiling (y).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

GRIPPER_W = 0.3
GRIPPER_H = 0.4
EPS = 1e-6
STEP = 0.05  # collision-checking resolution along trajectories


@dataclass(frozen=True)
class Block:
    name: str
    width: float
    height: float
    color: str = "tab:blue"


@dataclass(frozen=True)
class Region:
    name: str
    lo: float
    hi: float
    color: str = "tab:green"

    @property
    def width(self) -> float:
        return self.hi - self.lo


@dataclass(frozen=True)
class Rect:
    x_lo: float
    x_hi: float
    y_lo: float
    y_hi: float

    def overlaps(self, o: Rect) -> bool:
        return (
            self.x_lo < o.x_hi - EPS
            and o.x_lo < self.x_hi - EPS
            and self.y_lo < o.y_hi - EPS
            and o.y_lo < self.y_hi - EPS
        )


@dataclass(frozen=True)
class Traj:
    """A gripper path (polyline of configurations), optionally carrying a block."""

    waypoints: tuple[tuple[float, float], ...]
    held: str | None = None
    grasp: float = 0.0
    held_w: float = 0.0
    held_h: float = 0.0

    def points(self, step: float = STEP) -> list[tuple[float, float]]:
        pts = [self.waypoints[0]]
        for (x0, y0), (x1, y1) in zip(self.waypoints[:-1], self.waypoints[1:], strict=True):
            n = max(1, int(np.ceil(np.hypot(x1 - x0, y1 - y0) / step)))
            pts += [(x0 + (x1 - x0) * k / n, y0 + (y1 - y0) * k / n) for k in range(1, n + 1)]
        return pts


@dataclass
class World:
    blocks: dict[str, Block]
    regions: dict[str, Region]
    init_poses: dict[str, float]
    obstacles: list[Rect] = field(default_factory=list)
    init_conf: tuple[float, float] = (0.0, 3.0)
    x_min: float = -5.0
    x_max: float = 5.0
    ceiling: float = 4.0
    reach: tuple[float, float] = (-5.0, 5.0)
    motion_fail_prob: float = 0.0
    sampler_attempts: int = 3
    goal: str = "(and)"
    name: str = "problem"
    description: str = ""

    # ------------------------------------------------------------------ geometry
    def block_rect(self, b: str, x: float) -> Rect:
        blk = self.blocks[b]
        return Rect(x - blk.width / 2, x + blk.width / 2, 0.0, blk.height)

    @staticmethod
    def gripper_rect(q: tuple[float, float]) -> Rect:
        return Rect(q[0] - GRIPPER_W / 2, q[0] + GRIPPER_W / 2, q[1], q[1] + GRIPPER_H)

    @staticmethod
    def held_rect(q: tuple[float, float], dx: float, w: float, h: float) -> Rect:
        cx = q[0] - dx
        return Rect(cx - w / 2, cx + w / 2, q[1] - h, q[1])

    def bodies_along(self, t: Traj) -> list[list[Rect]]:
        """Rectangles occupied at each sampled point of ``t`` (gripper [+ held block])."""
        out = []
        for q in t.points():
            rs = [self.gripper_rect(q)]
            if t.held is not None:
                rs.append(self.held_rect(q, t.grasp, t.held_w, t.held_h))
            out.append(rs)
        return out

    def in_workspace(self, q: tuple[float, float]) -> bool:
        return (
            self.reach[0] - EPS <= q[0] <= self.reach[1] + EPS
            and -EPS <= q[1] <= self.ceiling - GRIPPER_H + EPS
        )

    def traj_hits_static(self, t: Traj) -> bool:
        for rs in self.bodies_along(t):
            for r in rs:
                if r.y_lo < -EPS or r.y_hi > self.ceiling + EPS:
                    return True
                if any(r.overlaps(o) for o in self.obstacles):
                    return True
        return any(not self.in_workspace(q) for q in t.waypoints)

    def traj_hits_block(self, t: Traj, b: str, x: float) -> bool:
        if t.held == b:
            return False
        br = self.block_rect(b, x)
        return any(r.overlaps(br) for rs in self.bodies_along(t) for r in rs)

    def contained(self, b: str, x: float, r: str) -> bool:
        blk, reg = self.blocks[b], self.regions[r]
        return reg.lo - EPS <= x - blk.width / 2 and x + blk.width / 2 <= reg.hi + EPS

    def blocks_overlap(self, b1: str, x1: float, b2: str, x2: float) -> bool:
        return b1 != b2 and self.block_rect(b1, x1).overlaps(self.block_rect(b2, x2))

    def grasp_range(self, b: str) -> float:
        return max(0.0, self.blocks[b].width / 2 - GRIPPER_W / 2)

    def kinematics(self, b: str, x: float, dx: float) -> tuple[float, float]:
        """IK: the gripper configuration that holds block ``b`` at pose ``x`` with grasp ``dx``."""
        return (x + dx, self.blocks[b].height)

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> World:
        blocks = {
            b["name"].lower(): Block(
                b["name"].lower(), b["width"], b["height"], b.get("color", "tab:blue")
            )
            for b in d["blocks"]
        }
        regions = {
            r["name"].lower(): Region(
                r["name"].lower(), r["lo"], r["hi"], r.get("color", "tab:green")
            )
            for r in d["regions"]
        }
        obstacles = [
            Rect(o["x_lo"], o["x_hi"], o["y_lo"], o["y_hi"]) for o in d.get("obstacles", [])
        ]
        w = d.get("world", {})
        return cls(
            blocks=blocks,
            regions=regions,
            init_poses={b["name"].lower(): float(b["x"]) for b in d["blocks"]},
            obstacles=obstacles,
            init_conf=tuple(d.get("gripper", [0.0, 3.0])),  # type: ignore[arg-type]
            x_min=w.get("x_min", -5.0),
            x_max=w.get("x_max", 5.0),
            ceiling=w.get("ceiling", 4.0),
            reach=tuple(w.get("reach", [w.get("x_min", -5.0), w.get("x_max", 5.0)])),  # type: ignore[arg-type]
            motion_fail_prob=d.get("motion_fail_prob", 0.0),
            sampler_attempts=d.get("sampler_attempts", 3),
            goal=d["goal"],
            name=d.get("name", "problem"),
            description=d.get("description", ""),
        )

    @classmethod
    def load(cls, path: str | Path) -> World:
        return cls.from_dict(json.loads(Path(path).read_text()))
