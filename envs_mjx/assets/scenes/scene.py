"""Procedural Neural MP scenes: the thesis placement algorithm, mesh objects, MuJoCo export.

`generate_scene(seed, cfg)` draws a support slab (its top is the floor), then the parametric
assets of `categories` (counts from the thesis table) in a random order and places them one
by one (thesis Alg. "Procedural Scene Generation"): while the new asset's boxes overlap any
placed asset or the robot base keep-out box, move it in the xy plane along the sum of the
collision normals (separating-axis test, `_boxes.penetration`), giving up after
`max_placement_tries`. Then mesh objects (procedural `generate_objects` or a user mesh
folder) go into the assets' task regions and onto the support, collision-free by their
bounding boxes. Everything is host-side numpy, deterministic in the seed. `Scene` exports
to an `MjSpec` / `MjModel` (static box geoms, optionally with the Panda) and to the problem
JSON obstacle list (`Scene.obstacles`).
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import mujoco
import numpy as np
import trimesh

from envs_mjx.assets._geometry import mat_to_quat, quat_to_mat, scale_part
from envs_mjx.assets.objects import ObjectAsset, add_object, generate_objects, load_mesh_folder
from envs_mjx.assets.scenes._boxes import OrientedBox, penetration_many, quat_mul, yaw_quat
from envs_mjx.assets.scenes.categories import (
    Asset,
    CabinetConfig,
    CubbyConfig,
    DishwasherConfig,
    IntRange,
    MicrowaveConfig,
    OpenBoxConfig,
    Range,
    ShelfConfig,
    SupportConfig,
    TableConfig,
    make_asset,
    make_support,
)
from envs_mjx.core.config import field, validate

_COLORS = {
    "support": (0.55, 0.45, 0.35, 1.0), "table": (0.6, 0.5, 0.4, 1.0),
    "shelf": (0.7, 0.6, 0.45, 1.0), "open_box": (0.6, 0.4, 0.25, 1.0),
    "cubby": (0.75, 0.7, 0.6, 1.0), "microwave": (0.3, 0.3, 0.35, 1.0),
    "dishwasher": (0.8, 0.8, 0.82, 1.0), "cabinet": (0.5, 0.35, 0.25, 1.0),
}


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """One scene's distribution. Count rows cite the thesis table's "General Obstacle
    Parameters"; mesh rows cite "Objaverse Mesh Parameters"."""

    support: SupportConfig = field(default_factory=SupportConfig, doc="support slab (the floor)")
    table: TableConfig = field(default_factory=TableConfig, doc="legged table")
    shelf: ShelfConfig = field(default_factory=ShelfConfig, doc="shelves")
    open_box: OpenBoxConfig = field(default_factory=OpenBoxConfig, doc="open boxes")
    cubby: CubbyConfig = field(default_factory=CubbyConfig, doc="cubbies")
    microwave: MicrowaveConfig = field(default_factory=MicrowaveConfig, doc="microwaves")
    dishwasher: DishwasherConfig = field(default_factory=DishwasherConfig, doc="dishwashers")
    cabinet: CabinetConfig = field(default_factory=CabinetConfig, doc="cabinets")
    num_table_range: IntRange = field((1, 1), low=0, doc="legged tables per scene (ours: one)")
    num_shelf_range: IntRange = field((0, 3), low=0, doc="(num shelves range [0, 3])")
    num_open_box_range: IntRange = field((0, 3), low=0, doc="(num open boxes range [0, 3])")
    num_cubby_range: IntRange = field((0, 1), low=0, doc="(num cubbys range [0, 1])")
    num_microwave_range: IntRange = field((0, 3), low=0, doc="(num microwaves range [0, 3])")
    num_dishwasher_range: IntRange = field((0, 3), low=0, doc="(num dishwashers range [0, 3])")
    num_cabinet_range: IntRange = field((0, 3), low=0, doc="(num cabinets range [0, 3])")
    keepout_center: tuple[float, float, float] = field(
        (0.0, 0.0, 0.5), doc="robot base keep-out box centre, m (ours)")
    keepout_half_extents: tuple[float, float, float] = field(
        (0.2, 0.2, 1.0), low=0.0, doc="robot base keep-out box half-extents, m (ours)")
    max_placement_tries: int = field(50, low=1, doc="shifts before an asset is dropped (ours)")
    placement_clearance: float = field(
        0.01, low=0.0, doc="extra shift beyond the deepest overlap per step, m (ours)")
    num_objects_per_asset_range: IntRange = field(
        (0, 3), low=0, doc="(number of mesh objects per programmatic asset [0, 3])")
    num_objects_on_table_range: IntRange = field(
        (0, 5), low=0, doc="(number of mesh objects on the table [0, 5]), on the support")
    object_scale_range: Range = field(
        (0.2, 0.4), low=0.0,
        doc="longest side, m (Objaverse: scale range [0.2, 0.4]); shrunk to fit its region")
    object_min_size: float = field(0.03, low=0.0, doc="objects that must shrink below this are skipped, m")
    table_object_x_range: Range = field((0.2, 0.4), doc="x of objects on the support, m (x pos range)")
    table_object_y_range: Range = field((-0.4, 0.4), doc="y of objects on the support, m (y pos range)")
    object_pool_size: int = field(8, low=1, doc="procedural objects scenes draw from")
    object_pool_seed: int = field(0, low=0, doc="seed of the procedural object pool")
    mesh_folder: str | None = field(None, doc="folder of .obj/.stl meshes replacing the procedural pool")
    object_tries: int = field(20, low=1, doc="placement attempts per mesh object")


