"""Procedural microwave generator: seeded parameters -> URDF text.

Object frame (the URDF base link frame): origin at the bottom centre of the body, +x is the
outward normal of the front (door) face, z up. The body is hollow (bottom, top, back and side
walls, open front cavity, optional solid control panel beside the cavity). The door is one
link on a vertical revolute hinge at a front vertical edge; its joint axis is chosen so that a
positive joint value opens the door outwards, the lower limit 0 being closed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

# Ranges the generator draws from (metres, kg, N m, N m s / rad).
DEPTH_RANGE = (0.28, 0.44)
WIDTH_RANGE = (0.40, 0.60)
HEIGHT_RANGE = (0.24, 0.36)
WALL_RANGE = (0.010, 0.025)
DOOR_THICKNESS_RANGE = (0.015, 0.035)
PANEL_RANGE = (0.08, 0.13)
DOOR_FRICTION_RANGE = (0.05, 0.25)
DOOR_DAMPING_RANGE = (0.02, 0.15)
DOOR_UPPER_LIMIT = 1.65


@dataclass(frozen=True)
class MicrowaveParams:
    """Geometry and dynamics of one procedural microwave (all lengths in metres)."""

    depth: float = 0.35
    width: float = 0.50
    height: float = 0.30
    wall: float = 0.015
    door_thickness: float = 0.025
    hinge: str = "left"  # seen from the front: "left" (-y side) or "right" (+y side)
    panel_width: float = 0.0  # 0 = no control panel; door then covers the whole front
    handle: bool = True
    handle_depth: float = 0.03
    handle_height_frac: float = 0.6
    door_mass: float = 1.0
    door_friction: float = 0.1  # Coulomb-like joint friction torque, N m
    door_damping: float = 0.05  # viscous joint damping, N m s / rad
    door_upper: float = DOOR_UPPER_LIMIT
    color: tuple[float, float, float] = (0.75, 0.75, 0.78)
    door_color: tuple[float, float, float] = (0.15, 0.15, 0.18)

    def __post_init__(self) -> None:
        if self.hinge not in ("left", "right"):
            raise ValueError(f"hinge must be 'left' or 'right', got {self.hinge!r}")
        for name in ("depth", "width", "height", "wall", "door_thickness", "door_mass"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.panel_width < 0 or self.panel_width > 0.4 * self.width:
            raise ValueError(f"panel_width must be in [0, 0.4*width], got {self.panel_width}")

    @property
    def door_width(self) -> float:
        return self.width - self.panel_width

    @property
    def hinge_y(self) -> float:
        """y of the hinge line in the object frame."""
        return -self.width / 2 if self.hinge == "left" else self.width / 2

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["color"] = list(self.color)
        d["door_color"] = list(self.door_color)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MicrowaveParams:
        d = dict(d)
        d["color"] = tuple(d.get("color", cls.color))
        d["door_color"] = tuple(d.get("door_color", cls.door_color))
        return cls(**d)


def sample_params(seed: int) -> MicrowaveParams:
    """Draw microwave parameters deterministically from an integer seed."""
    rng = np.random.default_rng(np.random.SeedSequence([0x4D57, int(seed)]))

    def u(lo_hi: tuple[float, float]) -> float:
        return float(rng.uniform(*lo_hi))

    width = u(WIDTH_RANGE)
    has_panel = bool(rng.random() < 0.5)
    grey = float(rng.uniform(0.55, 0.9))
    tint = rng.uniform(-0.05, 0.05, size=3)
    body_col = tuple(float(np.clip(grey + t, 0, 1)) for t in tint)
    door_grey = float(rng.uniform(0.08, 0.35))
    return MicrowaveParams(
        depth=round(u(DEPTH_RANGE), 4),
        width=round(width, 4),
        height=round(u(HEIGHT_RANGE), 4),
        wall=round(u(WALL_RANGE), 4),
        door_thickness=round(u(DOOR_THICKNESS_RANGE), 4),
        hinge="left" if rng.random() < 0.5 else "right",
        panel_width=round(u(PANEL_RANGE), 4) if has_panel else 0.0,
        handle=bool(rng.random() < 0.6),
        handle_depth=round(float(rng.uniform(0.02, 0.04)), 4),
        handle_height_frac=round(float(rng.uniform(0.4, 0.8)), 3),
        door_mass=round(float(rng.uniform(0.6, 1.6)), 3),
        door_friction=round(u(DOOR_FRICTION_RANGE), 4),
        door_damping=round(u(DOOR_DAMPING_RANGE), 4),
        color=body_col,  # type: ignore[arg-type]
        door_color=(door_grey, door_grey, door_grey + 0.03),
    )


def _box_inertia(m: float, sx: float, sy: float, sz: float) -> tuple[float, float, float]:
    return (
        m * (sy**2 + sz**2) / 12.0,
        m * (sx**2 + sz**2) / 12.0,
        m * (sx**2 + sy**2) / 12.0,
    )


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def _box_xml(centre: tuple[float, ...], size: tuple[float, ...], material: str) -> str:
    xyz = " ".join(_fmt(c) for c in centre)
    sz = " ".join(_fmt(s) for s in size)
    geom = f'<geometry><box size="{sz}"/></geometry>'
    return (
        f'    <visual><origin xyz="{xyz}" rpy="0 0 0"/>{geom}'
        f'<material name="{material}"/></visual>\n'
        f'    <collision><origin xyz="{xyz}" rpy="0 0 0"/>{geom}</collision>\n'
    )


def body_boxes(p: MicrowaveParams) -> list[tuple[tuple[float, float, float], tuple[float, ...]]]:
    """(centre, size) of every box of the base link, object frame."""
    d, w, h, t = p.depth, p.width, p.height, p.wall
    inner_h = h - 2 * t
    boxes: list[tuple[tuple[float, float, float], tuple[float, ...]]] = [
        ((0.0, 0.0, t / 2), (d, w, t)),  # bottom
        ((0.0, 0.0, h - t / 2), (d, w, t)),  # top
        ((-d / 2 + t / 2, 0.0, h / 2), (t, w, inner_h)),  # back
        ((t / 2, -(w / 2 - t / 2), h / 2), (d - t, t, inner_h)),  # side -y
        ((t / 2, w / 2 - t / 2, h / 2), (d - t, t, inner_h)),  # side +y
    ]
    if p.panel_width > 0:
        # Solid electronics block on the side opposite the hinge, front flush with the door.
        pw = p.panel_width
        sign = 1.0 if p.hinge == "left" else -1.0
        y_c = sign * (w / 2 - pw / 2)
        x_len = d - t + p.door_thickness
        x_c = (-d / 2 + t + d / 2 + p.door_thickness) / 2
        boxes.append(((x_c, y_c, h / 2), (x_len, pw, inner_h)))
    return boxes


def door_boxes(p: MicrowaveParams) -> list[tuple[tuple[float, float, float], tuple[float, ...]]]:
    """(centre, size) of the door boxes in the door link frame (origin on the hinge line)."""
    wd, h, td = p.door_width, p.height, p.door_thickness
    s = 1.0 if p.hinge == "left" else -1.0  # direction from hinge to free edge along y
    boxes: list[tuple[tuple[float, float, float], tuple[float, ...]]] = [
        ((td / 2, s * wd / 2, h / 2), (td, wd, h)),
    ]
    if p.handle:
        hd = p.handle_depth
        hw = 0.018
        hh = p.handle_height_frac * h
        y = s * (wd - 0.035)
        boxes.append(((td + hd / 2, y, h / 2), (hd, hw, hh)))
    return boxes


def generate_urdf(p: MicrowaveParams, name: str = "microwave") -> str:
    """URDF text of the microwave described by `p` (boxes only, no mesh files)."""
    r, g, b = p.color
    dr, dg, db = p.door_color
    parts = [
        '<?xml version="1.0"?>\n',
        f'<robot name="{name}">\n',
        f'  <material name="body"><color rgba="{_fmt(r)} {_fmt(g)} {_fmt(b)} 1"/></material>\n',
        f'  <material name="door"><color rgba="{_fmt(dr)} {_fmt(dg)} {_fmt(db)} 1"/></material>\n',
        '  <material name="handle"><color rgba="0.85 0.85 0.85 1"/></material>\n',
        '  <link name="body">\n',
        # Base inertial frame == link frame, so pybullet base pose == URDF frame pose.
        '    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="8"/>'
        '<inertia ixx="0.2" ixy="0" ixz="0" iyy="0.2" iyz="0" izz="0.2"/></inertial>\n',
    ]
    for centre, size in body_boxes(p):
        parts.append(_box_xml(centre, size, "body"))
    parts.append("  </link>\n")

    dboxes = door_boxes(p)
    main_c, main_s = dboxes[0]
    ixx, iyy, izz = _box_inertia(p.door_mass, *main_s)
    parts.append('  <link name="door">\n')
    parts.append(
        f'    <inertial><origin xyz="{" ".join(_fmt(c) for c in main_c)}" rpy="0 0 0"/>'
        f'<mass value="{_fmt(p.door_mass)}"/>'
        f'<inertia ixx="{_fmt(ixx)}" ixy="0" ixz="0" iyy="{_fmt(iyy)}" iyz="0" '
        f'izz="{_fmt(izz)}"/></inertial>\n'
    )
    parts.append(_box_xml(main_c, main_s, "door"))
    for centre, size in dboxes[1:]:
        parts.append(_box_xml(centre, size, "handle"))
    parts.append("  </link>\n")

    # Hinge on the -y edge: the door extends towards +y, so opening outwards (+x) is a
    # rotation about -z; on the +y edge it is about +z. Either way positive = open.
    axis_z = -1 if p.hinge == "left" else 1
    parts.append(
        '  <joint name="door_hinge" type="revolute">\n'
        '    <parent link="body"/><child link="door"/>\n'
        f'    <origin xyz="{_fmt(p.depth / 2)} {_fmt(p.hinge_y)} 0" rpy="0 0 0"/>\n'
        f'    <axis xyz="0 0 {axis_z}"/>\n'
        f'    <limit lower="0" upper="{_fmt(p.door_upper)}" effort="50" velocity="5"/>\n'
        f'    <dynamics damping="{_fmt(p.door_damping)}" friction="{_fmt(p.door_friction)}"/>\n'
        "  </joint>\n"
    )
    parts.append("</robot>\n")
    return "".join(parts)
