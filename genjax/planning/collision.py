"""Vectorised Panda collision checking against box and sphere obstacles (JAX, batched).

The Neural MP expert needs "perfect" collision checking at a 1 cm collision distance (thesis
ch.5), for thousands of joint configurations per call. The robot is a union of spheres fixed
in link frames (`PANDA_SPHERES`), moved by the JAX forward kinematics of
`envs_mjx.robots.panda.kinematics`; obstacles are oriented boxes and spheres; a configuration
is free when every robot sphere keeps `margin` metres from every obstacle and the joints are
inside their limits. An object held in the hand is a box in the hand frame, covered by a grid
of spheres and treated as part of the robot. Self-collision is not checked.

Sphere model. Fitted offline to menagerie's `franka_emika_panda/panda.xml` collision meshes
(`assets/link*.stl`, `hand.stl`, `finger_0.obj`, plus the finger-tip pad boxes): for each body
the convex hull of its collision geometry (what MuJoCo collides) was sampled (all vertices +
6000 area-weighted surface points), k-means-clustered into k spheres, each centred at its
cluster's bounding-box centre with radius = the farthest cluster point (+0.5 mm). Every hull
sample therefore lies inside some sphere, so the model over-approximates the mesh Panda
(`tests/test_planning.py` cross-checks it against CPU MuJoCo). Counts: link0 4, link1..4 5
each, link5 8, link6 6, link7 4, hand 6, each finger 3 (54 spheres). Rows are (x, y, z, r) in
the body frame, metres. Fingers are placed at a fixed opening (`finger_opening`, per finger).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx.core import config as cfg_lib
from envs_mjx.robots.panda.kinematics import PandaKinematics, quat_to_mat

#: Robot spheres (x, y, z, radius) in each body frame, metres; see the module docstring.
PANDA_SPHERES: dict[str, tuple[tuple[float, float, float, float], ...]] = {
    "link0": (
        (-0.0089, +0.0011, +0.1021, 0.0827),
        (-0.0058, -0.0484, +0.0514, 0.0992),
        (-0.0009, +0.0433, +0.0475, 0.1000),
        (-0.0978, +0.0008, +0.0539, 0.0983),
    ),
    "link1": (
        (+0.0001, -0.0046, -0.1462, 0.0758),
        (-0.0030, -0.0387, -0.1029, 0.0894),
        (+0.0027, -0.0143, -0.0675, 0.0857),
        (+0.0006, -0.0862, -0.0086, 0.0763),
        (-0.0000, -0.0222, +0.0010, 0.0828),
    ),
    "link2": (
        (-0.0001, -0.1429, +0.0051, 0.0794),
        (+0.0059, -0.0792, +0.0196, 0.0842),
        (-0.0073, -0.1014, +0.0410, 0.0881),
        (+0.0000, -0.0049, +0.0883, 0.0720),
        (-0.0000, -0.0050, +0.0138, 0.0837),
    ),
    "link3": (
        (+0.0826, +0.0696, -0.0055, 0.0682),
        (+0.0618, +0.0174, -0.0793, 0.0772),
        (+0.0687, +0.0065, +0.0061, 0.0756),
        (+0.0124, +0.0417, -0.0491, 0.0788),
        (-0.0095, -0.0020, -0.0640, 0.0832),
    ),
    "link4": (
        (-0.0194, -0.0089, +0.0127, 0.0781),
        (-0.0043, +0.0097, +0.0635, 0.0742),
        (-0.0139, +0.0777, +0.0057, 0.0824),
        (-0.0617, +0.0584, +0.0549, 0.0866),
        (-0.0972, +0.0646, -0.0071, 0.0827),
    ),
    "link5": (
        (-0.0003, +0.0431, -0.0009, 0.0564),
        (-0.0008, +0.0909, +0.0141, 0.0583),
        (+0.0003, +0.0809, -0.0516, 0.0620),
        (-0.0008, +0.0816, -0.1139, 0.0489),
        (+0.0184, +0.0505, -0.1695, 0.0617),
        (-0.0149, +0.0474, -0.1891, 0.0656),
        (+0.0152, +0.0109, -0.2137, 0.0736),
        (-0.0159, +0.0021, -0.2142, 0.0734),
    ),
    "link6": (
        (-0.0175, -0.0002, +0.0158, 0.0575),
        (+0.0242, -0.0172, -0.0054, 0.0673),
        (+0.0258, +0.0495, +0.0060, 0.0681),
        (+0.0988, -0.0203, -0.0003, 0.0575),
        (+0.0546, -0.0043, +0.0355, 0.0610),
        (+0.0987, +0.0443, +0.0010, 0.0590),
    ),
    "link7": (
        (-0.0178, -0.0164, +0.0794, 0.0454),
        (+0.0312, -0.0107, +0.0794, 0.0487),
        (-0.0090, +0.0327, +0.0794, 0.0474),
        (+0.0465, +0.0452, +0.0794, 0.0451),
    ),
    "hand": (
        (+0.0001, +0.0755, +0.0278, 0.0471),
        (+0.0002, +0.0491, +0.0440, 0.0456),
        (-0.0000, +0.0196, +0.0053, 0.0495),
        (+0.0000, -0.0193, +0.0368, 0.0461),
        (+0.0001, -0.0618, -0.0007, 0.0508),
        (+0.0002, -0.0770, +0.0356, 0.0413),
    ),
    "finger": (
        (+0.0050, +0.0106, +0.0398, 0.0178),
        (-0.0049, +0.0106, +0.0398, 0.0178),
        (+0.0000, +0.0144, +0.0163, 0.0231),
    ),
}

#: The hand and finger fitted with a bounded bulge (`genjax.planning.sphere_fit`,
#: `python -m genjax.planning.sphere_fit --tol hand=0.012,left_finger=0.008`): no sphere
#: reaches more than 1.25 cm beyond the hand's collision hull (PANDA_SPHERES' 6: 3.2 cm) or
#: 0.85 cm beyond the finger's, pads included (PANDA_SPHERES' 3: 1.3 cm), at 18 + 2 x 9
#: spheres instead of 6 + 2 x 3. Chosen by `CheckerConfig.fine_hand` (off by default: in
#: PSL's PickPlaceCanBread it did not free the bread pre-grasps blocked at 0 and +2 cm, and
#: solved 3 of seeds 21-31 vs 4 with the first model,
#: `benchmarks/results/2026-12-24_psl_fine_hand_canbread_cpu.json`).
FINE_SPHERES: dict[str, tuple[tuple[float, float, float, float], ...]] = {
    "hand": (
        (+0.0014, -0.0050, +0.0101, 0.0407),
        (+0.0014, +0.0700, +0.0161, 0.0361),
        (+0.0014, -0.0740, +0.0431, 0.0314),
        (-0.0016, -0.0560, +0.0041, 0.0328),
        (+0.0014, +0.0340, +0.0161, 0.0388),
        (-0.0016, +0.0760, +0.0461, 0.0316),
        (+0.0014, -0.0320, +0.0431, 0.0325),
        (+0.0014, +0.0190, +0.0461, 0.0317),
        (-0.0016, -0.0830, +0.0041, 0.0285),
        (-0.0016, +0.0370, +0.0461, 0.0315),
        (+0.0014, -0.0410, +0.0101, 0.0360),
        (+0.0014, -0.0830, +0.0431, 0.0293),
        (-0.0046, -0.0110, +0.0491, 0.0281),
        (-0.0046, -0.0800, -0.0199, 0.0146),
        (-0.0016, +0.0430, +0.0131, 0.0381),
        (-0.0046, -0.0590, +0.0491, 0.0281),
        (-0.0016, +0.0730, +0.0281, 0.0342),
        (-0.0286, +0.0070, +0.0011, 0.0148),
    ),
    "finger": (
        (+0.0015, +0.0150, +0.0121, 0.0165),
        (+0.0015, +0.0090, +0.0391, 0.0162),
        (-0.0015, +0.0120, +0.0211, 0.0167),
        (-0.0015, +0.0120, +0.0091, 0.0163),
        (-0.0015, +0.0060, +0.0481, 0.0138),
        (-0.0015, +0.0180, +0.0091, 0.0163),
        (-0.0015, +0.0120, +0.0241, 0.0166),
        (+0.0015, +0.0150, +0.0091, 0.0174),
        (+0.0015, +0.0060, +0.0031, 0.0115),
    ),
}

#: Finger body origin in the hand frame (menagerie: both fingers at z = 0.0584 m; the right
#: finger is the left one turned 180 deg about z, and each slides along its own +y).
_FINGER_Z = 0.0584
_CHAIN = ("link1", "link2", "link3", "link4", "link5", "link6", "link7", "hand")


@dataclasses.dataclass(frozen=True)
class CheckerConfig:
    """Collision-checker settings."""

    margin: float = cfg_lib.field(
        0.01,
        doc="Collision distance: robot-obstacle clearance below this is a collision (m).",
        low=0.0,
    )
    resolution: float = cfg_lib.field(
        0.015,
        doc="Motion checks: max joint change per interpolation step (rad).",
        low=1e-4,
        high=0.5,
    )
    finger_opening: float = cfg_lib.field(
        0.04, doc="Fixed finger opening per finger during planning (m).", low=0.0, high=0.04
    )
    held_box_spheres: int = cfg_lib.field(
        3, doc="Spheres per axis covering an in-hand box.", low=1, high=10
    )
    include_base: bool = cfg_lib.field(
        False,
        doc="Also check link0 (static base; its spheres reach 5 cm below z=0, so a table the robot stands on would always collide).",
    )
    fine_hand: bool = cfg_lib.field(
        False,
        doc="Hand and fingers by FINE_SPHERES (at most 1.25 / 0.85 cm beyond their meshes, 36 spheres) instead of PANDA_SPHERES' 12 (3.2 / 1.3 cm).",
    )
    cloud_tree_min: int = cfg_lib.field(
        64,
        doc="Obstacle spheres of one radius, at least this many (a voxelised point cloud), are answered by an exact host k-d tree instead of the JAX kernel (0: never).",
        low=0,
    )


@dataclasses.dataclass(frozen=True)
class Obstacles:
    """Oriented boxes and spheres in the robot base frame (float32 numpy arrays, metres).

    box_pos [B, 3], box_quat [B, 4] (w, x, y, z), box_half [B, 3] half extents;
    sphere_pos [S, 3], sphere_radius [S]. B or S may be 0.
    """

    box_pos: np.ndarray
    box_quat: np.ndarray
    box_half: np.ndarray
    sphere_pos: np.ndarray
    sphere_radius: np.ndarray

    @classmethod
    def make(cls, boxes=(), spheres=()) -> Obstacles:
        """From `boxes` [(pos[3], quat[4], half[3]), ...] and `spheres` [(pos[3], r), ...]."""
        bp = np.array([b[0] for b in boxes], np.float32).reshape(-1, 3)
        bq = np.array([b[1] for b in boxes], np.float32).reshape(-1, 4)
        bh = np.array([b[2] for b in boxes], np.float32).reshape(-1, 3)
        sp = np.array([s[0] for s in spheres], np.float32).reshape(-1, 3)
        sr = np.array([s[1] for s in spheres], np.float32).reshape(-1)
        return cls(bp, bq, bh, sp, sr)

    @classmethod
    def from_shapes(cls, shapes, base_dir=None) -> Obstacles:
        """From problem-JSON shape dicts (`envs_mjx.assets.scenes.problems`). Boxes and spheres
        are exact; a cylinder becomes its bounding box and a mesh the bounding box of its
        scaled vertices in the mesh frame (conservative: each substitute contains the shape)."""
        boxes, spheres = [], []
        for o in shapes:
            t = o["type"]
            if t == "box":
                boxes.append((o["position"], o["quaternion_wxyz"], o["half_extents"]))
            elif t == "sphere":
                spheres.append((o["position"], o["radius"]))
            elif t == "cylinder":
                r, h = o["radius"], o["half_length"]
                boxes.append((o["position"], o["quaternion_wxyz"], (r, r, h)))
            elif t == "mesh":
                boxes.append(_mesh_box(o, base_dir))
            else:
                raise ValueError(f"type: unknown obstacle type {t!r}")
        return cls.make(boxes=boxes, spheres=spheres)

    def padded(self) -> Obstacles:
        """At least one box and one sphere (dummies 1 km away) so reductions never see 0."""
        far = np.float32(1e3)
        bp, bq, bh, sp, sr = (
            self.box_pos,
            self.box_quat,
            self.box_half,
            self.sphere_pos,
            self.sphere_radius,
        )
        if len(bp) == 0:
            bp, bq, bh = (
                np.full((1, 3), far, np.float32),
                np.array([[1, 0, 0, 0]], np.float32),
                np.full((1, 3), 1e-3, np.float32),
            )
        if len(sp) == 0:
            sp, sr = np.full((1, 3), far, np.float32), np.full((1,), 1e-3, np.float32)
        return Obstacles(bp, bq, bh, sp, sr)


def _mesh_box(o: dict, base_dir=None) -> tuple:
    """(pos, quat, half) of the bounding box, in the mesh frame, of a mesh shape dict."""
    import os

    import trimesh

    path = o["path"]
    if base_dir is not None and not os.path.isabs(path):
        path = os.path.join(base_dir, path)
    v = np.asarray(trimesh.load(path, force="mesh").vertices, np.float64)
    v = v * np.asarray(o["scale"], np.float64)
    lo, hi = v.min(0), v.max(0)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.asarray(o["quaternion_wxyz"], np.float64))
    pos = np.asarray(o["position"], np.float64) + rot.reshape(3, 3) @ ((lo + hi) / 2)
    return pos, o["quaternion_wxyz"], (hi - lo) / 2


def held_object(shape: dict | None) -> dict:
    """CollisionChecker keyword arguments for an in-hand problem-JSON shape (hand frame):
    a sphere is itself, anything else the box that contains it."""
    if shape is None:
        return {}
    if shape["type"] == "sphere":
        return {"held_sphere": (shape["position"], shape["radius"])}
    obs = Obstacles.from_shapes([shape])
    return {"held_box": (obs.box_pos[0], obs.box_quat[0], obs.box_half[0])}


def box_sdf(
    points: jax.Array, box_pos: jax.Array, box_rot: jax.Array, box_half: jax.Array
) -> jax.Array:
    """Signed distance (m) from `points` [..., 3] to a box (centre [3], rotation [3, 3] box to
    world, half extents [3]); negative inside."""
    local = (points - box_pos) @ box_rot  # row-vector form of R^T (p - c)
    q = jnp.abs(local) - box_half
    outside = jnp.linalg.norm(jnp.maximum(q, 0.0), axis=-1)
    inside = jnp.minimum(jnp.max(q, axis=-1), 0.0)
    return outside + inside


def sphere_box_distance(
    centres: jax.Array,
    radii: jax.Array,
    box_pos: jax.Array,
    box_quat: jax.Array,
    box_half: jax.Array,
) -> jax.Array:
    """Signed distance (m) between spheres (centres [S, 3], radii [S]) and boxes (pos [B, 3],
    quat [B, 4] wxyz, half extents [B, 3]): float [S, B], negative when they overlap."""
    rot = quat_to_mat(box_quat)  # [B, 3, 3]
    d = jax.vmap(lambda p, r, h: box_sdf(centres, p, r, h), out_axes=1)(box_pos, rot, box_half)
    return d - radii[:, None]


def sphere_sphere_distance(
    centres: jax.Array, radii: jax.Array, pos: jax.Array, radius: jax.Array
) -> jax.Array:
    """Signed distance (m) between spheres [S] and spheres [K]: float [S, K]."""
    return jnp.linalg.norm(centres[:, None] - pos[None], axis=-1) - radii[:, None] - radius[None]


def held_box_spheres(pos, quat, half, n: int) -> np.ndarray:
    """Spheres (x, y, z, r) [n^3, 4] covering a box (hand-frame pos [3], quat [4], half [3]):
    an n x n x n grid of cells, each covered by its circumscribed sphere."""
    half = np.asarray(half, np.float64)
    cell = half / n  # half size of one cell
    ticks = [(-half[i] + cell[i] * (2 * np.arange(n) + 1)) for i in range(3)]
    grid = np.stack(np.meshgrid(*ticks, indexing="ij"), -1).reshape(-1, 3)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.asarray(quat, np.float64))
    centres = grid @ rot.reshape(3, 3).T + np.asarray(pos, np.float64)
    r = np.full((len(centres), 1), np.linalg.norm(cell))
    return np.concatenate([centres, r], 1).astype(np.float32)


@functools.cache
def default_kinematics() -> PandaKinematics:
    """Kinematics of the normalised menagerie-or-fallback Panda (built once per process)."""
    from envs_mjx.robots.panda.model import panda_spec

    spec, _ = panda_spec()
    return PandaKinematics.from_model(spec.compile())


def _robot_spheres(
    finger_opening: float, held: np.ndarray | None, include_base: bool, fine_hand: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """(body index per sphere [S] into [link0, link1..hand], local (x,y,z,r) [S, 4])."""
    table = {**PANDA_SPHERES, **FINE_SPHERES} if fine_hand else PANDA_SPHERES
    idx, local = [], []
    for b, name in enumerate(("link0",) + _CHAIN):
        if name == "link0" and not include_base:
            continue
        for s in table[name]:
            idx.append(b)
            local.append(s)
    hand = len(_CHAIN)
    for sign in (1.0, -1.0):  # left finger, right finger (turned 180 deg about z)
        for x, y, z, r in table["finger"]:
            idx.append(hand)
            local.append((sign * x, sign * (y + finger_opening), z + _FINGER_Z, r))
    if held is not None:
        for s in held:
            idx.append(hand)
            local.append(tuple(s))
    return np.array(idx), np.array(local, np.float32)


def _rounded_box_params(obs: Obstacles) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every obstacle as a rounded box: (centre [K, 3], world-to-box rotation rows [K, 3, 3],
    half extents [K, 3], rounding radius [K]); a sphere is a zero-size box rounded by its
    radius, so one signed distance serves both."""
    rot = np.zeros((len(obs.box_quat), 9))
    for i, q in enumerate(obs.box_quat):
        mujoco.mju_quat2Mat(rot[i], np.asarray(q, np.float64))
    rows = rot.reshape(-1, 3, 3).transpose(0, 2, 1)  # row i of R^T = box axis i in world
    n_s = len(obs.sphere_pos)
    centre = np.concatenate([obs.box_pos, obs.sphere_pos]).astype(np.float32)
    rows = np.concatenate([rows, np.repeat(np.eye(3)[None], n_s, 0)]).astype(np.float32)
    half = np.concatenate([obs.box_half, np.zeros((n_s, 3))]).astype(np.float32)
    rnd = np.concatenate([np.zeros(len(obs.box_pos)), obs.sphere_radius]).astype(np.float32)
    return centre, rows, half, rnd