@dataclasses.dataclass(frozen=True, eq=False)
class PlacedObject:
    """A static mesh object: `asset` already scaled, object-frame pose in the base frame."""

    name: str
    asset: ObjectAsset
    position: np.ndarray
    quaternion: np.ndarray
    host: str  # asset (or "support") whose region holds it

    def obb(self) -> OrientedBox:
        """Oriented bounding box of the visual mesh in the base frame."""
        b = np.asarray(self.asset.mesh.bounds)
        r = quat_to_mat(self.quaternion)
        return OrientedBox(self.position + r @ b.mean(0), self.quaternion.copy(),
                           (b[1] - b[0]) / 2)


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A generated scene in the robot base frame (Panda link0 at the origin).

    floor: z of the support's top, m. support: the slab. assets: placed parametric assets.
    objects: placed mesh objects. keepout: the robot-base box nothing may enter.
    dropped: names of assets the placement gave up on.
    """

    seed: int
    floor: float
    support: Asset
    assets: tuple[Asset, ...]
    objects: tuple[PlacedObject, ...]
    keepout: OrientedBox
    dropped: tuple[str, ...]

    @property
    def regions(self) -> list[tuple[str, OrientedBox]]:
        """(asset name, region box) for every task region of the parametric assets."""
        return [(a.name, r) for a in self.assets for r in a.regions]

    def boxes(self) -> list[OrientedBox]:
        """Every solid box: support first, then the assets'."""
        return list(self.support.boxes) + [b for a in self.assets for b in a.boxes]

    def to_mjcf_spec(self, with_robot: bool = True, robot_source: str = "auto",
                     mjx_compatible: bool = False) -> mujoco.MjSpec:
        """An `MjSpec`: the Panda (`panda_spec`) if `with_robot`, obstacles as static boxes
        named f"{asset}_box{i}", mesh objects as static bodies (`add_object`, free=False)."""
        if with_robot:
            from envs_mjx.robots.panda.model import panda_spec

            spec, _ = panda_spec(robot_source)
        else:
            spec = mujoco.MjSpec()
        for a in (self.support, *self.assets):
            for i, b in enumerate(a.boxes):
                spec.worldbody.add_geom(
                    name=f"{a.name}_box{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                    size=list(b.half_extents), pos=list(b.position), quat=list(b.quaternion),
                    rgba=list(_COLORS.get(a.category, (0.6, 0.6, 0.6, 1.0))))
        for o in self.objects:
            add_object(spec, o.asset, o.name, pos=o.position, quat=o.quaternion, free=False,
                       mjx_compatible=mjx_compatible)
        return spec

    def to_mj_model(self, with_robot: bool = True, robot_source: str = "auto") -> mujoco.MjModel:
        """The compiled `to_mjcf_spec` (CPU MuJoCo)."""
        return self.to_mjcf_spec(with_robot, robot_source).compile()

    def obstacles(self, mesh_dir: str | Path | None = None) -> list[dict]:
        """Problem-JSON obstacle entries (base frame) for every box and object part.

        Object parts: boxes, spheres and cylinders as themselves, capsules as circumscribing
        cylinders, ellipsoids as boxes of their semi-axes; convex-mesh parts are written to
        `mesh_dir` as .obj (type "mesh", scale 1) when it is given, else replaced by their
        bounding box in the part frame. Every substitute contains the original.
        """
        out = [b.to_dict() for b in self.boxes()]
        for o in self.objects:
            r_o = quat_to_mat(o.quaternion)
            for i, p in enumerate(o.asset.parts):
                pos = [float(v) for v in o.position + r_o @ p.pos]
                quat = [float(v) for v in mat_to_quat(r_o @ quat_to_mat(p.quat))]
                s = [float(v) for v in p.size]
                if p.type == "box":
                    out.append({"type": "box", "position": pos, "quaternion_wxyz": quat,
                                "half_extents": s})
                elif p.type == "sphere":
                    out.append({"type": "sphere", "position": pos, "radius": s[0]})
                elif p.type in ("cylinder", "capsule"):
                    hl = s[1] + (s[0] if p.type == "capsule" else 0.0)
                    out.append({"type": "cylinder", "position": pos, "quaternion_wxyz": quat,
                                "radius": s[0], "half_length": hl})
                elif p.type == "ellipsoid":
                    out.append({"type": "box", "position": pos, "quaternion_wxyz": quat,
                                "half_extents": s})
                elif mesh_dir is not None:
                    d = Path(mesh_dir)
                    d.mkdir(parents=True, exist_ok=True)
                    f = d / f"{o.name}_part{i}.obj"
                    trimesh.convex.convex_hull(p.vertices).export(str(f))
                    out.append({"type": "mesh", "path": str(f), "position": pos,
                                "quaternion_wxyz": quat, "scale": 1.0})
                else:
                    lo, hi = p.vertices.min(0), p.vertices.max(0)
                    c = r_o @ (quat_to_mat(p.quat) @ ((lo + hi) / 2)) + o.position + r_o @ p.pos
                    out.append({"type": "box", "position": [float(v) for v in c],
                                "quaternion_wxyz": quat,
                                "half_extents": [float(v) for v in (hi - lo) / 2]})
        return out


