"""Ray-cast depth + target segmentation from a MuJoCo camera, in JAX (jit/vmap) and on CPU.

MJX's JAX backend has no rasteriser (`mjx.render` is MuJoCo-Warp only) and `mjx.ray` casts one
ray against every geom with brute-force mesh triangles and no cylinders. This module builds,
host-side and once per model, a `RayScene`: the camera intrinsics (one ray per pixel) and the
geoms the camera sees, grouped by type with their static sizes, convex-hull face planes for
meshes and a per-geom "is target" flag. `render(scene, data)` then transforms the pixel rays
into each geom's frame and intersects them analytically (plane, sphere, capsule, ellipsoid,
cylinder, box, convex mesh), so a frame is a handful of fused elementwise ops over
[geoms, pixels]; `vmap` it over worlds. `render_reference` is the CPU check: `mujoco.mj_multiRay`
(MuJoCo's own C ray caster) on the same model, rays and geom set.

Conventions: image row 0 is the top of the view (camera +y), column 0 its left (camera -x);
the camera looks along its -z axis (MuJoCo). Depth is z-depth (distance along the optical axis,
what a depth camera reports), clamped to `far` and divided by it: values in [0, 1], 1 = nothing
within `far`. Segmentation is 1 where the pixel's nearest surface belongs to the target body.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx.core.config import field, validate

_INF = 1e6  # "no hit" distance (finite so that min/argmin stay NaN-free)
_EPS = 1e-9
_ROBOT_BODIES = tuple(f"link{i}" for i in range(8)) + ("hand", "left_finger", "right_finger")
_PLANE, _SPHERE, _CAPSULE, _ELLIPSOID, _CYLINDER, _BOX, _MESH = (
    int(mujoco.mjtGeom.mjGEOM_PLANE),
    int(mujoco.mjtGeom.mjGEOM_SPHERE),
    int(mujoco.mjtGeom.mjGEOM_CAPSULE),
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID),
    int(mujoco.mjtGeom.mjGEOM_CYLINDER),
    int(mujoco.mjtGeom.mjGEOM_BOX),
    int(mujoco.mjtGeom.mjGEOM_MESH),
)
_TYPES = (_PLANE, _SPHERE, _CAPSULE, _ELLIPSOID, _CYLINDER, _BOX, _MESH)


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """Which camera renders, at what resolution, which geoms it sees."""

    camera: str = field("wrist_cam", doc="MuJoCo camera name (the Panda's wrist_cam: 46 deg FOV)")
    height: int = field(84, doc="image height (pixels)", low=1)
    width: int = field(84, doc="image width (pixels)", low=1)
    far: float = field(
        0.30, doc="depth clamp (m); depth is reported as min(z, far) / far", low=1e-3
    )
    target_body: str = field(
        "auto",
        doc="body whose geoms are segmented as the target ('auto': the model's 'object' body, "
        "else its 'handle' body: the skill's target)",
    )
    include_robot: bool = field(False, doc="also render the Panda's own collision geoms (fingers)")


@dataclasses.dataclass(frozen=True)
class _GeomSet:
    """Geoms of one type: model ids (numpy), static sizes, mesh planes, target flags."""

    ids: np.ndarray  # int [G]
    size: np.ndarray  # float32 [G, 3]
    target: np.ndarray  # bool [G]
    planes: np.ndarray | None = None  # float32 [G, F, 4] (n, d): inside where n.x <= d


@dataclasses.dataclass(frozen=True)
class RayScene:
    """Host-built, static description of one camera's render (see module docstring)."""

    config: CameraConfig
    cam_id: int
    focal: float  # pixels
    dirs: np.ndarray  # float32 [H*W, 3], camera frame, z component -1
    geoms: dict[int, _GeomSet]  # geom type -> set
    geom_ids: np.ndarray  # all rendered geom ids, in concatenation order

    @property
    def shape(self) -> tuple[int, int]:
        return self.config.height, self.config.width


def pixel_directions(height: int, width: int, fovy_deg: float) -> tuple[np.ndarray, float]:
    """Camera-frame ray per pixel centre (float32 [H*W, 3], z = -1) and the focal length (px).

    MuJoCo's `fovy` is the vertical field of view: f = (H/2) / tan(fovy/2).
    """
    f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)
    r, c = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    x = (c + 0.5 - width / 2.0) / f
    y = -(r + 0.5 - height / 2.0) / f
    d = np.stack([x, y, -np.ones_like(x)], -1).reshape(-1, 3)
    return d.astype(np.float32), float(f)


