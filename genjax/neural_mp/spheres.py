"""Panda sphere model for test-time optimisation: robot SDF against scene points.

TTO (thesis ch.5) scores a rollout by the number of obstacle points with robot SDF below
epsilon (1 cm) summed over its waypoints. The robot here is the 54-sphere model of
`genjax.planning.collision.PANDA_SPHERES` (fitted to menagerie's collision meshes so that
every hull sample lies inside a sphere: a conservative over-approximation), without the 4
static link0 spheres: link1-link4 5 spheres each, link5 8, link6 6, link7 4, hand 6 and 3
per finger with the fingers open 4 cm each = 50 spheres, radii 1.8-10 cm. The thesis code
used 28 spheres from link5 to the hand and its text 56 spheres for the whole arm; we keep
the whole moving arm so the score sees shoulder/elbow contacts too. An object in the hand
adds a cuboid (its bounding box in the hand frame), as in the thesis.

`SpherePointSampler` samples robot points on the outer surface of the same spheres; it
stands in for the mesh sampler (`genjax.planning.pointcloud.RobotPointSampler`) where that
is unavailable and is selectable in the training config (`robot_points="spheres"`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.robots.panda.kinematics import quat_to_mat
from genjax.planning.collision import CheckerConfig, CollisionChecker, Obstacles, box_sdf


@functools.cache
def _sphere_checker() -> CollisionChecker:
    return CollisionChecker(Obstacles.make(), CheckerConfig(include_base=False))


class RobotSDF:
    """Signed distance (m) of points to the Panda sphere model (+ optional in-hand cuboid)."""

    def __init__(self):
        ch = _sphere_checker()
        self._checker = ch
        self.kin = ch.kin
        self.radii = np.asarray(ch.sphere_local[:, 3], np.float32)

    @property
    def num_spheres(self) -> int:
        return len(self.radii)

    def centres(self, q: jax.Array) -> jax.Array:
        """Sphere centres [S, 3] at joints q [7] (rad)."""
        return self._checker.sphere_centres(q)

    def hand_pose(self, q: jax.Array) -> tuple[jax.Array, jax.Array]:
        """World (position [3], rotation [3, 3]) of the `hand` body at q."""
        ps, rs, _, _ = self.kin.frames(q)
        return ps[-1], rs[-1]

    def sdf(self, q: jax.Array, points: jax.Array, box: tuple | None = None) -> jax.Array:
        """SDF [P] of `points` [P, 3] to the robot at q [7]. `box` = (pos [3], quat wxyz [4],
        half extents [3], active bool) of an in-hand cuboid in the hand frame."""
        c = self.centres(q)
        d2 = jnp.sum(jnp.square(points[:, None, :] - c[None]), -1)
        d = jnp.min(jnp.sqrt(d2 + 1e-12) - jnp.asarray(self.radii)[None], axis=1)
        if box is None:
            return d
        pos, quat, half, active = box
        hp, hr = self.hand_pose(q)
        br = hr @ quat_to_mat(quat)
        db = box_sdf(points, hp + hr @ pos, br, half)
        return jnp.where(active, jnp.minimum(d, db), d)

    def count_inside(
        self, q: jax.Array, points: jax.Array, eps: float, box: tuple | None = None
    ) -> jax.Array:
        """Number of `points` with SDF < eps (int32 scalar)."""
        return jnp.sum(self.sdf(q, points, box) < eps).astype(jnp.int32)


class SpherePointSampler:
    """`sampler(q [7], key, in_hand_points [M, 3] | None) -> [num_points, 3]` (world frame).

    Like the thesis' deployment sampler (points pre-sampled on the robot once, moved by FK
    at q): a host-side bank of `bank_size` points uniform by area on the outer surface of
    each body's sphere union (points inside another sphere of the same body dropped), in
    body frames. A call draws `num_points` bank entries at random and moves them by FK; the
    last M are replaced by the in-hand points (hand frame) where given (same call signature
    as `genjax.planning.pointcloud.RobotPointSampler`).
    """

    def __init__(self, num_points: int = 2048, bank_size: int = 16384, seed: int = 0):
        self.num_points = int(num_points)
        self.sdf = RobotSDF()
        ch = self.sdf._checker
        body, local = np.asarray(ch.sphere_body), np.asarray(ch.sphere_local, np.float64)
        rng = np.random.default_rng(seed)
        area = local[:, 3] ** 2
        sid = rng.choice(len(local), size=4 * bank_size, p=area / area.sum())
        u = rng.normal(size=(len(sid), 3))
        pts = local[sid, :3] + u / np.linalg.norm(u, axis=1, keepdims=True) * local[sid, 3:]
        same = body[sid][:, None] == body[None, :]
        d = np.linalg.norm(pts[:, None] - local[None, :, :3], axis=-1) - local[None, :, 3]
        d[np.arange(len(sid)), sid] = np.inf  # a point is on its own sphere
        outer = ~np.any(same & (d < -1e-4), axis=1)
        keep = np.flatnonzero(outer)[:bank_size]
        self._body = jnp.asarray(body[sid[keep]], jnp.int32)  # index into [link0, link1..hand]
        self._local = jnp.asarray(pts[keep], jnp.float32)

    @classmethod
    def from_panda(cls, num_points: int = 2048) -> SpherePointSampler:
        return cls(num_points)

    def __call__(
        self,
        q: jax.Array,
        key: jax.Array,
        in_hand_points: jax.Array | None = None,
        has_in_hand: bool | jax.Array = True,
    ) -> jax.Array:
        """Points [num_points, 3] at q [7]; in-hand points [M, 3] (hand frame) fill the last
        M slots where `has_in_hand` (may be traced), like `RobotPointSampler`."""
        n = self.num_points
        kin = self.sdf.kin
        idx = jax.random.randint(key, (n,), 0, self._local.shape[0])
        ps, rs, _, _ = kin.frames(q)
        base_p = jnp.asarray(kin.base_pos, jnp.float32)[None]
        base_r = quat_to_mat(jnp.asarray(kin.base_quat, jnp.float32))[None]
        ps, rs = jnp.concatenate([base_p, ps]), jnp.concatenate([base_r, rs])
        b = self._body[idx]
        pts = ps[b] + jnp.einsum("nij,nj->ni", rs[b], self._local[idx])
        if in_hand_points is None:
            return pts
        m = in_hand_points.shape[0]
        held = in_hand_points @ rs[-1].T + ps[-1]
        tail = jnp.where(jnp.asarray(has_in_hand), held, pts[n - m :])
        return jnp.concatenate([pts[: n - m], tail], axis=0)


__all__ = ["RobotSDF", "SpherePointSampler"]