# ----------------------------------------------------------------------------- placement

def _aabb(b: OrientedBox) -> tuple[np.ndarray, np.ndarray]:
    ext = np.abs(b.rotation) @ b.half_extents
    return b.position - ext, b.position + ext


class _Occupancy:
    """Placed boxes with their axis-aligned bounds, for fast overlap queries."""

    def __init__(self):
        self.pos = np.zeros((0, 3))
        self.rot = np.zeros((0, 3, 3))
        self.half = np.zeros((0, 3))
        self.lo = np.zeros((0, 3))
        self.hi = np.zeros((0, 3))

    def add(self, boxes):
        for b in boxes:
            lo, hi = _aabb(b)
            self.pos = np.vstack([self.pos, b.position])
            self.rot = np.concatenate([self.rot, b.rotation[None]])
            self.half = np.vstack([self.half, b.half_extents])
            self.lo = np.vstack([self.lo, lo])
            self.hi = np.vstack([self.hi, hi])

    def hits(self, b: OrientedBox, horizontal: bool = False) -> list[tuple[float, np.ndarray]]:
        """(depth, normal from the placed box to `b`) for every placed box `b` overlaps."""
        if not len(self.pos):
            return []
        lo, hi = _aabb(b)
        cand = np.nonzero(np.all((self.lo < hi) & (self.hi > lo), axis=1))[0]
        if not len(cand):
            return []
        depth, n = penetration_many(self.pos[cand], self.rot[cand], self.half[cand], b,
                                    horizontal)
        return [(float(dp), nv) for dp, nv in zip(depth, n, strict=True) if dp > 0]


def _place_asset(asset: Asset, occ: _Occupancy, max_tries: int, clearance: float) -> Asset | None:
    """Thesis placement: shift `asset` along its summed collision normals until it is free.

    Returns the moved asset, or None after `max_tries` shifts. Shifts stay in the xy plane
    (assets stand on the floor); a vertical-only normal pushes away from the base.
    """
    for _ in range(max_tries):
        hits = [h for b in asset.boxes for h in occ.hits(b, horizontal=True)]
        if not hits:
            return asset
        n = sum(d * v for d, v in hits)
        n = np.array([n[0], n[1], 0.0])
        if np.linalg.norm(n) < 1e-9:
            c = np.mean([b.position for b in asset.boxes], axis=0)
            n = np.array([c[0], c[1], 0.0]) + np.array([1e-3, 0.0, 0.0])
        n /= np.linalg.norm(n)
        step = max(d for d, _ in hits) + clearance
        asset = asset.shifted(step * n)
    return None


# ----------------------------------------------------------------------------- objects

@functools.lru_cache(maxsize=8)
def _pool(size: int, seed: int, folder: str | None) -> tuple[ObjectAsset, ...]:
    if folder is not None:
        return tuple(load_mesh_folder(folder))
    return tuple(generate_objects(size, seed))