def _mesh_planes(m: mujoco.MjModel, gid: int) -> np.ndarray:
    """Face planes (n, d) of the convex hull of mesh geom `gid`'s vertices (geom frame)."""
    from scipy.spatial import ConvexHull

    mid = int(m.geom_dataid[gid])
    a, n = int(m.mesh_vertadr[mid]), int(m.mesh_vertnum[mid])
    hull = ConvexHull(np.asarray(m.mesh_vert[a : a + n], np.float64))
    eq = hull.equations  # [F, 4]: n.x + e <= 0 inside
    eq = np.unique(np.round(eq, 7), axis=0)  # coplanar triangles share a plane
    return np.concatenate([eq[:, :3], -eq[:, 3:]], -1).astype(np.float32)


def _robot_body_ids(m: mujoco.MjModel) -> set[int]:
    ids = set()
    for name in _ROBOT_BODIES:
        i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        if i >= 0:
            ids.add(i)
    return ids


def rendered_geoms(m: mujoco.MjModel, config: CameraConfig) -> np.ndarray:
    """Geom ids the camera sees: every collision geom (contype or conaffinity set: what the
    physics touches is what the camera sees, and visual duplicates cost rays twice), minus the
    robot's own unless `include_robot`. Types outside plane/sphere/capsule/ellipsoid/cylinder/
    box/mesh (hfield, sdf) are skipped."""
    robot = set() if config.include_robot else _robot_body_ids(m)
    keep = []
    for g in range(m.ngeom):
        if not (m.geom_contype[g] or m.geom_conaffinity[g]):
            continue
        if int(m.geom_bodyid[g]) in robot or int(m.geom_type[g]) not in _TYPES:
            continue
        keep.append(g)
    return np.asarray(keep, np.int64)


#: `target_body='auto'` segments the first of these bodies the model has: the free object of
#: pick/place, else the handle of grasp_handle/open/close.
AUTO_TARGETS = ("object", "handle")


def make_ray_scene(m: mujoco.MjModel, config: CameraConfig | None = None) -> RayScene:
    """Builds the static `RayScene` of camera `config.camera` on model `m` (host-side)."""
    config = validate(CameraConfig() if config is None else config)
    cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, config.camera)
    if cam_id < 0:
        raise ValueError(f"camera: no camera named {config.camera!r} in the model")
    if config.target_body == "auto":
        names = [n for n in AUTO_TARGETS if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) >= 0]
        if not names:
            raise ValueError(f"target_body: 'auto' found none of {list(AUTO_TARGETS)} in the model")
        config = dataclasses.replace(config, target_body=names[0])
    target = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, config.target_body)
    if target < 0:
        raise ValueError(f"target_body: no body named {config.target_body!r} in the model")
    dirs, f = pixel_directions(config.height, config.width, float(m.cam_fovy[cam_id]))
    ids = rendered_geoms(m, config)
    geoms, order = {}, []
    for t in _TYPES:
        sel = ids[m.geom_type[ids] == t]
        if sel.size == 0:
            continue
        planes = None
        if t == _MESH:
            per = [_mesh_planes(m, int(g)) for g in sel]
            nf = max(p.shape[0] for p in per)
            # Padding planes 0.x <= 1 hold everywhere, so they never clip the hull.
            pad = np.array([0.0, 0.0, 0.0, 1.0], np.float32)
            planes = np.stack([np.concatenate([p, np.tile(pad, (nf - len(p), 1))]) for p in per])
        geoms[t] = _GeomSet(
            ids=sel,
            size=np.asarray(m.geom_size[sel], np.float32),
            target=np.asarray(m.geom_bodyid[sel] == target),
            planes=planes,
        )
        order.append(sel)
    geom_ids = np.concatenate(order) if order else np.zeros((0,), np.int64)
    return RayScene(config, int(cam_id), f, dirs, geoms, geom_ids)


# ------------------------------------------------------------------ ray / primitive tests
# Each takes the ray origin p [3] and directions v [P, 3] in the geom frame and returns the
# distance along v (in units of |v|) of the first hit in front of the origin, _INF for none.


def _first_root(a, b, c):
    """Smallest non-negative root of a t^2 + 2 b t + c = 0 (each [P]); _INF if none."""
    det = b * b - a * c
    sq = jnp.sqrt(jnp.maximum(det, 0.0))
    a_safe = jnp.where(jnp.abs(a) < _EPS, _EPS, a)
    t0, t1 = (-b - sq) / a_safe, (-b + sq) / a_safe
    ok = det >= 0.0
    t0 = jnp.where(ok & (t0 >= 0.0), t0, _INF)
    t1 = jnp.where(ok & (t1 >= 0.0), t1, _INF)
    return t0, t1


