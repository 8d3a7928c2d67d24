"""An observed point cloud as a collision obstacle for the arm planners.

The robot does not have the object's mesh, only the partial cloud it observed (the paper
checks the initial state against that cloud). `cloud_obstacle` turns the cloud into one
static PyBullet body, small octahedra on a voxel grid in one triangle mesh, so `CollisionChecker`,
`solve_ik`, `plan_motion` and `plan_arm_push` take it like any other obstacle body id. It
collides with nothing else in the world (a collision group of its own), so a body left in a
running simulation never pushes the real object; remove it with `remove_cloud_obstacle`, or
use `perceived_obstacle` to have it removed.

What the cloud does not show (the door's hidden side, the inside of the body) is free space
to the planner: a plan against it may still hit the object when executed, and execution
under physics is what tells.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

# an octahedron per occupied voxel: the voxel's size and the distance (m) from its centre to
# the octahedron's vertices (its faces are 1/sqrt(3) of that away, 8.7 mm): on a 1 cm grid
# they leave no gap a fingertip fits through
VOXEL_M = 0.01
RADIUS_M = 0.015
# PyBullet's limit on a mesh shape's vertices, 6 per octahedron
MAX_VOXELS = 131_072 // 6
_OCTA_DIRS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
_OCTA_FACES = np.array(
    [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
)


def voxel_centres(points: Any, voxel: float = VOXEL_M) -> np.ndarray:
    """One point per occupied voxel [M, 3] (the mean of the points in it), sorted by voxel;
    ValueError naming `points` for an empty, non-finite or wrongly shaped cloud."""
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"points must be an [N, 3] array of numbers: {e}") from None
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must have shape [N, 3], got shape {p.shape}")
    if len(p) == 0:
        raise ValueError("points must not be empty (an observed cloud with no points)")
    if not np.all(np.isfinite(p)):
        raise ValueError("points contain NaN or inf")
    if not (np.isfinite(voxel) and voxel > 0):
        raise ValueError(f"voxel must be a finite number > 0, got {voxel!r}")
    keys = np.floor(p / voxel).astype(np.int64)
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    n = int(inv.max()) + 1
    sums = np.zeros((n, 3))
    np.add.at(sums, inv, p)
    return sums / np.bincount(inv, minlength=n)[:, None]


def cloud_obstacle(
    client: Any, points: Any, radius: float = RADIUS_M, voxel: float = VOXEL_M
) -> int:
    """A static body in `client` with an octahedron of vertex distance `radius` at each
    voxel centre of `points` [N, 3] (world frame), as one triangle mesh (a compound of
    spheres is limited to 16 children and a body of 127 links takes 0.5 s to build; the
    mesh takes ~20 ms for 1000 voxels); returns its body id."""
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a finite number > 0, got {radius!r}")
    centres = voxel_centres(points, voxel)
    if len(centres) > MAX_VOXELS:
        raise ValueError(
            f"points cover {len(centres)} voxels of {voxel} m, more than {MAX_VOXELS}: "
            "pass a coarser voxel"
        )
    import pybullet as pb

    vertices = (centres[:, None] + radius * _OCTA_DIRS[None]).reshape(-1, 3)
    indices = (_OCTA_FACES[None] + 6 * np.arange(len(centres))[:, None, None]).reshape(-1)
    shape = client.createCollisionShape(
        pb.GEOM_MESH, vertices=vertices.tolist(), indices=indices.tolist()
    )
    if shape < 0:
        raise RuntimeError(f"PyBullet refused the cloud's mesh ({len(centres)} voxels)")
    body = client.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape)
    # group 0 / mask 0: no contact with anything in the simulation; closest-point queries,
    # which the planners use, ignore the filter
    client.setCollisionFilterGroupMask(body, -1, 0, 0)
    return int(body)


def remove_cloud_obstacle(client: Any, body: int) -> None:
    client.removeBody(int(body))


@contextmanager
def perceived_obstacle(
    client: Any, points: Any, radius: float = RADIUS_M, voxel: float = VOXEL_M
) -> Iterator[int]:
    """`cloud_obstacle` for the duration of a with block, removed however it ends."""
    body = cloud_obstacle(client, points, radius, voxel)
    try:
        yield body
    finally:
        remove_cloud_obstacle(client, body)
