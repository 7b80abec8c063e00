"""Neural MP point clouds: the Panda's surface at q (JAX FK), obstacle surfaces, labels.

The Neural MP policy observes one labelled cloud (thesis ch.5): the robot at the current
joints q (2048 points), the robot at the goal g (2048) and the obstacles (4096), labels
0 robot / 1 obstacle / 2 goal; an object held in the hand counts as robot. Robot points are
fresh area-weighted samples of the Panda's link meshes every call: the triangles of every
mesh geom on link0..link7, hand and fingers are stored host-side once, in the frame of the
kinematic-chain body that carries them (`PandaKinematics`: link0 = base, link1..link7,
hand; the fingers ride on the hand at a fixed opening), and `RobotPointSampler.__call__`
draws triangles by area, barycentric points in them, and moves them with JAX FK (jit/vmap
friendly, no host round trip). Obstacle points come from the problem-JSON shapes on the
host (`sample_obstacle_points`, numpy, deterministic in the seed): they are static per
problem, so the data engine stores them with each trajectory.
"""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx.robots.panda.kinematics import PandaKinematics, quat_to_mat

#: Kinematic-chain bodies, in `PandaKinematics.frames` order after the static base.
_CHAIN = ("link0", "link1", "link2", "link3", "link4", "link5", "link6", "link7", "hand")
#: Bodies rigidly carried by a chain body at the fixed finger opening.
_CARRIED = {"left_finger": "hand", "right_finger": "hand"}