def _hit_plane(size, p, v):
    vz = v[:, 2]
    t = -p[2] / jnp.where(jnp.abs(vz) < _EPS, -_EPS, vz)
    q = p[:2] + t[:, None] * v[:, :2]
    inside = jnp.all((size[:2] <= 0.0) | (jnp.abs(q) <= size[:2]), axis=-1)
    return jnp.where((vz < -_EPS) & (t >= 0.0) & inside, t, _INF)  # front face only (MuJoCo)


def _hit_sphere(size, p, v):
    t0, t1 = _first_root(jnp.sum(v * v, -1), v @ p, p @ p - size[0] ** 2)
    return jnp.minimum(t0, t1)


def _hit_ellipsoid(size, p, v):
    s = 1.0 / jnp.square(size)
    t0, t1 = _first_root(jnp.sum(s * v * v, -1), (s * v) @ p, (s * p) @ p - 1.0)
    return jnp.minimum(t0, t1)


def _hit_side(r, h, p, v):
    """Infinite cylinder x^2 + y^2 = r^2 restricted to |z| <= h."""
    t0, t1 = _first_root(jnp.sum(v[:, :2] ** 2, -1), v[:, :2] @ p[:2], p[:2] @ p[:2] - r * r)
    z0, z1 = p[2] + t0 * v[:, 2], p[2] + t1 * v[:, 2]
    t0 = jnp.where(jnp.abs(z0) <= h, t0, _INF)
    t1 = jnp.where(jnp.abs(z1) <= h, t1, _INF)
    return jnp.minimum(t0, t1)


def _hit_capsule(size, p, v):
    r, h = size[0], size[1]
    t = _hit_side(r, h, p, v)
    a = jnp.sum(v * v, -1)
    for sign in (1.0, -1.0):  # hemispherical caps at z = +-h
        q = p - jnp.array([0.0, 0.0, sign * h])
        t0, t1 = _first_root(a, v @ q, q @ q - r * r)
        for tc in (t0, t1):
            on_cap = sign * (p[2] + tc * v[:, 2]) >= h
            t = jnp.minimum(t, jnp.where(on_cap, tc, _INF))
    return t


def _hit_cylinder(size, p, v):
    r, h = size[0], size[1]
    t = _hit_side(r, h, p, v)
    vz = jnp.where(jnp.abs(v[:, 2]) < _EPS, _EPS, v[:, 2])
    for sign in (1.0, -1.0):  # flat discs at z = +-h
        tc = (sign * h - p[2]) / vz
        q = p[:2] + tc[:, None] * v[:, :2]
        ok = (tc >= 0.0) & (jnp.sum(q * q, -1) <= r * r)
        t = jnp.minimum(t, jnp.where(ok, tc, _INF))
    return t


def _convex_slab(n, d, p, v):
    """Ray vs convex polytope {x : n_i . x <= d_i} (n [F, 3], d [F]); inside -> exit point."""
    num = d[None, :] - (n @ p)[None, :]  # [1, F]
    den = v @ n.T  # [P, F]
    safe = jnp.where(jnp.abs(den) < _EPS, _EPS, den)
    t = num / safe
    entering = den < -_EPS
    exiting = den > _EPS
    parallel_out = (~entering & ~exiting) & (num < 0.0)  # parallel and outside that face
    t_in = jnp.max(jnp.where(entering, t, -_INF), -1)
    t_out = jnp.min(jnp.where(exiting, t, _INF), -1)
    hit = (t_in <= t_out) & (t_out >= 0.0) & ~jnp.any(parallel_out, -1)
    return jnp.where(hit, jnp.where(t_in >= 0.0, t_in, t_out), _INF)


def _hit_box(size, p, v):
    n = jnp.concatenate([jnp.eye(3), -jnp.eye(3)])
    return _convex_slab(n, jnp.concatenate([size, size]), p, v)


def _hit_mesh(planes, p, v):
    return _convex_slab(planes[:, :3], planes[:, 3], p, v)


_HIT = {
    _PLANE: _hit_plane,
    _SPHERE: _hit_sphere,
    _CAPSULE: _hit_capsule,
    _ELLIPSOID: _hit_ellipsoid,
    _CYLINDER: _hit_cylinder,
    _BOX: _hit_box,
}


