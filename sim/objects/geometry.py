"""URDF geometry parsing and area-weighted surface sampling.

Used for complete surface clouds (decoder targets) and for the scripted push policy, which
needs the door's shape. Works on any URDF: boxes, cylinders, spheres and OBJ / STL meshes.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Primitive:
    """One geometry element of a link, expressed as triangles in the link frame."""

    kind: str
    triangles: np.ndarray  # [F, 3, 3] in the URDF link frame

    @property
    def area(self) -> float:
        return float(_tri_areas(self.triangles).sum())


@dataclass
class LinkGeometry:
    name: str
    primitives: list[Primitive] = field(default_factory=list)

    @property
    def triangles(self) -> np.ndarray:
        if not self.primitives:
            return np.zeros((0, 3, 3))
        return np.concatenate([p.triangles for p in self.primitives], axis=0)


def rpy_to_matrix(rpy: tuple[float, float, float]) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _parse_origin(el: ET.Element | None) -> np.ndarray:
    t = np.eye(4)
    if el is None:
        return t
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in el.get("rpy", "0 0 0").split()]
    t[:3, :3] = rpy_to_matrix((rpy[0], rpy[1], rpy[2]))
    t[:3, 3] = xyz
    return t


def _box_tris(size: np.ndarray) -> np.ndarray:
    hx, hy, hz = size / 2
    v = np.array(
        [[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    )
    # vertex index = 4*ix + 2*iy + iz
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = []
    for a, b, c, d in quads:
        tris.append([v[a], v[b], v[c]])
        tris.append([v[a], v[c], v[d]])
    return np.asarray(tris, dtype=np.float64)


def _cylinder_tris(radius: float, length: float, n: int = 24) -> np.ndarray:
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=1)
    tris = []
    for i in range(n):
        j = (i + 1) % n
        a0 = [*ring[i], -length / 2]
        b0 = [*ring[j], -length / 2]
        a1 = [*ring[i], length / 2]
        b1 = [*ring[j], length / 2]
        tris += [[a0, b0, b1], [a0, b1, a1]]
        tris += [[[0, 0, -length / 2], b0, a0], [[0, 0, length / 2], a1, b1]]
    return np.asarray(tris, dtype=np.float64)


def _sphere_tris(radius: float, n: int = 12) -> np.ndarray:
    th = np.linspace(0, np.pi, n + 1)
    ph = np.linspace(0, 2 * np.pi, 2 * n + 1)
    tris = []

    def pt(t: float, p: float) -> list[float]:
        return [
            radius * math.sin(t) * math.cos(p),
            radius * math.sin(t) * math.sin(p),
            radius * math.cos(t),
        ]

    for i in range(n):
        for j in range(2 * n):
            a, b = pt(th[i], ph[j]), pt(th[i + 1], ph[j])
            c, d = pt(th[i + 1], ph[j + 1]), pt(th[i], ph[j + 1])
            tris += [[a, b, c], [a, c, d]]
    return np.asarray(tris, dtype=np.float64)


def load_mesh_triangles(path: str) -> np.ndarray:
    """Triangles [F,3,3] of an OBJ or STL file."""
    ext = os.path.splitext(path)[1].lower()
    if ext == ".obj":
        verts: list[list[float]] = []
        faces: list[list[int]] = []
        with open(path, encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("v "):
                    verts.append([float(x) for x in line.split()[1:4]])
                elif line.startswith("f "):
                    idx = [int(tok.split("/")[0]) for tok in line.split()[1:]]
                    idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                    for k in range(1, len(idx) - 1):  # fan-triangulate polygons
                        faces.append([idx[0], idx[k], idx[k + 1]])
        if not faces:
            return np.zeros((0, 3, 3))
        return np.asarray(verts)[np.asarray(faces)]
    if ext == ".stl":
        with open(path, "rb") as f:
            data = f.read()
        if data[:5].lower() == b"solid" and b"facet" in data[:1000]:
            pts = [
                [float(x) for x in ln.split()[1:4]]
                for ln in data.decode("utf-8", "replace").splitlines()
                if ln.strip().startswith("vertex")
            ]
            return np.asarray(pts).reshape(-1, 3, 3)
        n = int(np.frombuffer(data[80:84], dtype="<u4")[0])
        rec = np.frombuffer(
            data[84 : 84 + 50 * n],
            dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]),
        )
        return rec["v"].astype(np.float64)
    raise ValueError(f"unsupported mesh format {ext!r} ({path}); use .obj or .stl")


def _resolve_mesh(filename: str, urdf_dir: str) -> str:
    if filename.startswith("package://"):
        filename = filename[len("package://") :]
    if filename.startswith("file://"):
        filename = filename[len("file://") :]
    return filename if os.path.isabs(filename) else os.path.join(urdf_dir, filename)


def parse_link_geometry(urdf_path: str, use: str = "collision") -> dict[str, LinkGeometry]:
    """Geometry of every link (collision elements, falling back to visual ones)."""
    root = ET.parse(urdf_path).getroot()
    urdf_dir = os.path.dirname(os.path.abspath(urdf_path))
    out: dict[str, LinkGeometry] = {}
    for link in root.findall("link"):
        name = link.get("name", "")
        lg = LinkGeometry(name)
        elems = link.findall(use) or link.findall("visual" if use == "collision" else "collision")
        for el in elems:
            geom = el.find("geometry")
            if geom is None or len(geom) == 0:
                continue
            g = geom[0]
            tf = _parse_origin(el.find("origin"))
            if g.tag == "box":
                tris = _box_tris(np.array([float(v) for v in g.get("size", "0 0 0").split()]))
            elif g.tag == "cylinder":
                tris = _cylinder_tris(float(g.get("radius", 0)), float(g.get("length", 0)))
            elif g.tag == "sphere":
                tris = _sphere_tris(float(g.get("radius", 0)))
            elif g.tag == "mesh":
                tris = load_mesh_triangles(_resolve_mesh(g.get("filename", ""), urdf_dir))
                scale = np.array([float(v) for v in g.get("scale", "1 1 1").split()])
                tris = tris * scale
            else:
                continue
            tris = tris @ tf[:3, :3].T + tf[:3, 3]
            lg.primitives.append(Primitive(g.tag, tris))
        out[name] = lg
    return out


def _tri_areas(tris: np.ndarray) -> np.ndarray:
    if len(tris) == 0:
        return np.zeros(0)
    return 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)


def sample_triangles(tris: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """`n` points uniformly (area-weighted) on the triangle soup `tris`."""
    areas = _tri_areas(tris)
    if len(tris) == 0 or areas.sum() <= 0:
        raise ValueError("cannot sample a surface with zero area")
    idx = rng.choice(len(tris), size=n, p=areas / areas.sum())
    u = rng.random((n, 2))
    flip = u.sum(axis=1) > 1
    u[flip] = 1 - u[flip]
    t = tris[idx]
    return t[:, 0] + u[:, :1] * (t[:, 1] - t[:, 0]) + u[:, 1:] * (t[:, 2] - t[:, 0])


def sample_links(
    geoms: dict[str, LinkGeometry], n: int, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """Split `n` area-weighted samples across links; returns link name -> points (link frame)."""
    names = [k for k, g in geoms.items() if g.primitives]
    areas = np.array([_tri_areas(geoms[k].triangles).sum() for k in names])
    if len(names) == 0 or areas.sum() <= 0:
        raise ValueError("URDF has no sampleable geometry")
    counts = rng.multinomial(n, areas / areas.sum())
    return {
        k: sample_triangles(geoms[k].triangles, int(c), rng) if c > 0 else np.zeros((0, 3))
        for k, c in zip(names, counts, strict=True)
    }
