"""Object rest poses for the ManipGen place skill (host side: trimesh + CPU MuJoCo).

The thesis augments each object's dataset rest poses with 8 rotations about z and keeps
those where the object stays at rest in simulation. Offline there is no dataset, so the
candidates are the quasi-static stable poses of the collision geometry's convex hull
(hull facets whose centre-of-mass projection falls inside them: a rigid body on a plane
rests on its hull; trimesh's `compute_stable_poses` needs networkx, so `stable_faces`), each
turned by `num_yaw` yaw angles; `check_rest_poses` drops a copy of the object in each
pose 1 mm above a plane in CPU MuJoCo (same collision hulls as the MJX batch) and keeps
those that moved less than `pos_tol` / `rot_tol` after `seconds`. Poses are object
orientations (wxyz, object frame -> world) plus the height of the object frame origin
(its centre of mass) above the table.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import mujoco
import numpy as np

from envs_mjx.assets._geometry import mat_to_quat, quat_to_mat

__all__ = [
    "RestPoses",
    "candidate_rest_poses",
    "check_rest_poses",
    "object_rest_poses",
    "object_rest_poses_and_faces",
    "object_stable_faces",
    "stable_faces",
]


@dataclasses.dataclass(frozen=True)
class RestPoses:
    """quat float64 [R, 4] wxyz; height float64 [R] m; stable_id int [R] (which stable
    face before the yaw turn); yaw float64 [R] rad."""

    quat: np.ndarray
    height: np.ndarray
    stable_id: np.ndarray
    yaw: np.ndarray

    def __len__(self) -> int:
        return len(self.quat)

    def take(self, idx) -> RestPoses:
        return RestPoses(self.quat[idx], self.height[idx], self.stable_id[idx], self.yaw[idx])


def _yaw_mat(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def stable_faces(points: np.ndarray, margin: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Stable resting directions of the convex hull of `points` [N, 3] (origin = COM).

    A hull facet (coplanar hull triangles merged) is a stable rest when the COM's projection
    onto its plane lies inside the facet by more than `margin` m. Returns (outward unit
    normals [S, 3], COM heights [S] m), lowest COM first (the quasi-static favourite).
    """
    from scipy.spatial import ConvexHull, Delaunay

    pts = np.asarray(points, float)
    hull = ConvexHull(pts)
    normals = hull.equations[:, :3]
    key = np.round(normals, 4)
    _, first = np.unique(key, axis=0, return_index=True)
    out_n, out_h = [], []
    for i in np.sort(first):
        n = normals[i] / np.linalg.norm(normals[i])
        h = float(np.max(pts @ n))
        face = pts[np.abs(pts @ n - h) < 1e-6 + 1e-4 * h]
        # 2D coordinates in the facet plane; COM projects to the origin of that plane.
        u = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        xy = np.stack([face @ u, face @ v], -1)
        if len(xy) < 3:
            continue
        try:
            h2 = ConvexHull(xy)
        except Exception:  # noqa: BLE001  (degenerate sliver facet)
            continue
        # Inside by `margin`: every edge's signed distance of the origin is <= -margin.
        if (
            np.all(h2.equations[:, 2] <= -margin)
            and Delaunay(xy[h2.vertices]).find_simplex([0.0, 0.0]) >= 0
        ):
            out_n.append(n)
            out_h.append(h)
    order = np.argsort(out_h, kind="stable")
    return np.array(out_n).reshape(-1, 3)[order], np.array(out_h)[order]


def diverse_faces(normals: np.ndarray, k: int) -> np.ndarray:
    """Indices of up to `k` of the stable faces `normals` [S, 3] (lowest COM first): the
    lowest face, then repeatedly the face whose normal is farthest in angle from those
    taken (ties: the lower COM). A faceted round object has many equally low faces (a lying
    cylinder's side facets): the lowest k were neighbouring facets covering a small arc of
    its roll, so a cylinder that rolled about its axis in the hand matched no rest pose and
    its standing rests were dropped; the most different faces spread over the roll circle
    and keep the ends."""
    normals = np.asarray(normals, float).reshape(-1, 3)
    if len(normals) <= k:
        return np.arange(len(normals))
    taken = [0]
    gap = np.arccos(np.clip(normals @ normals[0], -1.0, 1.0))
    while len(taken) < k:
        i = int(np.argmax(np.round(gap, 6)))  # argmax: first (lowest COM) of the ties
        taken.append(i)
        gap = np.minimum(gap, np.arccos(np.clip(normals @ normals[i], -1.0, 1.0)))
    return np.array(taken)


def _face_poses(pts: np.ndarray, normals: np.ndarray, num_yaw: int) -> RestPoses:
    """The object orientations putting each face of `normals` [S, 3] on the table, each
    turned by `num_yaw` yaw angles (k * 2 pi / num_yaw)."""
    from envs_mjx.assets._geometry import rotation_between

    quats, heights, sid, yaws = [], [], [], []
    for j, n in enumerate(normals):
        r0 = rotation_between(n, np.array([0.0, 0.0, -1.0]))
        for k in range(num_yaw):
            a = 2 * np.pi * k / num_yaw
            r = _yaw_mat(a) @ r0
            quats.append(mat_to_quat(r))
            heights.append(-float(np.min((pts @ r.T)[:, 2])))
            sid.append(j)
            yaws.append(a)
    return RestPoses(
        np.array(quats).reshape(-1, 4), np.array(heights), np.array(sid, int), np.array(yaws)
    )


