"""Procedural door/drawer handles (ManipGen's PartNet handles, generated offline), host side.

A `HandleAsset` lives in the *handle frame*: origin on the door/drawer front face at the
mount point, +x out of the face (towards the robot: pulling along +x opens), +z up, +y along
the face. Families: straight `bar` on two posts, rectangular `u_pull`, arched `d_pull`
(capsule segments on a half-ellipse), `t_bar` (stem + crossbar), `knob` (stem + ball) and
`edge` (a recessed-edge lip: a thin plate standing off the face). Collision parts are MJX
primitives only (box, capsule, sphere: they collide with the Panda's pads, hand capsule and
the box panels); the visual mesh is their manifold3d union (watertight, used for antipodal
ray casts and key-points). Elongated handles are built horizontal (long axis along y) and
rotated a quarter turn about x when `vertical` (doors' default).

`sample_handle_grasps` reuses the pick antipodal sampler by viewing the handle in a frame
where the face normal is +z (the face plays the table: approaches point into it and the
3-box hand must stay in front of it), then maps the grasps back to the handle frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

from envs_mjx.assets._geometry import (
    CollisionPart,
    farthest_point_sampling,
    mat_to_quat,
    primitive,
    rotation_between,
    transform_part,
)
from envs_mjx.assets._grasps import GraspConfig, Grasps, sample_antipodal_grasps
from envs_mjx.core.config import ConfigError

HANDLE_FAMILIES: tuple[str, ...] = ("bar", "u_pull", "d_pull", "t_bar", "knob", "edge")

#: Sampling frame (face normal = +z) -> handle frame (face normal = +x): a cyclic axis map.
_S_TO_H = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@dataclasses.dataclass(frozen=True, eq=False)
class HandleAsset:
    """One handle in its handle frame (metres; see module docstring).

    parts: MJX-primitive collision parts (box/capsule/sphere).
    mesh: watertight visual mesh (union of the parts).
    keypoints: float32 [16, 3] FPS points on the mesh surface.
    depth: m, how far the handle stands off the face (max x).
    grip_centre: float64 [3], centre of the graspable part (where start poses aim).
    """

    name: str
    family: str
    vertical: bool
    parts: tuple[CollisionPart, ...]
    mesh: trimesh.Trimesh
    keypoints: np.ndarray
    depth: float
    grip_centre: np.ndarray
    mass: float = 0.1


def _capsule(p0, p1, r) -> tuple[CollisionPart, trimesh.Trimesh]:
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    hl = float(np.linalg.norm(d)) / 2
    rot = rotation_between(np.array([0.0, 0.0, 1.0]), d / (2 * hl))
    mid = (p0 + p1) / 2
    part = primitive("capsule", (r, hl), pos=mid, quat=mat_to_quat(rot))
    m = trimesh.creation.capsule(height=2 * hl, radius=r, count=[24, 12])
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rot, mid
    m.apply_transform(t)
    return part, m


def _box(centre, half) -> tuple[CollisionPart, trimesh.Trimesh]:
    m = trimesh.creation.box(extents=2 * np.asarray(half, float))
    m.apply_translation(centre)
    return primitive("box", half, pos=centre), m


def _sphere(centre, r) -> tuple[CollisionPart, trimesh.Trimesh]:
    m = trimesh.creation.icosphere(subdivisions=2, radius=r)
    m.apply_translation(centre)
    return primitive("sphere", (r,), pos=centre), m


def _bar(rng):
    length, r = rng.uniform(0.08, 0.20), rng.uniform(0.006, 0.011)
    s = rng.uniform(0.035, 0.05)  # standoff of the bar axis from the face
    e = length / 2 - rng.uniform(0.01, 0.02)
    pieces = [_capsule((s, -length / 2 + r, 0), (s, length / 2 - r, 0), r)]
    pieces += [
        _capsule((0.8 * r, y, 0), (s, y, 0), 0.8 * r) for y in (-e, e)
    ]  # caps end on the face
    return pieces, np.array([s, 0.0, 0.0])


def _u_pull(rng):
    length, t = rng.uniform(0.08, 0.18), rng.uniform(0.008, 0.016)
    s = rng.uniform(0.035, 0.05)
    w = rng.uniform(0.008, 0.014)  # section height (z)
    pieces = [_box((s, 0, 0), (t / 2, length / 2, w / 2))]
    leg = (s - t / 2) / 2
    pieces += [_box((leg, y * (length / 2 - t / 2), 0), (leg, t / 2, w / 2)) for y in (-1, 1)]
    return pieces, np.array([s, 0.0, 0.0])


def _d_pull(rng, n_seg: int = 6):
    length, r = rng.uniform(0.08, 0.16), rng.uniform(0.006, 0.010)
    s = rng.uniform(0.035, 0.055)  # arch height
    a = np.linspace(0.0, np.pi, n_seg + 1)
    pts = np.stack([r + (s - r) * np.sin(a), -length / 2 * np.cos(a), 0 * a], -1)
    pieces = [_capsule(pts[i], pts[i + 1], r) for i in range(n_seg)]
    return pieces, np.array([s, 0.0, 0.0])


def _t_bar(rng):
    length, r = rng.uniform(0.05, 0.10), rng.uniform(0.006, 0.010)
    s = rng.uniform(0.035, 0.05)
    rs = rng.uniform(0.006, 0.009)
    pieces = [
        _capsule((rs, 0, 0), (s, 0, 0), rs),
        _capsule((s, -length / 2 + r, 0), (s, length / 2 - r, 0), r),
    ]
    return pieces, np.array([s, 0.0, 0.0])


def _knob(rng):
    rad = rng.uniform(0.014, 0.024)
    s = rng.uniform(0.03, 0.045) + rad  # ball centre
    rs = rng.uniform(0.006, 0.009)
    pieces = [_capsule((rs, 0, 0), (s - rad * 0.5, 0, 0), rs), _sphere((s, 0, 0), rad)]
    return pieces, np.array([s, 0.0, 0.0])


def _edge(rng):
    length, th = rng.uniform(0.08, 0.20), rng.uniform(0.008, 0.015)
    p = rng.uniform(0.03, 0.045)  # how far the lip stands off the face
    return [_box((p / 2, 0, 0), (p / 2, length / 2, th / 2))], np.array([p - 0.01, 0.0, 0.0])


_BUILDERS = {
    "bar": _bar,
    "u_pull": _u_pull,
    "d_pull": _d_pull,
    "t_bar": _t_bar,
    "knob": _knob,
    "edge": _edge,
}


def make_handle(
    family: str, seed: int, vertical: bool = False, name: str | None = None, num_keypoints: int = 16
) -> HandleAsset:
    """One procedural handle of `family`, deterministic in `seed` (sizes in metres)."""
    if family not in _BUILDERS:
        raise ConfigError(f"handle_family: must be one of {list(HANDLE_FAMILIES)}, got {family!r}")
    rng = np.random.default_rng(seed)
    pieces, centre = _BUILDERS[family](rng)
    parts = [p for p, _ in pieces]
    meshes = [m for _, m in pieces]
    if vertical:
        rot = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # +y -> +z about x
        parts = [transform_part(p, rot, np.zeros(3)) for p in parts]
        t = np.eye(4)
        t[:3, :3] = rot
        for m in meshes:
            m.apply_transform(t)
        centre = rot @ centre
    mesh = meshes[0] if len(meshes) == 1 else trimesh.boolean.union(meshes, engine="manifold")
    pts, _ = trimesh.sample.sample_surface(mesh, 2048, seed=int(rng.integers(2**31)))
    kp = pts[farthest_point_sampling(pts, num_keypoints, start=int(rng.integers(len(pts))))]
    vol = float(mesh.volume) if mesh.is_watertight else float(mesh.convex_hull.volume)
    return HandleAsset(
        name=name or f"{family}_{seed}{'_v' if vertical else ''}",
        family=family,
        vertical=vertical,
        parts=tuple(parts),
        mesh=mesh,
        keypoints=kp.astype(np.float32),
        depth=float(mesh.vertices[:, 0].max()),
        grip_centre=np.asarray(centre, float),
        mass=max(0.02, 2700.0 * vol),
    )


@dataclasses.dataclass(frozen=True)
class _FaceView:
    """What `sample_antipodal_grasps` reads: the mesh with the face as the table (z = 0)."""

    mesh: trimesh.Trimesh
    rest_height: float = 0.0


def sample_handle_grasps(
    handle: HandleAsset, n: int, rng: np.random.Generator, cfg: GraspConfig | None = None
) -> Grasps:
    """Up to `n` antipodal pre-grasps of `handle` in the handle frame (pos = contact centre,
    rot columns = gripper x, y (closing), z (approach); approaches point into the face)."""
    m = handle.mesh.copy()
    t = np.eye(4)
    t[:3, :3] = _S_TO_H.T  # handle -> sampling frame
    m.apply_transform(t)
    g = sample_antipodal_grasps(_FaceView(m), n, rng, cfg)
    if len(g) == 0:
        return g
    pos = (g.pos.astype(np.float64) @ _S_TO_H.T).astype(np.float32)
    rot = np.einsum("ij,njk->nik", _S_TO_H, g.rot.astype(np.float64)).astype(np.float32)
    return Grasps(pos, rot, g.width)
