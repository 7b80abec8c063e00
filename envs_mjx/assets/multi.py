"""Many distinct objects in one compiled MJX batch: per-world geometry slots.

MJX (`impl="jax"`, 3.17) groups collision pairs by geom type and mesh id at trace time, so a
world cannot switch mesh *ids* (`geom_dataid` is static; MJX refuses to batch it). What it
can batch are array leaves of the model: a convex mesh's collision data lives in
`model._impl.mesh_convex[mesh_id]` (`vert`, `face`, `face_normal`, `edge`,
`edge_face_normal`), and the collider reads it as traced arrays. The mechanism here:

* The object body of the host-built scene carries `K` *slot* geoms (convex meshes, one mesh
  id each). `ObjectSet` holds, for every one of `N` objects, the MJX convex data of its `K`
  slot hulls, padded to one common shape per slot by repeating the last vertex / face /
  edge (the padding MJX itself uses for polygon faces; duplicates change no support
  function, SAT axis or clipping result), plus the slot `geom_pos/quat/rbound`, the body's
  mass, principal inertia, inertia frame and `invweight0`s, and the task tables (16 FPS
  key-points, rest height, top height, footprint radius).
* `ObjectTable.apply(model, object_id)` gathers one object's rows and returns the model with
  those leaves replaced. Called inside the unbatched task with a per-world traced
  `object_id` (kept in `State.info`), `vmap` turns the replaced leaves into per-world
  batched model fields: every world collides with its own object's shape while the program
  is compiled once. Mass and inertia compose multiplicatively with domain randomisation
  (`VmapWrapper` scaling is preserved).
* Objects with more convex parts than `K` are merged into `K` hulls (parts sorted along the
  principal axis and chunked); objects with fewer get the spare slots as a 1 %-scale copy of
  hull 0 buried inside hull 0 (never touches anything). Cost of a step grows with `K`
  (each slot is one more collision-function group), not with `N`.

Memory: the tables live on the device once (not per world); per world only the gathered
rows exist transiently. Per object and slot the convex data is `4 * (3V + 3FP + 3F + 2E +
6E)` bytes (V vertices, F faces of up to P vertices, E edges after padding) plus ~100 bytes
of body/task rows; `ObjectTable.bytes_per_object()` reports it, and
`benchmarks/multi_object_memory.py` measures device memory for 100/500/1,000 objects.
Rendering/ray sensors still see the placeholder (object 0) mesh of the host model.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco.mjx._src.types import ConvexMesh  # MJX 3.17's convex collision record

from envs_mjx.assets._geometry import (
    CollisionPart,
    hull_vertices,
    primitive_to_mesh,
    quat_to_mat,
)
from envs_mjx.assets._parallel import seeded_thread_map
from envs_mjx.assets.objects import ObjectAsset

__all__ = [
    "ObjectSet",
    "ObjectTable",
    "SlotLayout",
    "add_object_slots",
    "build_object_set",
    "collision_asset",
    "make_object_set",
    "sample_set_grasps",
    "slot_hulls",
]

_SPARE_SCALE = 0.01  # spare slots: hull 0 shrunk about its vertex centroid


def _part_points(part: CollisionPart) -> np.ndarray:
    """Points [P, 3] (object frame) whose convex hull is the part (primitives tessellated)."""
    if part.type in ("cylinder", "ellipsoid"):
        part = primitive_to_mesh(part)
    r, t = quat_to_mat(part.quat), np.asarray(part.pos, float)
    s = np.asarray(part.size, float)
    if part.type == "mesh":
        local = np.asarray(part.vertices, float)
    elif part.type == "box":
        local = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T * s
    elif part.type in ("sphere", "capsule"):
        # Icosphere-like ring sampling; capsule = two hemispheres along z.
        u = np.linspace(0, np.pi, 7)
        v = np.linspace(0, 2 * np.pi, 12, endpoint=False)
        uu, vv = np.meshgrid(u, v)
        sph = np.stack([np.sin(uu) * np.cos(vv), np.sin(uu) * np.sin(vv), np.cos(uu)], -1).reshape(
            -1, 3
        )
        sph = np.unique(np.round(sph, 9), axis=0)
        rad = s[0]
        if part.type == "sphere":
            local = sph * rad
        else:
            top, bot = sph[sph[:, 2] >= 0] * rad, sph[sph[:, 2] <= 0] * rad
            local = np.concatenate([top + [0, 0, s[1]], bot - [0, 0, s[1]]])
    else:
        raise ValueError(f"unknown part type {part.type!r}")
    return local @ r.T + t


def slot_hulls(asset: ObjectAsset, slots: int, max_vertices: int = 32) -> list[np.ndarray]:
    """`slots` convex hulls (vertices [V_k <= max_vertices, 3], object frame) of `asset`.

    More parts than slots: parts are ordered along the principal axis of their centres and
    merged chunk-wise into one hull each. Fewer: spare slots are hull 0 scaled by 1 % about
    its vertex centroid (inside hull 0, so they never make contact).
    """
    pts = [_part_points(p) for p in asset.parts]
    if len(pts) > slots:
        centres = np.array([p.mean(0) for p in pts])
        c = centres - centres.mean(0)
        axis = np.linalg.svd(c, full_matrices=False)[2][0] if len(c) > 1 else np.array([1.0, 0, 0])
        order = np.argsort(c @ axis, kind="stable")
        pts = [np.concatenate([pts[i] for i in chunk]) for chunk in np.array_split(order, slots)]
    hulls = [hull_vertices(p, max_vertices) for p in pts]
    while len(hulls) < slots:
        c0 = hulls[0].mean(0)
        hulls.append(c0 + _SPARE_SCALE * (hulls[0] - c0))
    return hulls


def _object_spec(asset: ObjectAsset, hulls: Sequence[np.ndarray]) -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="obj")
    _fill_body(spec, body, asset, hulls, "obj", contype=1, conaffinity=1)
    return spec


def _fill_body(spec, body, asset, hulls, name, contype, conaffinity, rgba=(0.8, 0.5, 0.3, 1.0)):
    body.explicitinertial = True
    body.mass = asset.mass
    body.ipos = [0.0, 0.0, 0.0]
    i_ = asset.inertia
    body.fullinertia = [i_[0, 0], i_[1, 1], i_[2, 2], i_[0, 1], i_[0, 2], i_[1, 2]]
    body.add_freejoint(name=f"{name}_joint")
    for k, v in enumerate(hulls):
        spec.add_mesh(name=f"{name}_slot{k}", uservert=np.asarray(v, float).ravel().tolist())
        body.add_geom(
            name=f"{name}_slot{k}",
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=f"{name}_slot{k}",
            contype=contype,
            conaffinity=conaffinity,
            density=0.0,
            rgba=list(rgba),
            group=2,
        )
    body.add_site(name=f"{name}_site", pos=[0.0, 0.0, 0.0], size=[0.005, 0.005, 0.005])


def _pad_rows(a: np.ndarray, n: int) -> np.ndarray:
    """Pads axis 0 to `n` rows by repeating the last row."""
    if len(a) == n:
        return a
    return np.concatenate([a, np.repeat(a[-1:], n - len(a), axis=0)])


@dataclasses.dataclass(frozen=True, eq=False)
class ObjectSet:
    """Host tables of `N` objects over `K` slots (numpy; see module docstring).

    convex: per slot k, dict of arrays with leading dim N: vert float32 [N, V_k, 3], face
      [N, F_k, P_k, 3], face_normal [N, F_k, 3], edge int32 [N, E_k, 2], edge_face_normal
      [N, E_k, 2, 3] (MJX `ConvexMesh` fields, object frame of the slot geom).
    geom_pos [N, K, 3], geom_quat [N, K, 4], geom_rbound [N, K] (m).
    mass [N] kg, inertia [N, 3] principal kg m^2, iquat [N, 4] inertia frame, body_invweight
      [N, 2], dof_invweight [N, 6] (MuJoCo's `invweight0` of the free body).
    keypoints float32 [N, 16, 3], rest_height [N], top_height [N], radius [N] (m; horizontal
      radius of the key-points), extents [N, 3].
    """

    assets: tuple[ObjectAsset, ...]
    hulls: tuple[tuple[np.ndarray, ...], ...]
    convex: tuple[dict[str, np.ndarray], ...]
    geom_pos: np.ndarray
    geom_quat: np.ndarray
    geom_rbound: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    iquat: np.ndarray
    body_invweight: np.ndarray
    dof_invweight: np.ndarray
    keypoints: np.ndarray
    rest_height: np.ndarray
    top_height: np.ndarray
    radius: np.ndarray
    extents: np.ndarray

    def __len__(self) -> int:
        return len(self.assets)

    @property
    def slots(self) -> int:
        return len(self.convex)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.assets)

    def table(self) -> ObjectTable:
        """The device-side tables (jax arrays) for `ObjectTable.apply`."""
        conv = tuple({k: jnp.asarray(v) for k, v in c.items()} for c in self.convex)
        f = jnp.float32
        return ObjectTable(
            convex=conv,
            geom_pos=jnp.asarray(self.geom_pos, f),
            geom_quat=jnp.asarray(self.geom_quat, f),
            geom_rbound=jnp.asarray(self.geom_rbound, f),
            mass=jnp.asarray(self.mass, f),
            inertia=jnp.asarray(self.inertia, f),
            iquat=jnp.asarray(self.iquat, f),
            body_invweight=jnp.asarray(self.body_invweight, f),
            dof_invweight=jnp.asarray(self.dof_invweight, f),
            keypoints=jnp.asarray(self.keypoints, f),
            rest_height=jnp.asarray(self.rest_height, f),
            top_height=jnp.asarray(self.top_height, f),
            radius=jnp.asarray(self.radius, f),
        )


def build_object_set(
    assets: Sequence[ObjectAsset], slots: int = 1, max_vertices: int = 32
) -> ObjectSet:
    """Compiles each object's `slots` hulls in a one-body MuJoCo model (so the convex data is
    exactly what `mjx.put_model` would build) and pads them into `ObjectSet` tables."""
    from mujoco.mjx._src import mesh as mjx_mesh  # MJX's own convex preprocessing (3.17)

    if not assets:
        raise ValueError("assets: need at least one object")
    if slots < 1:
        raise ValueError(f"slots: must be >= 1, got {slots}")
    rows: dict[str, list] = {
        k: [] for k in ("pos", "quat", "rbound", "mass", "inertia", "iquat", "biw", "diw")
    }
    conv: list[list[dict]] = [[] for _ in range(slots)]
    all_hulls = []
    for a in assets:
        hulls = slot_hulls(a, slots, max_vertices)
        all_hulls.append(tuple(hulls))
        m = _object_spec(a, hulls).compile()
        gids = [m.geom(f"obj_slot{k}").id for k in range(slots)]
        for k, g in enumerate(gids):
            c = mjx_mesh.convex(m, int(m.geom_dataid[g]))
            conv[k].append(
                {
                    f: np.asarray(getattr(c, f))
                    for f in ("vert", "face", "face_normal", "edge", "edge_face_normal")
                }
            )
        b = m.body("obj").id
        rows["pos"].append(m.geom_pos[gids].copy())
        rows["quat"].append(m.geom_quat[gids].copy())
        rows["rbound"].append(m.geom_rbound[gids].copy())
        rows["mass"].append(float(m.body_mass[b]))
        rows["inertia"].append(m.body_inertia[b].copy())
        rows["iquat"].append(m.body_iquat[b].copy())
        rows["biw"].append(m.body_invweight0[b].copy())
        rows["diw"].append(
            m.dof_invweight0[m.jnt_dofadr[m.joint("obj_joint").id] + np.arange(6)].copy()
        )
    convex = []
    for k in range(slots):
        out = {}
        for f in ("vert", "face", "face_normal", "edge", "edge_face_normal"):
            arrs = [c[f] for c in conv[k]]
            n0 = max(x.shape[0] for x in arrs)
            if f == "face":  # pad polygon vertex count first (MJX's own 'edge' padding)
                p = max(x.shape[1] for x in arrs)
                arrs = [np.pad(x, ((0, 0), (0, p - x.shape[1]), (0, 0)), mode="edge") for x in arrs]
            dt = np.int32 if f == "edge" else np.float32
            out[f] = np.stack([_pad_rows(x, n0) for x in arrs]).astype(dt)
        convex.append(out)
    kp = np.stack([np.asarray(a.keypoints, np.float32) for a in assets])
    top = np.array([max(float(np.max(h[:, 2])) for h in hs) for hs in all_hulls])
    rest = np.array([-min(float(np.min(h[:, 2])) for h in hs) for hs in all_hulls])
    return ObjectSet(
        assets=tuple(assets),
        hulls=tuple(all_hulls),
        convex=tuple(convex),
        geom_pos=np.stack(rows["pos"]),
        geom_quat=np.stack(rows["quat"]),
        geom_rbound=np.stack(rows["rbound"]),
        mass=np.array(rows["mass"]),
        inertia=np.stack(rows["inertia"]),
        iquat=np.stack(rows["iquat"]),
        body_invweight=np.stack(rows["biw"]),
        dof_invweight=np.stack(rows["diw"]),
        keypoints=kp,
        rest_height=rest,
        top_height=top,
        radius=np.max(np.linalg.norm(kp[:, :, :2], axis=-1), axis=-1),
        extents=np.stack([np.asarray(a.extents, float) for a in assets]),
    )


def add_object_slots(
    spec: mujoco.MjSpec,
    objset: ObjectSet,
    name: str,
    pos=(0.0, 0.0, 0.0),
    quat=(1.0, 0.0, 0.0, 0.0),
    contype: int = 1,
    conaffinity: int = 1,
):
    """Adds body `name` with a freejoint f"{name}_joint", slot geoms f"{name}_slot{k}" (object
    0's hulls as placeholders) and site f"{name}_site"; returns the body. Reserves
    `userdata[0]` (the world's object id, float) in the model."""
    spec.nuserdata = max(spec.nuserdata, 1)
    body = spec.worldbody.add_body(name=name, pos=list(pos), quat=list(quat))
    _fill_body(spec, body, objset.assets[0], objset.hulls[0], name, contype, conaffinity)
    return body


@struct.dataclass
class ObjectTable:
    """Device tables of an `ObjectSet` (leading dim N); `apply` selects one object."""

    convex: tuple
    geom_pos: jax.Array
    geom_quat: jax.Array
    geom_rbound: jax.Array
    mass: jax.Array
    inertia: jax.Array
    iquat: jax.Array
    body_invweight: jax.Array
    dof_invweight: jax.Array
    keypoints: jax.Array
    rest_height: jax.Array
    top_height: jax.Array
    radius: jax.Array

    def bytes_per_object(self) -> int:
        """Device bytes of one object's rows over every table."""
        return int(sum(x.nbytes // x.shape[0] for x in jax.tree.leaves(self)))

    def apply(self, model, object_id: jax.Array, layout: SlotLayout):
        """`model` (an `mjx.Model`, possibly domain-randomised) with object `object_id`'s
        geometry, mass and inertia in the slot body; `object_id` int32 [] may be traced."""
        impl = model._impl
        meshes = list(impl.mesh_convex)
        for k, mid in enumerate(layout.mesh_ids):
            src = self.convex[k]
            rows = {f: v[object_id] for f, v in src.items()}
            # put_model leaves None for meshes no collision pair uses.
            meshes[mid] = ConvexMesh(**rows) if meshes[mid] is None else meshes[mid].replace(**rows)
        b, g, dofs = layout.body, np.asarray(layout.geoms), np.asarray(layout.dofs)
        # Domain randomisation scales mass/inertia of the slot body relative to the host value.
        scale = model.body_mass[b] / layout.base_mass
        mass = self.mass[object_id] * scale
        return model.replace(
            _impl=impl.replace(mesh_convex=tuple(meshes)),
            geom_pos=model.geom_pos.at[g].set(self.geom_pos[object_id]),
            geom_quat=model.geom_quat.at[g].set(self.geom_quat[object_id]),
            geom_rbound=model.geom_rbound.at[g].set(self.geom_rbound[object_id]),
            body_mass=model.body_mass.at[b].set(mass),
            body_subtreemass=model.body_subtreemass.at[b].set(mass),
            body_inertia=model.body_inertia.at[b].set(self.inertia[object_id] * scale),
            body_iquat=model.body_iquat.at[b].set(self.iquat[object_id]),
            body_invweight0=model.body_invweight0.at[b].set(self.body_invweight[object_id] / scale),
            dof_invweight0=model.dof_invweight0.at[dofs].set(self.dof_invweight[object_id] / scale),
        )


@dataclasses.dataclass(frozen=True)
class SlotLayout:
    """Static (numpy/int) indices of the slot body in a host model."""

    body: int
    geoms: tuple[int, ...]
    mesh_ids: tuple[int, ...]
    dofs: tuple[int, ...]
    base_mass: float

    @staticmethod
    def from_model(m: mujoco.MjModel, name: str, slots: int) -> SlotLayout:
        geoms = tuple(m.geom(f"{name}_slot{k}").id for k in range(slots))
        dof0 = int(m.jnt_dofadr[m.joint(f"{name}_joint").id])
        b = m.body(name).id
        return SlotLayout(
            body=b,
            geoms=geoms,
            mesh_ids=tuple(int(m.geom_dataid[g]) for g in geoms),
            dofs=tuple(range(dof0, dof0 + 6)),
            base_mass=float(m.body_mass[b]),
        )


def make_object_set(
    n: int, seed: int, size_range=(0.06, 0.12), slots: int = 1, max_vertices: int = 32
) -> ObjectSet:
    """`n` procedural objects (`objects.generate_objects`, every family in turn) as an
    `ObjectSet`; deterministic in `seed`."""
    from envs_mjx.assets import objects

    assets = objects.generate_objects(n, seed, size_range=tuple(size_range))
    return build_object_set(assets, slots=slots, max_vertices=max_vertices)


def collision_asset(objset: ObjectSet, i: int) -> ObjectAsset:
    """Object `i` with its visual mesh replaced by the union of its slot hulls and its rest
    height by theirs: what the batch actually collides with (for grasp sampling)."""
    import trimesh

    hulls = [trimesh.convex.convex_hull(h) for h in objset.hulls[i]]
    mesh = hulls[0] if len(hulls) == 1 else trimesh.boolean.union(hulls, engine="manifold")
    return dataclasses.replace(
        objset.assets[i], mesh=mesh, rest_height=float(objset.rest_height[i])
    )


def sample_set_grasps(objset: ObjectSet, n: int, seed: int):
    """Antipodal pre-grasps (`objects.sample_antipodal_grasps`, up to `n` each) on every
    object's collision hulls: list of `Grasps`, one per object (object frame)."""
    from envs_mjx.assets import objects

    return seeded_thread_map(
        lambda i, rng: objects.sample_antipodal_grasps(collision_asset(objset, i), n, rng),
        range(len(objset)),
        seed,
    )