def candidate_rest_poses(
    hulls: Sequence[np.ndarray], max_stable: int = 4, num_yaw: int = 8
) -> RestPoses:
    """Up to `max_stable` stable faces (`stable_faces`, picked by `diverse_faces`) of the
    hull of `hulls` (vertex arrays, object frame, origin = COM) x `num_yaw` yaw turns
    (k * 2 pi / num_yaw): the object orientations putting each face on the table."""
    pts = _hull_points(hulls)
    normals, _ = stable_faces(pts)
    return _face_poses(pts, normals[diverse_faces(normals, max_stable)], num_yaw)


def _drop_model(asset, hulls, timestep: float) -> mujoco.MjModel:
    from envs_mjx.assets import multi

    spec = mujoco.MjSpec()
    spec.option.timestep = timestep
    spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2.0, 2.0, 0.05])
    body = spec.worldbody.add_body(name="obj")
    multi._fill_body(spec, body, asset, hulls, "obj", contype=1, conaffinity=1)
    return spec.compile()


def check_rest_poses(
    asset,
    hulls: Sequence[np.ndarray],
    poses: RestPoses,
    seconds: float = 1.0,
    pos_tol: float = 0.005,
    rot_tol: float = 0.05,
    timestep: float = 0.002,
) -> np.ndarray:
    """bool [R]: the object (mass/inertia of `asset`, collision = `hulls`) released 1 mm above
    a plane in each pose moved less than `pos_tol` m and turned less than `rot_tol` rad
    after `seconds` of CPU MuJoCo simulation."""
    m = _drop_model(asset, hulls, timestep)
    d = mujoco.MjData(m)
    ok = np.zeros(len(poses), bool)
    n = int(round(seconds / timestep))
    for i in range(len(poses)):
        mujoco.mj_resetData(m, d)
        p0 = np.array([0.0, 0.0, poses.height[i] + 0.001])
        d.qpos[:3], d.qpos[3:7] = p0, poses.quat[i]
        mujoco.mj_step(m, d, nstep=n)
        moved = np.linalg.norm(d.qpos[:3] - p0 + [0.0, 0.0, 0.001])
        r_rel = quat_to_mat(d.qpos[3:7]) @ quat_to_mat(poses.quat[i]).T
        ang = np.arccos(np.clip((np.trace(r_rel) - 1) / 2, -1.0, 1.0))
        ok[i] = np.all(np.isfinite(d.qpos)) and moved < pos_tol and ang < rot_tol
    return ok


def _hull_points(hulls: Sequence[np.ndarray]) -> np.ndarray:
    return np.concatenate([np.asarray(h, float) for h in hulls])


def _kept_or_fallback(cand: RestPoses, ok: np.ndarray, pts: np.ndarray) -> RestPoses:
    """The candidates `ok` keeps; none: the asset's own rest pose (identity at the height
    putting the lowest hull point `pts` on the table)."""
    if ok.any():
        return cand.take(ok)
    return RestPoses(
        np.array([[1.0, 0.0, 0.0, 0.0]]),
        np.array([-float(pts[:, 2].min())]),
        np.zeros(1, int),
        np.zeros(1),
    )


def object_rest_poses(
    asset, hulls: Sequence[np.ndarray], max_stable: int = 4, num_yaw: int = 8, **check_kw
) -> RestPoses:
    """Candidate poses kept by `check_rest_poses`; the asset's own rest pose (identity at
    `rest_height`) is the fallback when the check keeps nothing."""
    cand = candidate_rest_poses(hulls, max_stable, num_yaw)
    ok = check_rest_poses(asset, hulls, cand, **check_kw)
    return _kept_or_fallback(cand, ok, _hull_points(hulls))


def object_stable_faces(
    asset,
    hulls: Sequence[np.ndarray],
    roll_step: float = 0.2,
    roll_max_angle: float = np.radians(40.0),
    roll_height_tol: float = 1e-3,
    **check_kw,
) -> tuple[np.ndarray, np.ndarray]:
    """The down axes (object frame) on which the object lies at rest, for place's success
    test: (down axes [S, 3], COM heights [S] m).

    Every stable face of the hull of `hulls` that holds the object at rest
    (`check_rest_poses`, one yaw each: the yaw moves neither the down axis nor the height),
    its outward normal being the down axis, not only the reward's `diverse_faces`: a faceted
    capsule has 12 equally low side facets 30 deg apart, the 6 diverse ones cover half its
    roll, and a capsule set down rolls onto any of the 12. Plus, between two kept faces of
    equal COM height (within `roll_height_tol`) that are neighbours at most `roll_max_angle`
    apart (the facets of one curved side: a lying cylinder's or capsule's roll, a sphere's;
    never a box's 90 deg faces), points on the arc joining their normals at most `roll_step`
    rad apart, with the hull's support height there: the real round side rests at any roll,
    where the faceted hull's edges between facets do not, and a capsule set down gently
    stays within a few degrees of an edge (the scripted place expert's failures lay
    12.6-14.9 deg from a facet, 15 deg being the edge). A 12-facet capsule gets 36 axes, a
    16-sided cylinder 34, a box 6, the 72-facet sphere 672 (multi-object tables pad to the
    largest: 16 B per axis and object). The asset's own rest pose (identity) is the
    fallback."""
    pts, _, poses, ok = _checked_faces(asset, hulls, **check_kw)
    return _down_axes(pts, poses, ok, roll_step, roll_max_angle, roll_height_tol)