@dataclasses.dataclass(frozen=True, eq=False)  # hashed by identity: jax.jit(sampler) works
class RobotPointSampler:
    """Area-weighted surface samples of the Panda at joint configurations.

    tri_body [T] int: index into (link0, link1..link7, hand) of the body carrying triangle t;
    tri_v0, tri_e1, tri_e2 [T, 3] float32: a vertex and two edge vectors in that body's
    frame (m); tri_cdf [T]: cumulative normalised triangle areas. `finger_width` is the
    fixed opening of each finger (m, 0.04 = fully open): the fingers are not actuated here.
    """

    kin: PandaKinematics
    tri_body: np.ndarray
    tri_v0: np.ndarray
    tri_e1: np.ndarray
    tri_e2: np.ndarray
    tri_cdf: np.ndarray
    num_points: int
    finger_width: float
    source: str

    @classmethod
    def from_panda(
        cls, num_points: int = 2048, source: str | None = None, finger_width: float = 0.04
    ) -> RobotPointSampler:
        """Built on the host from `envs_mjx.robots.panda.panda_spec(source)` (default
        "auto": the menagerie Panda if present): every mesh geom of the robot bodies."""
        from envs_mjx.robots.panda.model import FINGER_JOINTS, panda_spec

        spec, src = panda_spec(source or "auto")
        m = spec.compile()
        kin = PandaKinematics.from_model(m)
        d = mujoco.MjData(m)
        for j in FINGER_JOINTS:
            d.qpos[m.jnt_qposadr[m.joint(j).id]] = finger_width
        mujoco.mj_kinematics(m, d)
        chain_id = {m.body(n).id: i for i, n in enumerate(_CHAIN)}
        body, v0, e1, e2, area = [], [], [], [], []
        for g in range(m.ngeom):
            if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
                continue
            b = int(m.geom_bodyid[g])
            name = m.body(b).name
            host = chain_id.get(b)
            if host is None and name in _CARRIED:
                host = chain_id[m.body(_CARRIED[name]).id]
            if host is None:
                continue
            mid = int(m.geom_dataid[g])
            va, nv = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
            fa, nf = m.mesh_faceadr[mid], m.mesh_facenum[mid]
            verts = np.asarray(m.mesh_vert[va : va + nv], np.float64)
            faces = np.asarray(m.mesh_face[fa : fa + nf])
            # Mesh -> world (geom pose at the current qpos), then world -> host body frame.
            world = verts @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
            hb = [k for k, v in chain_id.items() if v == host][0]
            local = (world - d.xpos[hb]) @ d.xmat[hb].reshape(3, 3)
            tri = local[faces]
            a, b_, c = tri[:, 0], tri[:, 1], tri[:, 2]
            ar = 0.5 * np.linalg.norm(np.cross(b_ - a, c - a), axis=1)
            body.append(np.full(len(tri), host))
            v0.append(a)
            e1.append(b_ - a)
            e2.append(c - a)
            area.append(ar)
        if not body:
            raise RuntimeError(f"source: the {src.name} Panda has no mesh geoms to sample")
        area = np.concatenate(area)
        cdf = np.cumsum(area) / area.sum()
        return cls(
            kin,
            np.concatenate(body).astype(np.int32),
            np.concatenate(v0).astype(np.float32),
            np.concatenate(e1).astype(np.float32),
            np.concatenate(e2).astype(np.float32),
            cdf.astype(np.float32),
            int(num_points),
            float(finger_width),
            src.name,
        )

    def body_frames(self, q: jax.Array) -> tuple[jax.Array, jax.Array]:
        """World (= robot base frame) poses of (link0, link1..link7, hand) at arm joints q
        [7] rad: positions [9, 3] m, rotations [9, 3, 3]."""
        ps, rs, _, _ = self.kin.frames(q)
        bp = jnp.asarray(self.kin.base_pos, jnp.float32)[None]
        br = quat_to_mat(jnp.asarray(self.kin.base_quat, jnp.float32))[None]
        return jnp.concatenate([bp, ps]), jnp.concatenate([br, rs])

    def local_points(self, key: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
        """n area-weighted samples: (body index [n], point in that body's frame [n, 3])."""
        k1, k2 = jax.random.split(key)
        u = jax.random.uniform(k1, (n,))
        t = jnp.clip(jnp.searchsorted(jnp.asarray(self.tri_cdf), u), 0, len(self.tri_cdf) - 1)
        r = jax.random.uniform(k2, (n, 2))
        s = jnp.sqrt(r[:, 0:1])  # uniform in a triangle: (1 - s) v0 + s(1 - r2) v1 + s r2 v2
        a, b = s * (1.0 - r[:, 1:2]), s * r[:, 1:2]
        p = (
            jnp.asarray(self.tri_v0)[t]
            + a * jnp.asarray(self.tri_e1)[t]
            + b * jnp.asarray(self.tri_e2)[t]
        )
        return jnp.asarray(self.tri_body)[t], p

    def __call__(
        self,
        q: jax.Array,
        key: jax.Array,
        in_hand_points: jax.Array | None = None,
        has_in_hand: bool | jax.Array = True,
    ) -> jax.Array:
        """Robot surface points at arm joints `q` (float32 [7], rad): float32
        [num_points, 3] in the robot base frame.

        `in_hand_points` [M, 3] (M < num_points, hand frame, m): moved with the hand and put
        in the last M slots; where `has_in_hand` is False (may be traced: batches mixing
        problems with and without an object) those slots keep robot samples."""
        body, local = self.local_points(key, self.num_points)
        ps, rs = self.body_frames(q)
        pts = ps[body] + jnp.einsum("nij,nj->ni", rs[body], local)
        if in_hand_points is None:
            return pts
        m = in_hand_points.shape[0]
        if m >= self.num_points:
            raise ValueError(f"in_hand_points: {m} points leave no room in {self.num_points}")
        held = ps[-1] + jnp.asarray(in_hand_points, jnp.float32) @ rs[-1].T
        tail = jnp.where(jnp.asarray(has_in_hand), held, pts[-m:])
        return jnp.concatenate([pts[:-m], tail])


# ----------------------------------------------------------------------------- obstacles


def _rot(quat) -> np.ndarray:
    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, np.asarray(quat, np.float64))
    return r.reshape(3, 3)


def _mesh_triangles(shape: dict, base_dir=None) -> np.ndarray:
    import trimesh

    path = shape["path"]
    if base_dir is not None and not os.path.isabs(path):
        path = os.path.join(base_dir, path)
    mesh = trimesh.load(path, force="mesh")
    return np.asarray(mesh.vertices, np.float64)[np.asarray(mesh.faces)] * np.asarray(
        shape["scale"], np.float64
    )