def _rounded_box_sdf_np(p: np.ndarray, centre, rows, half, rnd) -> np.ndarray:
    """Host signed distance from points p [S, 3] to rounded boxes [K]: [S, K]."""
    local = np.einsum("kij,skj->ski", rows, p[:, None] - centre[None])
    q = np.abs(local) - half[None]
    out = np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)
    return out - rnd[None]


_ZERO_FRAMES: dict[int, tuple] = {}


def _zero_frames(kin: PandaKinematics) -> tuple[np.ndarray, ...]:
    """`kin.frames` at q = 0 as float64 numpy, once per kinematics (one jit, not dozens of
    eager op compiles per checker)."""
    if id(kin) not in _ZERO_FRAMES:
        out = jax.jit(kin.frames)(jnp.zeros(7, jnp.float32))
        _ZERO_FRAMES[id(kin)] = (kin, tuple(np.asarray(a, np.float64) for a in out))
    return _ZERO_FRAMES[id(kin)][1]


def reach_balls(
    kin: PandaKinematics, sphere_body: np.ndarray, sphere_local: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For each robot sphere a world-fixed ball (centre [S, 3], radius [S]) that contains
    its centre in every configuration (any q, not only inside the limits).

    By the triangle inequality along the chain: distances between points fixed in one link
    (joint anchors, sphere centres) never change. A link1 point circles the joint-1 axis
    (ball about its projection on the axis); deeper points stay within (joint-2 anchor's
    distance to the joint-1 axis) + the anchor-to-anchor lengths up to its link + its own
    distance to that link's joint anchor, of the projection of joint 2's anchor on axis 1."""
    ps, rs, anchors, axes = _zero_frames(kin)
    base_p = np.asarray(kin.base_pos, np.float64)
    base_r = np.zeros(9)
    mujoco.mju_quat2Mat(base_r, np.asarray(kin.base_quat, np.float64))
    base_r = base_r.reshape(3, 3)
    ps = np.concatenate([base_p[None], ps])
    rs = np.concatenate([base_r[None], rs])
    # hinge index per body in [link0, link1..hand]: -1 for link0, else the last hinge.
    hinge = [-1]
    last = -1
    for i, j in enumerate(kin.joint_index):
        if j >= 0:
            last = i
        hinge.append(last)
    a1, w1 = anchors[0], axes[0] / np.linalg.norm(axes[0])
    a2 = anchors[1]
    c2 = a1 + np.dot(a2 - a1, w1) * w1  # world-fixed: a2 circles axis 1 about it
    e2 = np.linalg.norm(a2 - c2)
    chain = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(anchors, axis=0), axis=1))])
    world = ps[sphere_body] + np.einsum("sij,sj->si", rs[sphere_body], sphere_local[:, :3])
    centre, radius = np.zeros_like(world), np.zeros(len(world))
    for s, b in enumerate(sphere_body):
        h = hinge[b]
        x = world[s]
        if h < 0:  # the static base
            centre[s] = x
        elif h == 0:  # link1
            centre[s] = a1 + np.dot(x - a1, w1) * w1
            radius[s] = np.linalg.norm(x - centre[s])
        else:
            centre[s] = c2
            radius[s] = e2 + (chain[h] - chain[1]) + np.linalg.norm(x - anchors[h])
    return centre.astype(np.float32), (radius + 1e-4).astype(np.float32)


def _bucket(n: int, low: int, base: int = 2) -> int:
    """Smallest power of `base` >= n, at least `low` (padded shapes: few compiles)."""
    k = 1
    while k < n:
        k *= base
    return max(low, k)


def _place_spheres(kin: PandaKinematics, q, sphere_body, sphere_local) -> jax.Array:
    """World centres [S, 3] of robot spheres (body index [S] into [link0, link1..hand], local
    (x, y, z, r) [S, 4]) at arm joints `q` [7]."""
    ps, rs, _, _ = kin.frames(q)
    base_p = jnp.asarray(kin.base_pos, jnp.float32)[None]
    base_r = quat_to_mat(jnp.asarray(kin.base_quat, jnp.float32))[None]
    ps = jnp.concatenate([base_p, ps])
    rs = jnp.concatenate([base_r, rs])
    return ps[sphere_body] + jnp.einsum("sij,sj->si", rs[sphere_body], sphere_local[:, :3])


_COMPILED: dict[int, tuple[PandaKinematics, object]] = {}
_CENTRES: dict[int, tuple[PandaKinematics, object]] = {}


def _compiled_centres(kin: PandaKinematics):
    """One jitted batched robot-sphere placement per kinematics (qs [N, 7], sphere body [S],
    local (x, y, z, r) [S, 4] -> world centres [N, S, 3]), shared by every checker."""

    if id(kin) not in _CENTRES:
        one = functools.partial(_place_spheres, kin)
        _CENTRES[id(kin)] = (kin, jax.jit(jax.vmap(one, in_axes=(0, None, None))))
    return _CENTRES[id(kin)][1]


def _compiled_distance(kin: PandaKinematics):
    """One jitted batched distance per kinematics, shared by every checker of the process.

    Scene and robot arrive as arguments (not constants), so new scenes, held objects and
    culled pair lists only recompile when their padded sizes change."""

    def one(q, sphere_body, sphere_local, centre, rows, half, rnd):
        c = _place_spheres(kin, q, sphere_body, sphere_local)
        x = c[:, None, :] - centre  # [S, K, 3]: each sphere against its own candidate list
        # Rotation written out component-wise: elementwise ops fuse into one loop with the
        # final min (a dot or a gather of per-configuration values here runs memory-bound,
        # ~8x slower on CPU).
        q3 = [
            jnp.abs(
                x[..., 0] * rows[..., i, 0]
                + x[..., 1] * rows[..., i, 1]
                + x[..., 2] * rows[..., i, 2]
            )
            - half[..., i]
            for i in range(3)
        ]
        m3 = [jnp.maximum(v, 0.0) for v in q3]
        outside = jnp.sqrt(m3[0] * m3[0] + m3[1] * m3[1] + m3[2] * m3[2])
        inside = jnp.minimum(jnp.maximum(jnp.maximum(q3[0], q3[1]), q3[2]), 0.0)
        return (outside + inside - rnd).min()

    if id(kin) not in _COMPILED:  # keyed by identity; the entry keeps `kin` alive
        _COMPILED[id(kin)] = (kin, jax.jit(jax.vmap(one, in_axes=(0,) + (None,) * 6)))
    return _COMPILED[id(kin)][1]


class CollisionChecker:
    """Batched validity of Panda joint configurations in a static obstacle scene.

    `check(qs)` answers thousands of configurations per call (one jitted JAX computation;
    batch sizes are padded to powers of two so few shapes compile). `n_checks` counts the
    configurations checked, for the expert's statistics.

    Speed: obstacles are culled per robot sphere once per scene. Each sphere's centre stays
    inside a world-fixed ball in every configuration (`reach_balls`); only obstacles whose
    signed distance from that ball is below `margin` + the sphere radius are candidates of
    that sphere, and each call is one fused elementwise kernel over [spheres, candidates]
    (rounded-box signed distance: boxes and spheres alike). The culling is exact for
    `check`: a dropped pair can never come within the margin. `distance` is exact whenever
    the true distance is at most the margin and otherwise may over-estimate it (dropped
    obstacles are not looked at). `n_pairs` / `n_pairs_all`: tested vs all sphere-obstacle
    pairs of the kernel.

    Clouds: obstacle spheres that share one radius, at least `cfg.cloud_tree_min` of them
    (PSL's voxelised camera cloud: ~1,500 spheres, nearly all candidates of the distal robot
    spheres, so the kernel cost 1-4 ms per configuration and a compile per scene size), go to
    a host k-d tree over their centres instead: the robot spheres are placed by one jitted
    batched forward kinematics (its shape does not depend on the scene), and each is queried
    for its nearest cloud centre within `margin` + its radius + the cloud radius. For spheres
    of one radius the nearest centre is the nearest sphere, so the verdict and every distance
    up to the margin are the same as the kernel's.
    """

    def __init__(
        self,
        obstacles: Obstacles,
        cfg: CheckerConfig | None = None,
        kinematics: PandaKinematics | None = None,
        held_box=None,
        held_sphere=None,
    ):
        """`held_box`: optional (pos [3], quat [4], half [3]) of an object in the hand frame;
        `held_sphere`: optional (pos [3], radius) in the hand frame."""
        self.cfg = cfg_lib.validate(cfg or CheckerConfig())
        self.kin = kinematics or default_kinematics()
        self.obstacles = obstacles
        held = None
        if held_box is not None:
            held = held_box_spheres(*held_box, n=self.cfg.held_box_spheres)
        if held_sphere is not None:
            s = np.array([[*held_sphere[0], held_sphere[1]]], np.float32)
            held = s if held is None else np.concatenate([held, s])
        self.sphere_body, self.sphere_local = _robot_spheres(
            self.cfg.finger_opening, held, self.cfg.include_base, self.cfg.fine_hand
        )
        self.lower = np.asarray(self.kin.lower, np.float32)
        self.upper = np.asarray(self.kin.upper, np.float32)
        self._tree = None
        sr = np.asarray(obstacles.sphere_radius, np.float32)
        if 0 < self.cfg.cloud_tree_min <= len(sr) and np.all(sr == sr[0]):
            from scipy.spatial import cKDTree

            self._tree = cKDTree(np.asarray(obstacles.sphere_pos, np.float64))
            self._tree_radius = float(sr[0])
            self._tree_bound = float(self.cfg.margin + self.sphere_local[:, 3].max() + sr[0] + 1e-3)
            self._centres = _compiled_centres(self.kin)
            self._centre_args = (
                jnp.asarray(self.sphere_body.astype(np.int32)),
                jnp.asarray(self.sphere_local),
            )
            obstacles = dataclasses.replace(
                obstacles,
                sphere_pos=np.zeros((0, 3), np.float32),
                sphere_radius=np.zeros((0,), np.float32),
            )
        self._kernel = len(obstacles.box_pos) + len(obstacles.sphere_pos) > 0 or self._tree is None
        centre, rows, half, rnd = _rounded_box_params(obstacles)
        ball_c, ball_r = reach_balls(self.kin, self.sphere_body, self.sphere_local)
        reach = ball_r + self.sphere_local[:, 3] + self.cfg.margin
        near = _rounded_box_sdf_np(ball_c, centre, rows, half, rnd) < reach[:, None]
        counts = near.sum(1)
        self.n_pairs = int(counts.sum())
        self.n_pairs_all = near.size
        # Per-sphere candidate lists, padded to a common length K (and the sphere count to
        # S) with a point 1 km away, so each call is one dense [S, K] kernel.
        # Multiples of 32: little padding, and scenes of similar size share one compile.
        n_s = max(64, -(-len(near) // 32) * 32)
        n_k = max(32, -(-int(counts.max(initial=0)) // 32) * 32)
        idx = np.zeros((n_s, n_k), int)
        valid = np.zeros((n_s, n_k), bool)
        for s in range(len(near)):
            ks = np.nonzero(near[s])[0]
            idx[s, : len(ks)], valid[s, : len(ks)] = ks, True
        if len(centre) == 0:
            centre, rows = np.zeros((1, 3), np.float32), np.eye(3, dtype=np.float32)[None]
            half, rnd = np.zeros((1, 3), np.float32), np.zeros(1, np.float32)
        radius = np.zeros(n_s, np.float32)
        radius[: len(self.sphere_local)] = self.sphere_local[:, 3]
        body = np.zeros(n_s, np.int32)
        body[: len(self.sphere_body)] = self.sphere_body
        local = np.zeros((n_s, 4), np.float32)
        local[: len(self.sphere_local)] = self.sphere_local
        self._args = tuple(
            jnp.asarray(a)
            for a in (
                body,
                local,
                np.where(valid[..., None], centre[idx], 1e3).astype(np.float32),
                rows[idx].astype(np.float32),
                half[idx].astype(np.float32),
                (rnd[idx] + radius[:, None]).astype(np.float32),
            )
        )
        self._distance = _compiled_distance(self.kin)
        self.n_checks = 0

    @property
    def n_spheres(self) -> int:
        return len(self.sphere_local)

    def sphere_centres(self, q: jax.Array) -> jax.Array:
        """World centres [S, 3] (m) of the robot spheres at arm joints `q` [7] (rad)."""
        return _place_spheres(self.kin, q, self.sphere_body, jnp.asarray(self.sphere_local))

    def distance(self, qs) -> np.ndarray:
        """Smallest robot-obstacle signed distance (m) for configurations `qs` [N, 7]: [N]
        (1e3-ish when no obstacle is ever in reach)."""
        qs = np.asarray(qs, np.float32).reshape(-1, 7)
        n = len(qs)
        size = _bucket(n, 1, base=4)  # 1, 4, 16, ...: one compile per bucket and scene size
        pad = jnp.asarray(
            np.concatenate(
                [qs, np.repeat(qs[-1:] if n else np.zeros((1, 7), np.float32), size - n, 0)]
            )
        )
        d = np.full(n, 1e3, np.float32)
        if self._kernel:
            d = np.asarray(self._distance(pad, *self._args))[:n]
        if self._tree is not None and n:
            c = np.asarray(self._centres(pad, *self._centre_args))[:n]  # [n, S, 3]
            dist, _ = self._tree.query(c.reshape(-1, 3), distance_upper_bound=self._tree_bound)
            dist = np.minimum(dist, 1e3).reshape(n, -1)  # none within the bound: inf
            sd = dist - self._tree_radius - self.sphere_local[None, :, 3]
            d = np.minimum(d, sd.min(1).astype(np.float32))
        return d

    def in_limits(self, qs) -> np.ndarray:
        """Joint-limit test for `qs` [N, 7] (rad): bool [N]."""
        qs = np.asarray(qs).reshape(-1, 7)
        return np.all((qs >= self.lower) & (qs <= self.upper), axis=1)

    def check(self, qs) -> np.ndarray:
        """True where configuration `qs[i]` ([N, 7], rad) is inside the joint limits and
        keeps `margin` from every obstacle: bool [N]."""
        qs = np.asarray(qs, np.float32).reshape(-1, 7)
        self.n_checks += len(qs)
        return self.in_limits(qs) & (self.distance(qs) > self.cfg.margin)

    def interpolate(self, path, resolution: float | None = None) -> np.ndarray:
        """Densifies a joint path [T, 7] so no joint moves more than `resolution` (rad) per
        step; keeps every input waypoint. Returns [M, 7]."""
        res = self.cfg.resolution if resolution is None else resolution
        path = np.asarray(path, np.float64).reshape(-1, 7)
        out = [path[:1]]
        for a, b in zip(path[:-1], path[1:], strict=True):
            k = max(1, int(np.ceil(np.max(np.abs(b - a)) / res)))
            t = np.arange(1, k + 1)[:, None] / k
            out.append(a + t * (b - a))
        return np.concatenate(out)

    def check_path(self, path, resolution: float | None = None) -> bool:
        """True when the piecewise-linear joint path [T, 7] is free at `resolution` (rad)."""
        return bool(np.all(self.check(self.interpolate(path, resolution))))

    def check_motion(self, q0, q1, resolution: float | None = None) -> bool:
        """True when the straight joint-space segment q0 -> q1 is free (endpoints included)."""
        return self.check_path(np.stack([np.asarray(q0), np.asarray(q1)]), resolution)