def _checked_faces(asset, hulls: Sequence[np.ndarray], **check_kw):
    """(hull points [N, 3], stable face normals [S, 3] (`stable_faces`), each face's pose on
    the table at yaw 0 (`_face_poses`), bool [S]: those `check_rest_poses` keeps)."""
    pts = _hull_points(hulls)
    normals, _ = stable_faces(pts)
    poses = _face_poses(pts, normals, 1)
    ok = check_rest_poses(asset, hulls, poses, **check_kw) if len(poses) else np.zeros(0, bool)
    return pts, normals, poses, ok


def _down_axes(
    pts: np.ndarray,
    poses: RestPoses,
    ok: np.ndarray,
    roll_step: float,
    roll_max_angle: float,
    roll_height_tol: float,
) -> tuple[np.ndarray, np.ndarray]:
    """`object_stable_faces` from the checked face poses (`_checked_faces`)."""
    if not ok.any():
        return np.array([[0.0, 0.0, -1.0]]), np.array([-float(pts[:, 2].min())])
    down = np.einsum("rji,j->ri", np.stack([quat_to_mat(q) for q in poses.quat[ok]]), [0, 0, -1.0])
    height = poses.height[ok]
    arcs = []
    gap = np.arccos(np.clip(down @ down.T, -1.0, 1.0))
    for i in range(len(down)):
        for j in range(i + 1, len(down)):
            ang = float(gap[i, j])
            if abs(height[i] - height[j]) > roll_height_tol or not 0.0 < ang <= roll_max_angle:
                continue
            between = np.abs(gap[i] + gap[j] - ang) < 1e-6
            between[[i, j]] = False
            if between.any():  # not neighbours: a face on their arc splits it
                continue
            m = int(np.ceil(ang / roll_step))
            for k in range(1, m):  # slerp interior points
                t = k / m
                d = (np.sin((1 - t) * ang) * down[i] + np.sin(t * ang) * down[j]) / np.sin(ang)
                arcs.append(d / np.linalg.norm(d))
    if arcs:
        arcs = np.array(arcs)
        down = np.concatenate([down, arcs])
        height = np.concatenate([height, np.max(pts @ arcs.T, axis=0)])
    return down, height


def _pose_keys(poses: RestPoses) -> list[bytes]:
    """Each pose's exact bits (quaternion and height): what `check_rest_poses` depends on."""
    return [q.tobytes() + h.tobytes() for q, h in zip(poses.quat, poses.height, strict=True)]


def object_rest_poses_and_faces(
    asset,
    hulls: Sequence[np.ndarray],
    max_stable: int = 4,
    num_yaw: int = 8,
    roll_step: float = 0.2,
    roll_max_angle: float = np.radians(40.0),
    roll_height_tol: float = 1e-3,
    **check_kw,
) -> tuple[RestPoses, tuple[np.ndarray, np.ndarray]]:
    """(`object_rest_poses`, `object_stable_faces`) of one object, the same arguments and
    results, sharing their work: one `stable_faces` and one drop check per distinct pose.
    A reward face's yaw-0 candidate is its success-test face pose (the same quaternion and
    height), so its `check_rest_poses` verdict is reused; the check depends on nothing but
    the pose (each drop starts from `mj_resetData`). Called apart, the two run
    `stable_faces` twice and, at place's defaults (6 faces x 8 yaws, 0.5 s), 6 drops more:
    9.0 s vs 4.5 s of CPU time for 16 objects of 8 families, the same results bit for bit
    (2026-12-23)."""
    pts, normals, faces, face_ok = _checked_faces(asset, hulls, **check_kw)
    cand = _face_poses(pts, normals[diverse_faces(normals, max_stable)], num_yaw)
    seen = dict(zip(_pose_keys(faces), face_ok, strict=True))
    keys = _pose_keys(cand)
    new = np.array([k not in seen for k in keys], bool)
    ok = np.array([seen.get(k, False) for k in keys], bool)
    if new.any():
        ok[new] = check_rest_poses(asset, hulls, cand.take(new), **check_kw)
    poses = _kept_or_fallback(cand, ok, pts)
    return poses, _down_axes(pts, faces, face_ok, roll_step, roll_max_angle, roll_height_tol)