def shape_area(shape: dict, base_dir=None) -> float:
    """Surface area (m^2) of one problem-JSON shape."""
    t = shape["type"]
    if t == "box":
        a, b, c = shape["half_extents"]
        return 8.0 * (a * b + b * c + c * a)
    if t == "sphere":
        return 4.0 * np.pi * shape["radius"] ** 2
    if t == "cylinder":
        r, h = shape["radius"], shape["half_length"]
        return 4.0 * np.pi * r * h + 2.0 * np.pi * r * r
    tri = _mesh_triangles(shape, base_dir)
    return float(
        0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    )


def sample_shape_surface(
    shape: dict, n: int, rng: np.random.Generator, base_dir=None
) -> np.ndarray:
    """n uniform (area-weighted) points on one shape's surface, in the frame the shape's
    pose is given in: float64 [n, 3], m."""
    t = shape["type"]
    if t == "sphere":
        v = rng.normal(size=(n, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        return np.asarray(shape["position"]) + shape["radius"] * v
    if t == "box":
        h = np.asarray(shape["half_extents"], np.float64)
        face_area = np.array([h[1] * h[2], h[0] * h[2], h[0] * h[1]])  # faces normal to x, y, z
        axis = rng.choice(3, size=n, p=face_area / face_area.sum())
        local = rng.uniform(-h, h, (n, 3))
        local[np.arange(n), axis] = h[axis] * rng.choice([-1.0, 1.0], size=n)
    elif t == "cylinder":
        r, hl = shape["radius"], shape["half_length"]
        side = rng.uniform(size=n) < (2 * hl) / (2 * hl + r)  # side 4 pi r h vs caps 2 pi r^2
        ang = rng.uniform(0, 2 * np.pi, n)
        rad = np.where(side, r, r * np.sqrt(rng.uniform(size=n)))
        z = np.where(side, rng.uniform(-hl, hl, n), hl * rng.choice([-1.0, 1.0], size=n))
        local = np.stack([rad * np.cos(ang), rad * np.sin(ang), z], 1)
    elif t == "mesh":
        tri = _mesh_triangles(shape, base_dir)
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        k = rng.choice(len(tri), size=n, p=area / area.sum())
        s, u = np.sqrt(rng.uniform(size=(n, 1))), rng.uniform(size=(n, 1))
        local = (1 - s) * tri[k, 0] + s * (1 - u) * tri[k, 1] + s * u * tri[k, 2]
    else:
        raise ValueError(f"type: unknown shape type {t!r}")
    return np.asarray(shape["position"]) + local @ _rot(shape["quaternion_wxyz"]).T


def sample_obstacle_points(
    obstacles: list[dict], num_points: int = 4096, seed: int = 0, base_dir=None
) -> np.ndarray:
    """Area-weighted samples of the obstacle shapes' surfaces (problem-JSON dicts, base
    frame): float32 [num_points, 3], m. Deterministic in `seed`; zeros when there are no
    obstacles."""
    if not obstacles:
        return np.zeros((num_points, 3), np.float32)
    rng = np.random.default_rng(seed)
    area = np.array([shape_area(o, base_dir) for o in obstacles])
    counts = rng.multinomial(num_points, area / area.sum())
    pts = [
        sample_shape_surface(o, int(c), rng, base_dir)
        for o, c in zip(obstacles, counts, strict=True)
        if c
    ]
    out = np.concatenate(pts)
    return out[rng.permutation(len(out))].astype(np.float32)


def scene_point_cloud(
    robot_pts: jax.Array, goal_pts: jax.Array, obstacle_pts: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """The policy's labelled cloud: points float32 [R + G + O, 3] (robot, obstacles, goal
    robot, in that order) and labels int32 [R + G + O]: 0 robot, 1 obstacle, 2 goal."""
    pts = jnp.concatenate([robot_pts, obstacle_pts, goal_pts]).astype(jnp.float32)
    labels = jnp.concatenate(
        [
            jnp.zeros(robot_pts.shape[0], jnp.int32),
            jnp.ones(obstacle_pts.shape[0], jnp.int32),
            jnp.full(goal_pts.shape[0], 2, jnp.int32),
        ]
    )
    return pts, labels


__all__ = [
    "RobotPointSampler",
    "sample_obstacle_points",
    "sample_shape_surface",
    "scene_point_cloud",
    "shape_area",
]
