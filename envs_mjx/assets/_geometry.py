"""Host-side geometry helpers for procedural objects: collision parts, support functions, FPS.

Private to `envs_mjx.assets`. Everything is numpy (float64 unless stated); quaternions are
MuJoCo's `[w, x, y, z]`. A `CollisionPart` is one convex MuJoCo geom in the object frame; the
support function `support(part, d)` (max of `d . x` over the part) gives exact rest heights
and rest orientations for primitives without tessellation error.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

PRIMITIVE_TYPES = ("box", "cylinder", "capsule", "sphere", "ellipsoid")
PART_TYPES = PRIMITIVE_TYPES + ("mesh",)


@dataclasses.dataclass(frozen=True, eq=False)
class CollisionPart:
    """One convex collision geom, placed in the object frame.

    type: one of box|cylinder|capsule|sphere|ellipsoid|mesh.
    size: float64 [3], MuJoCo `size` convention in metres: box half-extents; cylinder and
      capsule (radius, half-length of the axis segment along the part's z, 0); sphere
      (radius, 0, 0); ellipsoid semi-axes; mesh zeros.
    pos: float64 [3], part frame origin in the object frame, metres.
    quat: float64 [4], part frame orientation in the object frame, [w, x, y, z].
    vertices: float64 [V, 3] (V <= the configured hull limit, default 64) in the part frame
      for type == "mesh" (their convex hull is the geom), else None.
    """

    type: str
    size: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    vertices: np.ndarray | None = None


def primitive(type_: str, size, pos=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0)) -> CollisionPart:
    """A primitive part; `size` may be shorter than 3 (padded with zeros)."""
    s = np.zeros(3)
    s[: len(size)] = size
    return CollisionPart(type_, s, np.asarray(pos, float), np.asarray(quat, float), None)


def mesh_part(vertices: np.ndarray) -> CollisionPart:
    """A convex-mesh part whose vertices are given directly in the object frame."""
    return CollisionPart(
        "mesh", np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.asarray(vertices, float)
    )


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """[w, x, y, z] -> rotation matrix [3, 3]."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def mat_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrix [3, 3] -> [w, x, y, z] with w >= 0."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(r).as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation [3, 3] taking unit vector `a` onto unit vector `b`."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1 + 1e-9:  # antiparallel: half-turn about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def support(part: CollisionPart, d: np.ndarray) -> float:
    """max over the part of `d . x` (object frame, metres) for a unit direction `d` [3]."""
    d = np.asarray(d, float)
    if part.type == "mesh":
        r = quat_to_mat(part.quat)
        return float(np.max((part.vertices @ r.T + part.pos) @ d))
    dl = quat_to_mat(part.quat).T @ d  # direction in the part frame
    s = part.size
    base = float(d @ part.pos)
    if part.type == "sphere":
        return base + s[0]
    if part.type == "box":
        return base + float(np.abs(dl) @ s)
    if part.type == "ellipsoid":
        return base + float(np.linalg.norm(dl * s))
    if part.type == "capsule":
        return base + s[1] * abs(dl[2]) + s[0]
    if part.type == "cylinder":
        return base + s[1] * abs(dl[2]) + s[0] * float(np.hypot(dl[0], dl[1]))
    raise ValueError(f"unknown part type {part.type!r}")


def transform_part(part: CollisionPart, r: np.ndarray, t: np.ndarray) -> CollisionPart:
    """The part after the rigid map x -> r @ x + t of the object frame."""
    if part.type == "mesh":
        v = part.vertices @ quat_to_mat(part.quat).T + part.pos
        return mesh_part(v @ r.T + t)
    return dataclasses.replace(
        part, pos=r @ part.pos + t, quat=mat_to_quat(r @ quat_to_mat(part.quat))
    )


def scale_part(part: CollisionPart, s: float) -> CollisionPart:
    """The part after uniform scaling of the object frame by `s`."""
    v = None if part.vertices is None else part.vertices * s
    return dataclasses.replace(part, size=part.size * s, pos=part.pos * s, vertices=v)


def farthest_point_sampling(points: np.ndarray, k: int, start: int = 0) -> np.ndarray:
    """Indices int64 [k] of greedy farthest-point samples of `points` [N, D], from `start`.

    Each step takes the point with the largest distance to the already chosen set (ties go to
    the lowest index), so the result is a deterministic function of (points, k, start).
    """
    points = np.asarray(points, float)
    n = len(points)
    if not 0 < k <= n:
        raise ValueError(f"farthest_point_sampling: k must be in [1, {n}], got {k}")
    idx = np.empty(k, np.int64)
    idx[0] = start
    dist = np.linalg.norm(points - points[start], axis=1)
    for i in range(1, k):
        idx[i] = int(np.argmax(dist))
        dist = np.minimum(dist, np.linalg.norm(points - points[idx[i]], axis=1))
    return idx


def hull_vertices(points: np.ndarray, max_vertices: int) -> np.ndarray:
    """Vertices [V <= max_vertices, 3] of a convex hull approximating that of `points`.

    Hulls with too many vertices keep an FPS subset of their vertices (the hull shrinks
    slightly but keeps its extremes), which bounds MJX's per-mesh collision cost.
    Raises QhullError for degenerate (flat or collinear) point sets.
    """
    pts = np.asarray(points, float)
    v = pts[ConvexHull(pts).vertices]
    if len(v) > max_vertices:
        v = v[farthest_point_sampling(v, max_vertices, start=int(np.argmax(v[:, 2])))]
        v = v[ConvexHull(v).vertices]
    return v


def hull_volume(points: np.ndarray) -> float:
    """Volume of the convex hull of `points` [N, 3], 0.0 when degenerate."""
    try:
        return float(ConvexHull(np.asarray(points, float)).volume)
    except (QhullError, ValueError):
        return 0.0


def primitive_to_mesh(part: CollisionPart, sections: int = 16) -> CollisionPart:
    """A convex-mesh stand-in for a cylinder or ellipsoid part (same frame); others unchanged.

    MJX's JAX backend has no cylinder-box, cylinder-mesh, ellipsoid-box or ellipsoid-mesh
    collision; a convex mesh collides with everything. The stand-in is the polytope cut by
    tangent planes of the primitive (a circumscribed hull), with flat faces normal to the
    part axes: resting on any axis it sits at exactly the primitive's height and is stable
    (a vertex-down polytope would roll). Cylinder: `sections` side planes + 2 caps (2 *
    sections vertices; caps <= 20 vertices, as MJX warns about larger coplanar faces).
    Ellipsoid: 26 planes (axes, face and body diagonals of a cube), 48 vertices.
    """
    if part.type == "cylinder":
        a = 2 * np.pi * np.arange(sections) / sections  # includes 0, pi/2, pi, 3pi/2
        dirs = np.concatenate(
            [np.stack([np.cos(a), np.sin(a), 0 * a], -1), [[0, 0, 1.0], [0, 0, -1.0]]]
        )
    elif part.type == "ellipsoid":
        g = np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1])).reshape(3, -1).T
        g = g[np.any(g != 0, axis=1)].astype(float)
        dirs = g / np.linalg.norm(g, axis=1, keepdims=True)
    else:
        return part
    local = dataclasses.replace(part, pos=np.zeros(3), quat=np.array([1.0, 0, 0, 0]))
    h = np.array([support(local, d) for d in dirs])
    hs = HalfspaceIntersection(np.concatenate([dirs, -h[:, None]], axis=1), np.zeros(3))
    v = hs.intersections
    v = v[ConvexHull(v).vertices]
    return CollisionPart("mesh", np.zeros(3), part.pos, part.quat, v)