def camera_pose(scene: RayScene, data) -> tuple[jax.Array, jax.Array]:
    """World position [3] and rotation [3, 3] of the scene's camera in `data` (one world)."""
    return data.cam_xpos[scene.cam_id], data.cam_xmat[scene.cam_id]


def render(scene: RayScene, data) -> tuple[jax.Array, jax.Array]:
    """One world's frame: (depth float32 [H, W] in [0, 1], seg float32 [H, W] in {0, 1}).

    `data` is an `mjx.Data` after kinematics (`mjx.forward`/`mjx.step`): camera and geom poses
    are read from `cam_xpos/cam_xmat/geom_xpos/geom_xmat`. Unbatched; vmap over worlds.
    """
    cam_p, cam_r = camera_pose(scene, data)
    dirs_w = jnp.asarray(scene.dirs) @ cam_r.T  # [P, 3] world frame
    ts, tgt = [], []
    for t, gs in scene.geoms.items():
        ids = gs.ids
        rot = data.geom_xmat[ids]  # [G, 3, 3]
        p_loc = jnp.einsum("gji,gj->gi", rot, cam_p[None] - data.geom_xpos[ids])
        v_loc = jnp.einsum("gji,pj->gpi", rot, dirs_w)  # [G, P, 3]
        if t == _MESH:
            hit = jax.vmap(_hit_mesh)(jnp.asarray(gs.planes), p_loc, v_loc)
        else:
            hit = jax.vmap(_HIT[t])(jnp.asarray(gs.size), p_loc, v_loc)
        ts.append(hit)
        tgt.append(gs.target)
    h, w = scene.shape
    far = scene.config.far
    if not ts:
        return jnp.ones((h, w), jnp.float32), jnp.zeros((h, w), jnp.float32)
    dist = jnp.concatenate(ts, 0)  # [G_all, P]
    target = jnp.asarray(np.concatenate(tgt))
    nearest = jnp.argmin(dist, 0)
    z = jnp.min(dist, 0)
    seg = jnp.where(z < far, target[nearest], False)
    depth = jnp.minimum(z, far) / far
    return depth.reshape(h, w).astype(jnp.float32), seg.reshape(h, w).astype(jnp.float32)


# ------------------------------------------------------------------ CPU reference


class ReferenceRenderer:
    """The same image from MuJoCo's C ray caster (`mj_multiRay`), for tests and the CPU adapter.

    Works on a private copy of the model in which exactly the scene's geoms are visible and in
    geom group 0 (mj_ray skips transparent geoms and filters by group), so both paths see the
    same geometry. `__call__(mj_data)` expects `mj_data` after `mj_forward`/`mj_kinematics`.
    """

    def __init__(self, m: mujoco.MjModel, scene: RayScene):
        self.scene = scene
        mm = copy.deepcopy(m)
        mm.geom_group[:] = 5
        mm.geom_group[scene.geom_ids] = 0
        mm.geom_rgba[scene.geom_ids, 3] = 1.0
        mm.geom_matid[scene.geom_ids] = -1
        self.model = mm
        target = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, scene.config.target_body)
        self._target_geom = np.asarray(m.geom_bodyid == target)
        self._groups = np.array([1, 0, 0, 0, 0, 0], np.uint8)

    def __call__(self, d: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """(depth float32 [H, W] in [0, 1], seg float32 [H, W]) of `d`'s camera view."""
        sc = self.scene
        cam_p = np.asarray(d.cam_xpos[sc.cam_id], np.float64)
        cam_r = np.asarray(d.cam_xmat[sc.cam_id], np.float64).reshape(3, 3)
        vec = (sc.dirs.astype(np.float64) @ cam_r.T).reshape(-1)
        n = sc.dirs.shape[0]
        geomid = np.zeros(n, np.int32)
        dist = np.zeros(n, np.float64)
        mujoco.mj_multiRay(
            self.model, d, cam_p, vec, self._groups, 1, -1, geomid, dist, None, n, 1e6
        )
        far = sc.config.far
        z = np.where(geomid >= 0, dist, np.inf)  # |vec_z| = 1 in the camera frame: z-depth
        depth = np.minimum(z, far) / far
        seg = (geomid >= 0) & (z < far) & self._target_geom[np.maximum(geomid, 0)]
        h, w = sc.shape
        return depth.reshape(h, w).astype(np.float32), seg.reshape(h, w).astype(np.float32)
