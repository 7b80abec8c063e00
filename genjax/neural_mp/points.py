"""Point-cloud inputs of the Neural MP policy: robot/goal samplers on device, obstacle and
in-hand points on the host.

Robot points come from the data engine's mesh sampler
(`genjax.planning.pointcloud.RobotPointSampler`, "mesh") or from the sphere model
(`spheres.SpherePointSampler`, "spheres"); a trained policy records which one it saw.
Both take `(q, key, in_hand_points, has_in_hand)`, the flag possibly traced, so a batch
mixing problems with and without a held object needs no Python branching. Obstacle points for evaluation come from
`genjax.planning.pointcloud.sample_obstacle_points` when installed, else from trimesh
surface sampling of the problem shapes (area-weighted); in-hand points likewise.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

SAMPLERS = ("mesh", "spheres")
IN_HAND_POINTS = 256


@functools.lru_cache(maxsize=4)
def make_robot_sampler(kind: str, num_points: int) -> Callable:
    """The robot point sampler `(q [7], key, in_hand [M, 3] | None) -> [num_points, 3]`."""
    if kind == "mesh":
        from genjax.planning.pointcloud import RobotPointSampler

        return RobotPointSampler.from_panda(num_points=num_points)
    if kind == "spheres":
        from genjax.neural_mp.spheres import SpherePointSampler

        return SpherePointSampler.from_panda(num_points)
    raise ValueError(f"robot_points: must be one of {list(SAMPLERS)}, got {kind!r}")


def robot_points(
    sampler: Callable, q: jax.Array, key: jax.Array, in_hand: jax.Array, has_in_hand: jax.Array
) -> jax.Array:
    """Robot points [R, 3] at q [7]; the in-hand points [M, 3] (hand frame) take the last
    slots where `has_in_hand` (bool scalar, may be traced). At most R // 4 in-hand points are
    used (the first ones; they are random surface samples), so small clouds keep the arm."""
    r = sampler.num_points
    in_hand = in_hand[: max(1, min(in_hand.shape[0], r // 4))]
    return sampler(q, key, in_hand, has_in_hand)


def _trimesh_shape(shape: dict, base_dir: Path | None):
    import trimesh

    t = shape["type"]
    if t == "box":
        m = trimesh.creation.box(extents=2.0 * np.asarray(shape["half_extents"]))
    elif t == "sphere":
        m = trimesh.creation.icosphere(subdivisions=3, radius=shape["radius"])
    elif t == "cylinder":
        m = trimesh.creation.cylinder(radius=shape["radius"], height=2.0 * shape["half_length"])
    else:
        p = Path(shape["path"])
        if not p.is_absolute() and base_dir is not None:
            p = base_dir / p
        m = trimesh.load(str(p), force="mesh")
        s = shape["scale"]
        m.apply_scale(np.asarray(s if isinstance(s, list) else [s] * 3, float))
    tf = np.eye(4)
    tf[:3, :3] = _quat_mat(shape.get("quaternion_wxyz", [1.0, 0.0, 0.0, 0.0]))
    tf[:3, 3] = shape["position"]
    m.apply_transform(tf)
    return m


def _quat_mat(q) -> np.ndarray:
    w, x, y, z = (float(v) for v in q)
    n = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def sample_shape_points(
    shapes, num_points: int, seed: int, base_dir: str | Path | None = None
) -> np.ndarray:
    """float32 [num_points, 3] sampled uniformly by area on the surfaces of shape dicts
    (problem JSON format, in their own frame)."""
    import trimesh

    bd = None if base_dir is None else Path(base_dir)
    meshes = [_trimesh_shape(s, bd) for s in shapes]
    if not meshes:
        return np.full((num_points, 3), 1e3, np.float32)  # far away: no obstacle
    merged = trimesh.util.concatenate(meshes)
    pts, _ = trimesh.sample.sample_surface(merged, num_points, seed=seed)
    return np.asarray(pts, np.float32)


def obstacle_points(
    obstacles, num_points: int, seed: int, base_dir: str | Path | None = None
) -> np.ndarray:
    """Obstacle cloud [num_points, 3] for a problem: the data engine's sampler if present."""
    try:
        from genjax.planning.pointcloud import sample_obstacle_points
    except ImportError:
        return sample_shape_points(obstacles, num_points, seed, base_dir)
    pts = sample_obstacle_points(list(obstacles), num_points, seed, base_dir)
    return np.asarray(pts, np.float32)


def in_hand_points(
    shape: dict, num_points: int, seed: int, base_dir: str | Path | None = None
) -> np.ndarray:
    """Surface points [num_points, 3] of the held object in the hand frame (the data
    engine's shape sampler if present, as its shards store them)."""
    try:
        from genjax.planning.pointcloud import sample_shape_surface
    except ImportError:
        return sample_shape_points([shape], num_points, seed, base_dir)
    rng = np.random.default_rng(seed)
    return np.asarray(sample_shape_surface(shape, num_points, rng, base_dir), np.float32)


def bounding_box(
    shape: dict, base_dir: str | Path | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centre [3], quat wxyz [4], half extents [3]) of a cuboid bounding `shape` in its
    parent frame: exact for boxes, tight for cylinders/spheres, the mesh's local AABB."""
    t = shape["type"]
    pos = np.asarray(shape["position"], np.float64)
    quat = np.asarray(shape.get("quaternion_wxyz", [1.0, 0.0, 0.0, 0.0]), np.float64)
    if t == "box":
        half = np.asarray(shape["half_extents"], np.float64)
    elif t == "cylinder":
        half = np.array([shape["radius"], shape["radius"], shape["half_length"]], np.float64)
    elif t == "sphere":
        half = np.full(3, shape["radius"], np.float64)
    else:
        local = dict(shape, position=[0.0, 0.0, 0.0], quaternion_wxyz=[1.0, 0.0, 0.0, 0.0])
        lo, hi = _trimesh_shape(local, None if base_dir is None else Path(base_dir)).bounds
        half = (hi - lo) / 2
        pos = pos + _quat_mat(quat) @ ((hi + lo) / 2)
    return pos.astype(np.float32), quat.astype(np.float32), half.astype(np.float32)


__all__ = [
    "IN_HAND_POINTS",
    "SAMPLERS",
    "bounding_box",
    "in_hand_points",
    "make_robot_sampler",
    "obstacle_points",
    "robot_points",
    "sample_shape_points",
]
