"""Oriented boxes and their separating-axis test: the geometry every scene asset is made of.

Host side, numpy float64. A box is a centre [3] (m), an orientation quaternion [4] (w, x, y,
z) and half-extents [3] (m), all in the robot base frame (Panda link0 at the origin).
`penetration` is the 15-axis separating-axis test for two boxes; it also returns the axis of
least overlap, which the scene placement uses as the collision normal.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from envs_mjx.assets._geometry import mat_to_quat, quat_to_mat

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def yaw_quat(yaw: float) -> np.ndarray:
    """Rotation by `yaw` rad about +z as [w, x, y, z]."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def axis_quat(axis, angle: float) -> np.ndarray:
    """Rotation by `angle` rad about unit `axis` [3] as [w, x, y, z]."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * a])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of [w, x, y, z] quaternions (apply b first)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


@dataclasses.dataclass(frozen=True, eq=False)
class OrientedBox:
    """A box: `position` float64 [3] m, `quaternion` float64 [4] wxyz, `half_extents` [3] m."""

    position: np.ndarray
    quaternion: np.ndarray
    half_extents: np.ndarray

    @staticmethod
    def make(position, half_extents, quaternion=IDENTITY) -> OrientedBox:
        q = np.asarray(quaternion, float)
        return OrientedBox(np.asarray(position, float).copy(), q / np.linalg.norm(q),
                           np.asarray(half_extents, float).copy())

    @property
    def rotation(self) -> np.ndarray:
        """float64 [3, 3]: columns are the box axes in the base frame."""
        return quat_to_mat(self.quaternion)

    def transformed(self, rot: np.ndarray, trans: np.ndarray) -> OrientedBox:
        """The box after x -> rot @ x + trans (rot [3, 3] proper rotation)."""
        q = mat_to_quat(rot @ self.rotation)
        return OrientedBox(rot @ self.position + trans, q, self.half_extents.copy())

    def shifted(self, delta) -> OrientedBox:
        return OrientedBox(self.position + np.asarray(delta, float), self.quaternion.copy(),
                           self.half_extents.copy())

    def shrunk(self, margin: float) -> OrientedBox:
        return OrientedBox(self.position.copy(), self.quaternion.copy(),
                           np.maximum(self.half_extents - margin, 1e-6))

    def corners(self) -> np.ndarray:
        """float64 [8, 3] corners in the base frame."""
        s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        return (s * self.half_extents) @ self.rotation.T + self.position

    def contains(self, p: np.ndarray, tol: float = 1e-9) -> bool:
        """Whether point `p` [3] lies inside the box (within `tol` m)."""
        local = self.rotation.T @ (np.asarray(p, float) - self.position)
        return bool(np.all(np.abs(local) <= self.half_extents + tol))

    def to_dict(self) -> dict:
        """The problem-JSON obstacle entry for this box."""
        return {"type": "box", "position": [float(v) for v in self.position],
                "quaternion_wxyz": [float(v) for v in self.quaternion],
                "half_extents": [float(v) for v in self.half_extents]}


def penetration(a: OrientedBox, b: OrientedBox) -> tuple[float, np.ndarray]:
    """Separating-axis test of two boxes.

    Returns (depth m, unit normal [3]). depth > 0 means the boxes overlap (open sets: touching
    faces do not count) and `normal` is the axis of least overlap, pointing from `a` to `b`
    (moving `b` by depth * normal separates them). depth <= 0 means separated.
    """
    ra, rb = a.rotation, b.rotation
    d = b.position - a.position
    axes = [ra[:, i] for i in range(3)] + [rb[:, i] for i in range(3)]
    for i in range(3):
        for j in range(3):
            c = np.cross(ra[:, i], rb[:, j])
            n = np.linalg.norm(c)
            if n > 1e-9:
                axes.append(c / n)
    best, best_axis = np.inf, axes[0]
    for ax in axes:
        pa = float(np.abs(ra.T @ ax) @ a.half_extents)
        pb = float(np.abs(rb.T @ ax) @ b.half_extents)
        dist = float(d @ ax)
        overlap = pa + pb - abs(dist)
        if overlap <= 0:
            return overlap, ax
        if overlap < best:
            best, best_axis = overlap, (ax if dist >= 0 else -ax)
    return best, best_axis


def boxes_overlap(a: OrientedBox, b: OrientedBox) -> bool:
    """True when the two boxes' interiors intersect (separating-axis test)."""
    return penetration(a, b)[0] > 0


def penetration_many(pos: np.ndarray, rot: np.ndarray, half: np.ndarray, b: OrientedBox,
                     horizontal: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """`penetration` of K boxes (pos [K,3], rot [K,3,3], half [K,3]) against `b`, vectorised.

    Returns (depth [K], normal [K,3] pointing from each box to `b`). With `horizontal`, the
    returned normal is the least-overlap axis among the xy projections of the 15 axes (the
    boxes still overlap iff depth > 0): the placement moves assets in the floor plane only.
    """
    rb = b.rotation
    k = len(pos)
    ra_ax = np.transpose(rot, (0, 2, 1))  # [K, 3 axes, 3]
    rb_ax = np.broadcast_to(rb.T, (k, 3, 3))
    cross = np.cross(ra_ax[:, :, None, :], rb_ax[:, None, :, :]).reshape(k, 9, 3)
    axes = np.concatenate([ra_ax, rb_ax, cross], axis=1)  # [K, 15, 3]
    norm = np.linalg.norm(axes, axis=-1, keepdims=True)
    valid = norm[..., 0] > 1e-9
    axes = axes / np.maximum(norm, 1e-12)
    d = b.position - pos  # [K, 3]

    def overlap(ax):
        pa = np.sum(np.abs(np.einsum("kij,kaj->kai", rot.transpose(0, 2, 1), ax)) * half[:, None], -1)
        pb = np.sum(np.abs(ax @ rb) * b.half_extents, -1)
        dist = np.einsum("kaj,kj->ka", ax, d)
        return pa + pb - np.abs(dist), dist

    ov, dist = overlap(axes)
    ov = np.where(valid, ov, np.inf)
    depth = ov.min(axis=1)
    if horizontal:
        hz = axes.copy()
        hz[..., 2] = 0.0
        hn = np.linalg.norm(hz, axis=-1, keepdims=True)
        hvalid = valid & (hn[..., 0] > 0.1)
        hz = hz / np.maximum(hn, 1e-12)
        ov_h, dist_h = overlap(hz)
        ov_h = np.where(hvalid, ov_h, np.inf)
        axes, ov, dist = hz, ov_h, dist_h
    idx = np.argmin(ov, axis=1)
    sel = axes[np.arange(k), idx]
    sgn = np.where(dist[np.arange(k), idx] >= 0, 1.0, -1.0)
    if horizontal:
        return np.where(depth > 0, ov[np.arange(k), idx], depth), sel * sgn[:, None]
    return depth, sel * sgn[:, None]
