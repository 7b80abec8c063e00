"""Procedural rigid objects for the ManipGen pick skill (host side: numpy, trimesh, MjSpec).

The thesis trains on 3.5K UniDexGrasp objects (longest side 0.06-0.30 m); offline we build
them procedurally from a seed (`generate_objects`) or load a user folder of meshes
(`load_mesh_folder`). An `ObjectAsset` carries a visual mesh, convex collision parts (MuJoCo
primitives where the family allows it: MJX collides those far faster than meshes; otherwise
convex meshes of at most 64 vertices), mass properties, 16 FPS key-points and its rest height.
The object frame has its origin at the centre of mass and is oriented so that the identity
orientation is the object's most stable rest pose on a table (z up): placing the body at
`z = rest_height` with identity quaternion puts it at rest on a plane at z = 0.
`add_object` puts an asset into an `mujoco.MjSpec`; grasp sampling lives in `_grasps` and is
re-exported here. Nothing here needs JAX; new objects mean a new model.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np
import trimesh

from envs_mjx.assets import _shapes
from envs_mjx.assets._geometry import (
    PRIMITIVE_TYPES,
    CollisionPart,
    farthest_point_sampling,
    hull_vertices,
    hull_volume,
    mesh_part,
    primitive_to_mesh,
    rotation_between,
    scale_part,
    support,
    transform_part,
)
from envs_mjx.assets._grasps import GraspConfig, Grasps, filter_grasps, sample_antipodal_grasps
from envs_mjx.core.config import ConfigError, field, validate

FAMILIES: tuple[str, ...] = tuple(_shapes.BUILDERS)
PRIMITIVE_FAMILIES: tuple[str, ...] = ("box", "cylinder", "capsule", "sphere", "ellipsoid")

__all__ = [
    "FAMILIES",
    "PRIMITIVE_FAMILIES",
    "CollisionPart",
    "GraspConfig",
    "Grasps",
    "ObjectAsset",
    "ObjectConfig",
    "add_object",
    "farthest_point_sampling",
    "filter_grasps",
    "generate_objects",
    "load_mesh_folder",
    "make_object",
    "sample_antipodal_grasps",
]


@dataclasses.dataclass(frozen=True)
class ObjectConfig:
    """How procedural and loaded objects are built."""

    families: tuple[str, ...] = field(
        FAMILIES, doc="shape families generate_objects cycles through"
    )
    size_range: tuple[float, float] = field(
        (0.06, 0.30), low=0.005, high=2.0, doc="longest bounding-box side is sampled in [lo, hi], m"
    )
    density: float = field(500.0, low=1.0, high=20000.0, doc="object density, kg/m^3")
    num_keypoints: int = field(16, low=1, high=1024, doc="FPS key-points on the surface")
    surface_samples: int = field(
        2048, low=16, high=100000, doc="surface samples FPS chooses the key-points from"
    )
    max_hull_vertices: int = field(
        64, low=4, high=1024, doc="vertex cap of each convex collision mesh (MJX cost)"
    )
    max_convex_parts: int = field(8, low=1, high=64, doc="CoACD part cap for non-convex meshes")
    coacd_threshold: float = field(
        0.05, low=0.01, high=1.0, doc="CoACD concavity threshold (smaller: more parts)"
    )
    convex_tolerance: float = field(
        0.02,
        low=0.0,
        high=0.5,
        doc="a loaded mesh whose volume is within this fraction of its hull's is treated convex",
    )


@dataclasses.dataclass(frozen=True, eq=False)
class ObjectAsset:
    """One rigid object, in its object frame (origin at the centre of mass, metres).

    name: unique-ish identifier (family + index, or the mesh file's stem).
    family: shape family (`FAMILIES`) or "mesh" for loaded files.
    mesh: visual trimesh.Trimesh (watertight for procedural families).
    parts: convex collision parts; primitive families have exactly one primitive part.
    mass: kg (density * volume; the convex hull's volume for non-watertight meshes).
    inertia: float64 [3, 3], kg m^2 about the centre of mass, object axes.
    keypoints: float32 [K, 3] (K = 16 by default) FPS points on the visual surface.
    rest_height: m, height of the object-frame origin above a table it rests on with identity
      orientation, i.e. minus the lowest z of the collision geometry.
    extents: float64 [3], axis-aligned bounding-box sides of the visual mesh, m.
    """

    name: str
    family: str
    mesh: trimesh.Trimesh
    parts: tuple[CollisionPart, ...]
    mass: float
    inertia: np.ndarray
    keypoints: np.ndarray
    rest_height: float
    extents: np.ndarray

    @property
    def is_primitive(self) -> bool:
        """True when the collision geometry is a single MuJoCo primitive."""
        return len(self.parts) == 1 and self.parts[0].type in PRIMITIVE_TYPES


def _lowest(parts: Sequence[CollisionPart], d: np.ndarray) -> float:
    return max(support(p, d) for p in parts)


def _rest_rotation(mesh: trimesh.Trimesh, parts: Sequence[CollisionPart]) -> np.ndarray:
    """Rotation [3, 3] putting the most stable face (lowest centre of mass) down.

    Candidates are the body axes (exact rest directions of primitives) and the facet normals
    of the convex hulls of the visual and collision geometry; among them the direction with
    the smallest support distance from the origin (= centre of mass) wins. For a polytope the
    nearest facet is always a stable rest, and smooth primitives rest on an axis.
    """
    cands = [np.eye(3), -np.eye(3), mesh.convex_hull.face_normals]
    verts = [p.vertices for p in parts if p.type == "mesh"]
    if verts:
        cands.append(trimesh.convex.convex_hull(np.concatenate(verts)).face_normals)
    dirs = np.concatenate(cands)
    h = np.array([_lowest(parts, d) for d in dirs])
    best = int(np.argmin(h + 1e-9 * np.arange(len(h))))  # stable ties: earlier candidates win
    return rotation_between(dirs[best], np.array([0.0, 0.0, -1.0]))


def _mass_mesh(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    if mesh.is_watertight and mesh.volume > 0:
        return mesh
    return mesh.convex_hull


def _finalize(
    name: str,
    family: str,
    mesh: trimesh.Trimesh,
    parts: list[CollisionPart],
    target_longest,
    cfg: ObjectConfig,
    seed: int,
) -> ObjectAsset:
    """Recentre at the centre of mass, rotate to the rest pose, scale, then measure.

    `target_longest(longest_side) -> longest side wanted` (m) is applied after the rotation
    so the reported size is that of the final object frame.
    """
    mesh = mesh.copy()
    com = np.asarray(_mass_mesh(mesh).center_mass, float)
    parts = [transform_part(p, np.eye(3), -com) for p in parts]
    mesh.apply_translation(-com)
    r = _rest_rotation(mesh, parts)
    parts = [transform_part(p, r, np.zeros(3)) for p in parts]
    t = np.eye(4)
    t[:3, :3] = r
    mesh.apply_transform(t)
    s = float(target_longest(float(mesh.extents.max()))) / float(mesh.extents.max())
    mesh.apply_scale(s)
    parts = [scale_part(p, s) for p in parts]
    # Rotation/scaling moved no mass, but re-measure so the origin is the COM to float error.
    mm = _mass_mesh(mesh)
    pts, _ = trimesh.sample.sample_surface(mesh, cfg.surface_samples, seed=seed)
    rng = np.random.default_rng(seed)
    kp = pts[farthest_point_sampling(pts, cfg.num_keypoints, start=int(rng.integers(len(pts))))]
    return ObjectAsset(
        name=name,
        family=family,
        mesh=mesh,
        parts=tuple(parts),
        mass=float(mm.volume * cfg.density),
        inertia=np.asarray(mm.moment_inertia, float) * cfg.density / float(mm.density),
        keypoints=kp.astype(np.float32),
        rest_height=float(_lowest(parts, np.array([0.0, 0.0, -1.0]))),
        extents=np.asarray(mesh.extents, float).copy(),
    )


def make_object(
    family: str, seed: int, name: str | None = None, cfg: ObjectConfig | None = None
) -> ObjectAsset:
    """One procedural object of `family`, deterministic in `seed`; size from cfg.size_range."""
    cfg = validate(cfg or ObjectConfig())
    if family not in _shapes.BUILDERS:
        raise ConfigError(f"family: must be one of {list(FAMILIES)}, got {family!r}")
    rng = np.random.default_rng(seed)
    lo, hi = cfg.size_range
    longest = float(rng.uniform(lo, hi))
    mesh, parts = _shapes.BUILDERS[family](rng, cfg.max_hull_vertices)
    return _finalize(
        name or f"{family}_{seed}",
        family,
        mesh,
        parts,
        lambda _: longest,
        cfg,
        int(rng.integers(2**31)),
    )


def generate_objects(
    n: int,
    seed: int,
    families: Sequence[str] | None = None,
    size_range: tuple[float, float] | None = None,
    cfg: ObjectConfig | None = None,
) -> list[ObjectAsset]:
    """`n` procedural objects, deterministic in `seed`; families are cycled in order.

    `families` / `size_range` override the config's fields when given. Object i draws from
    its own child seed, so object i is the same whatever `n` is.
    """
    cfg = cfg or ObjectConfig()
    over = {}
    if families is not None:
        over["families"] = tuple(families)
    if size_range is not None:
        over["size_range"] = tuple(size_range)
    cfg = validate(dataclasses.replace(cfg, **over))
    if not cfg.families:
        raise ConfigError("families: must name at least one family")
    for f in cfg.families:
        if f not in _shapes.BUILDERS:
            raise ConfigError(f"families: must be among {list(FAMILIES)}, got {f!r}")
    lo, hi = cfg.size_range
    if not lo <= hi:
        raise ConfigError(f"size_range: lo must be <= hi, got {cfg.size_range!r}")
    seeds = np.random.SeedSequence(seed).generate_state(max(n, 1), dtype=np.uint32)[:n]
    out = []
    for i, s in enumerate(seeds):
        fam = cfg.families[i % len(cfg.families)]
        out.append(make_object(fam, int(s), name=f"{fam}_{i:04d}", cfg=cfg))
    return out


def _check_mesh(path: Path) -> trimesh.Trimesh:
    """Loads one mesh file or raises a one-line ValueError naming it."""
    try:
        raw = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(f"{path}: unreadable mesh ({msg})") from None
    if not isinstance(raw, trimesh.Trimesh) or len(raw.vertices) == 0 or len(raw.faces) == 0:
        raise ValueError(f"{path}: empty mesh (no vertices or faces)")
    if not np.all(np.isfinite(raw.vertices)):
        raise ValueError(f"{path}: non-finite vertex coordinates")
    mesh = trimesh.Trimesh(raw.vertices, raw.faces, process=True)
    # Relative test: a flat sheet has hull volume ~0 whatever its size.
    if len(mesh.faces) == 0 or hull_volume(mesh.vertices) <= 1e-9 * float(mesh.extents.max()) ** 3:
        raise ValueError(f"{path}: zero-volume mesh (flat or degenerate)")
    return mesh


def load_mesh_folder(
    path: str | Path,
    scale: float | tuple[float, float] | bool | None = None,
    cfg: ObjectConfig | None = None,
) -> list[ObjectAsset]:
    """Every `.obj` / `.stl` in `path` (sorted by name) as an ObjectAsset of family "mesh".

    scale: None/False keeps file units (metres assumed); a float multiplies; True fits the
    longest side into cfg.size_range (clipped, not resampled); a (lo, hi) pair fits into it.
    Convex meshes get one hull part; others are decomposed by CoACD. A bad file (unreadable,
    empty, zero volume, non-finite vertices) raises ValueError naming it.
    """
    cfg = validate(cfg or ObjectConfig())
    folder = Path(path)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a directory")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".obj", ".stl"))
    if not files:
        raise ValueError(f"{folder}: no .obj or .stl meshes")
    if scale is True:
        scale = cfg.size_range
    if scale is None or scale is False:

        def fit(longest):
            return longest
    elif isinstance(scale, (int, float)):
        if not scale > 0:
            raise ConfigError(f"scale: must be > 0, got {scale!r}")

        def fit(longest, k=float(scale)):
            return longest * k
    else:
        lo, hi = (float(v) for v in scale)

        def fit(longest, lo=lo, hi=hi):
            return float(np.clip(longest, lo, hi))

    out = []
    for i, f in enumerate(files):
        mesh = _check_mesh(f)
        hv = hull_volume(mesh.vertices)
        convex = mesh.is_watertight and mesh.volume >= (1 - cfg.convex_tolerance) * hv
        if convex:
            parts = [mesh_part(hull_vertices(mesh.vertices, cfg.max_hull_vertices))]
        else:
            parts = _shapes.decompose(
                mesh,
                cfg.max_hull_vertices,
                cfg.max_convex_parts,
                seed=i,
                threshold=cfg.coacd_threshold,
            )
            if not parts:
                parts = [mesh_part(hull_vertices(mesh.vertices, cfg.max_hull_vertices))]
        out.append(_finalize(f.stem, "mesh", mesh, parts, fit, cfg, seed=i))
    return out


_GEOM_TYPE = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
    "mesh": mujoco.mjtGeom.mjGEOM_MESH,
}


def add_object(
    spec: mujoco.MjSpec,
    asset: ObjectAsset,
    name: str,
    pos=(0.0, 0.0, 0.0),
    quat=(1.0, 0.0, 0.0, 0.0),
    contype: int = 1,
    conaffinity: int = 1,
    free: bool = True,
    parent=None,
    rgba=(0.8, 0.5, 0.3, 1.0),
    mjx_compatible: bool = True,
):
    """Adds `asset` to `spec` as body `name` (under `parent`, default the worldbody).

    Adds: freejoint f"{name}_joint" when `free`; collision geoms f"{name}_col{i}" (group 3,
    invisible); one visual mesh geom f"{name}_visual" (group 2, contype = conaffinity = 0,
    no mass); site f"{name}_site" at the object frame; mesh assets f"{name}_mesh{i}" and
    f"{name}_visual". Mass and inertia are set explicitly from the asset. pos [3] m and quat
    [4] wxyz place the object frame. Returns the new mujoco.MjsBody.

    mjx_compatible: MJX's JAX backend cannot collide cylinders or ellipsoids with boxes or
    meshes (`put_model` raises), so such parts become convex meshes circumscribing them (32
    or 48 vertices, flat faces tangent at the part axes, so rest heights are unchanged);
    spheres, capsules and boxes stay primitives. False keeps every primitive
    (CPU MuJoCo, MJX-Warp, or scenes whose other geoms are planes/spheres/capsules).
    """
    taken = {m.name for m in spec.meshes}
    wanted = {f"{name}_visual"} | {f"{name}_mesh{i}" for i in range(len(asset.parts))}
    if taken & wanted:
        raise ValueError(f"{name}: mesh names already in the spec: {sorted(taken & wanted)}")
    body = (parent or spec.worldbody).add_body(name=name, pos=list(pos), quat=list(quat))
    body.explicitinertial = True
    body.mass = asset.mass
    body.ipos = [0.0, 0.0, 0.0]
    i_ = asset.inertia
    body.fullinertia = [i_[0, 0], i_[1, 1], i_[2, 2], i_[0, 1], i_[0, 2], i_[1, 2]]
    if free:
        body.add_freejoint(name=f"{name}_joint")
    for i, p in enumerate(asset.parts):
        if mjx_compatible:
            p = primitive_to_mesh(p)
        g = body.add_geom(
            name=f"{name}_col{i}",
            type=_GEOM_TYPE[p.type],
            pos=list(p.pos),
            quat=list(p.quat),
            contype=contype,
            conaffinity=conaffinity,
            group=3,
            rgba=[0.5, 0.5, 0.5, 0.0],
        )
        if p.type == "mesh":
            spec.add_mesh(name=f"{name}_mesh{i}", uservert=p.vertices.ravel().tolist())
            g.meshname = f"{name}_mesh{i}"
        else:
            g.size = list(p.size)
    vm = spec.add_mesh(
        name=f"{name}_visual",
        uservert=np.asarray(asset.mesh.vertices).ravel().tolist(),
        userface=np.asarray(asset.mesh.faces).ravel().astype(int).tolist(),
    )
    vm.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL  # robust for open meshes
    body.add_geom(
        name=f"{name}_visual",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname=vm.name,
        contype=0,
        conaffinity=0,
        group=2,
        density=0.0,
        rgba=list(rgba),
    )
    body.add_site(name=f"{name}_site", pos=[0.0, 0.0, 0.0], size=[0.005, 0.005, 0.005])
    return body