def scale_object(asset: ObjectAsset, s: float, name: str | None = None) -> ObjectAsset:
    """`asset` uniformly scaled by `s` (mass by s^3, inertia by s^5)."""
    mesh = asset.mesh.copy()
    mesh.apply_scale(s)
    return dataclasses.replace(
        asset, name=name or asset.name, mesh=mesh,
        parts=tuple(scale_part(p, s) for p in asset.parts), mass=asset.mass * s**3,
        inertia=asset.inertia * s**5, keypoints=asset.keypoints * s,
        rest_height=asset.rest_height * s, extents=asset.extents * s)


def _try_object(rng, base: ObjectAsset, region: OrientedBox, cfg: SceneConfig, name: str,
                host: str, xy_range=None) -> PlacedObject | None:
    k = int(rng.integers(4))
    ext = np.asarray(base.extents, float)
    ext_r = ext[[1, 0, 2]] if k % 2 else ext  # extents along the region axes
    margin = 0.005
    room = 2 * region.half_extents - 2 * margin
    target = float(rng.uniform(*cfg.object_scale_range))
    s = min(target / ext.max(), float(np.min(room / ext_r)))
    if s * ext.max() < cfg.object_min_size:
        return None
    e = ext_r * s
    q = quat_mul(region.quaternion, yaw_quat(k * np.pi / 2))
    r_reg = region.rotation
    if xy_range is None:
        free = np.maximum(region.half_extents[:2] - margin - e[:2] / 2, 0.0)
        lxy = rng.uniform(-free, free)
        local = np.array([lxy[0], lxy[1], -region.half_extents[2] + e[2] / 2])
        obb_c = region.position + r_reg @ local
    else:
        obb_c = np.array([rng.uniform(*xy_range[0]), rng.uniform(*xy_range[1]),
                          region.position[2] - region.half_extents[2] + e[2] / 2])
    scaled = scale_object(base, s, name)
    b = np.asarray(scaled.mesh.bounds)
    pos = obb_c - quat_to_mat(q) @ b.mean(0)
    return PlacedObject(name, scaled, pos, q, host)


def _place_objects(rng, cfg: SceneConfig, support: Asset, assets, occ: _Occupancy):
    pool = _pool(cfg.object_pool_size, cfg.object_pool_seed, cfg.mesh_folder)
    placed: list[PlacedObject] = []
    jobs = [(a, int(rng.integers(cfg.num_objects_per_asset_range[0],
                                  cfg.num_objects_per_asset_range[1] + 1)))
            for a in assets if a.regions]
    jobs.append((support, int(rng.integers(cfg.num_objects_on_table_range[0],
                                           cfg.num_objects_on_table_range[1] + 1))))
    for host, n in jobs:
        for _ in range(n):
            for _ in range(cfg.object_tries):
                region = host.regions[int(rng.integers(len(host.regions)))]
                base = pool[int(rng.integers(len(pool)))]
                xy = ((cfg.table_object_x_range, cfg.table_object_y_range)
                      if host is support else None)
                o = _try_object(rng, base, region, cfg, f"obj{len(placed):02d}", host.name, xy)
                if o is None:
                    continue
                obb = o.obb().shrunk(1e-3)
                if not occ.hits(obb):
                    occ.add([obb])
                    placed.append(o)
                    break
    return tuple(placed)


# ----------------------------------------------------------------------------- scenes

_ORDER = ("table", "cubby", "shelf", "open_box", "microwave", "dishwasher", "cabinet")


def generate_scene(seed: int, cfg: SceneConfig | None = None) -> Scene:
    """One scene, deterministic in `seed` (numpy Generator, host side)."""
    cfg = validate(cfg or SceneConfig())
    rng = np.random.default_rng(seed)
    support = make_support(rng, cfg.support)
    floor = support.params["height"]
    todo = []
    for cat in _ORDER:
        lo, hi = getattr(cfg, f"num_{cat}_range")
        todo += [cat] * int(rng.integers(lo, hi + 1))
    todo = [todo[i] for i in rng.permutation(len(todo))]
    keepout = OrientedBox.make(cfg.keepout_center, cfg.keepout_half_extents)
    occ = _Occupancy()
    occ.add([keepout])
    placed, dropped, counts = [], [], {}
    for cat in todo:
        name = f"{cat}{counts.get(cat, 0)}"
        counts[cat] = counts.get(cat, 0) + 1
        asset = make_asset(cat, rng, getattr(cfg, cat), floor, name)
        moved = _place_asset(asset, occ, cfg.max_placement_tries, cfg.placement_clearance)
        if moved is None:
            dropped.append(name)
            continue
        occ.add(moved.boxes)
        placed.append(moved)
    objects = _place_objects(rng, cfg, support, placed, occ)
    return Scene(seed, floor, support, tuple(placed), objects, keepout, tuple(dropped))
