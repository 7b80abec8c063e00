"""Antipodal parallel-jaw grasp sampling (ManipGen pre-grasp poses), host side.

Private to `envs_mjx.assets`; re-exported by `objects`. The thesis keeps antipodal samples
whose scripted grasp succeeds; here `sample_antipodal_grasps` does the geometry (friction
cone, width, approach from above, gripper boxes clear of the table and the object) and
`filter_grasps` applies any simulation check the caller supplies.

Grasp frame, following MuJoCo Menagerie's Panda hand: the fingers slide along the hand's y
axis and the hand approaches along its +z. A grasp's `pos` is the centre between the two
contacts (the finger-pad centre); the caller maps it to its hand body with
`hand_pos = pos - offset * rot[:, :, 2]`, offset = the model's hand-origin-to-pad distance
(about 0.10 m for the Panda; read it from the loaded model rather than trusting this note).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import trimesh

from envs_mjx.core.config import field, validate

_CHUNK = 128  # grasp poses per object-penetration test


@dataclasses.dataclass(frozen=True)
class GraspConfig:
    """Antipodal sampling and the 3-box Franka hand used for the geometric checks."""

    max_width: float = field(0.08, low=0.0, high=1.0, doc="gripper max opening, m (Franka 0.08)")
    min_width: float = field(0.002, low=0.0, high=1.0, doc="narrowest accepted grasp, m")
    friction: float = field(0.5, low=0.0, high=5.0, doc="friction coefficient of the cone test")
    num_approach_angles: int = field(
        8, low=1, high=360, doc="approach directions sampled about each grasp axis"
    )
    approach_max_z: float = field(
        -0.25,
        low=-1.0,
        high=1.0,
        doc="keep approaches whose z component (table frame) is below this (pointing down)",
    )
    finger_depth: float = field(0.05, low=0.0, high=0.5, doc="finger length along approach, m")
    finger_thickness: float = field(0.02, low=0.0, high=0.2, doc="finger size along y, m")
    finger_width: float = field(0.02, low=0.0, high=0.2, doc="finger size along x, m")
    tip_offset: float = field(
        0.01, low=0.0, high=0.5, doc="fingertips reach this far past the grasp centre, m"
    )
    palm_size: tuple[float, float, float] = field(
        (0.06, 0.21, 0.06), low=0.0, high=1.0, doc="hand body box sides (x, y, z), m"
    )
    approach_clearance: float = field(
        0.05, low=0.0, high=1.0, doc="boxes are extended this far back along -z (approach sweep), m"
    )
    table_clearance: float = field(0.002, low=0.0, high=0.1, doc="min box height over table, m")
    check_points: int = field(
        2048,
        low=64,
        high=200000,
        doc="object surface samples (plus mesh vertices) for the penetration test",
    )
    max_rounds: int = field(12, low=1, high=1000, doc="sampling rounds before giving up")
    max_retreat: float = field(
        0.006,
        low=0.0,
        high=0.05,
        doc="when full-depth grasps are too few (thin objects lying flat: the fingertips would "
        "dip into the table), a second pass backs the hand off this far along the approach, m "
        "(the pads then hold the object below their centres); 0 = no second pass",
    )


@dataclasses.dataclass(frozen=True, eq=False)
class Grasps:
    """Parallel-jaw grasps in the object frame (identity orientation = resting on the table).

    pos: float32 [N, 3], centre between the two finger contacts, m.
    rot: float32 [N, 3, 3], columns are the hand axes: x, y (closing), z (approach).
    width: float32 [N], distance between the two contacts, m.
    """

    pos: np.ndarray
    rot: np.ndarray
    width: np.ndarray

    def __len__(self) -> int:
        return len(self.pos)

    def take(self, idx) -> Grasps:
        """Subset by index array or boolean mask."""
        return Grasps(self.pos[idx], self.rot[idx], self.width[idx])

    @staticmethod
    def empty() -> Grasps:
        return Grasps(
            np.zeros((0, 3), np.float32),
            np.zeros((0, 3, 3), np.float32),
            np.zeros((0,), np.float32),
        )


def _hand_boxes(cfg: GraspConfig) -> tuple[np.ndarray, np.ndarray]:
    """Box centres [3, 3] and half-sizes [3, 3] of (left finger, right finger, palm)
    in the grasp frame, fingers fully open, each extended back by the approach sweep."""
    tip, d, sw = cfg.tip_offset, cfg.finger_depth, cfg.approach_clearance
    fy = cfg.max_width / 2 + cfg.finger_thickness / 2
    fz0, fz1 = tip - d - sw, tip
    px, py, pz = cfg.palm_size
    pz0, pz1 = tip - d - pz - sw, tip - d
    centres = np.array(
        [[0, fy, (fz0 + fz1) / 2], [0, -fy, (fz0 + fz1) / 2], [0, 0, (pz0 + pz1) / 2]]
    )
    halves = np.array(
        [[cfg.finger_width / 2, cfg.finger_thickness / 2, (fz1 - fz0) / 2]] * 2
        + [[px / 2, py / 2, (pz1 - pz0) / 2]]
    )
    return centres, halves


def _below_table(pos, rot, table_z, cfg: GraspConfig) -> np.ndarray:
    """bool [N]: some hand-box corner is below the table plane (plus clearance)."""
    centres, halves = _hand_boxes(cfg)
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T  # [8, 3]
    corners = (centres[:, None] + signs[None] * halves[:, None]).reshape(-1, 3)  # [24, 3]
    lowest = (pos[:, None, :] + corners @ rot.transpose(0, 2, 1))[..., 2].min(axis=1)
    return lowest < table_z + cfg.table_clearance


def _hits_object(pos, rot, points, cfg: GraspConfig) -> np.ndarray:
    """bool [N]: some object surface point lies inside a hand box."""
    centres, halves = _hand_boxes(cfg)
    local = (points[None] - pos[:, None]) @ rot  # R^T (p - pos), [N, P, 3]
    bad = np.zeros(len(pos), bool)
    for c, h in zip(centres, halves, strict=True):
        bad |= np.all(np.abs(local - c) < h, axis=-1).any(axis=1)
    return bad


def _first_hits(mesh: trimesh.Trimesh, origins, dirs):
    """For each ray, the nearest hit at distance > 1e-6: (ok [N], point [N, 3], tri [N])."""
    inter = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)
    tri, ray, loc = inter.intersects_id(origins, dirs, multiple_hits=True, return_locations=True)
    n = len(origins)
    ok = np.zeros(n, bool)
    pt = np.zeros((n, 3))
    tid = np.zeros(n, np.int64)
    if len(ray):
        dist = np.einsum("ij,ij->i", loc - origins[ray], dirs[ray])
        keep = dist > 1e-6
        ray, tri, loc, dist = ray[keep], tri[keep], loc[keep], dist[keep]
        order = np.lexsort((dist, ray))
        ray, tri, dist = ray[order], tri[order], dist[order]
        first = np.r_[True, ray[1:] != ray[:-1]] if len(ray) else np.zeros(0, bool)
        ray, tri, dist = ray[first], tri[first], dist[first]
        ok[ray] = True
        # Re-project onto the ray: trimesh's hit locations can drift ~1e-5 m off it.
        pt[ray] = origins[ray] + dist[:, None] * dirs[ray]
        tid[ray] = tri
    return ok, pt, tid


def sample_antipodal_grasps(
    asset, n: int, rng: np.random.Generator, cfg: GraspConfig | None = None
) -> Grasps:
    """Up to `n` collision-free antipodal grasps of `asset` (an ObjectAsset), object frame.

    Per round: surface points p with outward normals n_p; a ray from p along -n_p finds the
    opposite contact q (first exit); keep pairs with n_q inside the friction cone around the
    grasp axis (angle <= atan(mu); n_p is on the axis by construction) and min_width <= |pq|
    < max_width; spin `num_approach_angles` approach directions about the axis, keep those
    pointing down (z < approach_max_z) whose 3-box hand clears the table (z = -rest_height)
    and the object. If the rounds end with fewer than `n`, as many rounds again with the hand
    backed off `max_retreat` along its approach (thin objects lying flat). Deterministic given
    `rng`'s state. Returns fewer than `n` if the rounds run out (e.g. an object too wide for
    the gripper everywhere).
    """
    cfg = validate(cfg or GraspConfig())
    mesh = asset.mesh
    pts_check = np.concatenate(
        [
            trimesh.sample.sample_surface(mesh, cfg.check_points, seed=int(rng.integers(2**31)))[0],
            np.asarray(mesh.vertices),
        ]
    )
    table_z = -float(asset.rest_height)
    cos_cone = np.cos(np.arctan(cfg.friction))
    k = cfg.num_approach_angles
    batch = max(256, 4 * n // k + 64)
    got: list[Grasps] = []
    total = 0
    passes = (0.0, cfg.max_retreat) if cfg.max_retreat > 0 else (0.0,)
    rounds = [r for r in passes for _ in range(cfg.max_rounds)]  # the hand's back-off per round
    for retreat in rounds:
        if total >= n:
            break
        p, face = trimesh.sample.sample_surface(mesh, batch, seed=int(rng.integers(2**31)))
        n_p = mesh.face_normals[face]
        axis = -n_p
        ok, q, tri = _first_hits(mesh, p + 1e-7 * axis, axis)
        width = np.linalg.norm(q - p, axis=1)
        ok &= np.einsum("ij,ij->i", mesh.face_normals[tri], axis) >= cos_cone
        ok &= (width >= cfg.min_width) & (width < cfg.max_width)
        if not ok.any():
            continue
        p, q, y, width = p[ok], q[ok], axis[ok], width[ok]
        # An approach basis perpendicular to each grasp axis y.
        ref = np.where(np.abs(y[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
        u = np.cross(y, ref)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        v = np.cross(y, u)
        theta = 2 * np.pi * (np.arange(k)[None] + rng.uniform(size=(len(y), 1))) / k
        z = np.cos(theta)[..., None] * u[:, None] + np.sin(theta)[..., None] * v[:, None]
        y = np.repeat(y[:, None], k, axis=1).reshape(-1, 3)
        z = z.reshape(-1, 3)
        x = np.cross(y, z)
        rot = np.stack([x, y, z], axis=-1)  # columns
        pos = np.repeat(((p + q) / 2)[:, None], k, axis=1).reshape(-1, 3) - retreat * z
        w = np.repeat(width, k)
        keep = z[:, 2] < cfg.approach_max_z
        keep &= ~_below_table(pos, rot, table_z, cfg)
        order = rng.permutation(np.flatnonzero(keep))
        # The object test is the cost: check shuffled chunks and stop once there are enough.
        for s in range(0, len(order), _CHUNK):
            idx = order[s : s + _CHUNK]
            idx = idx[~_hits_object(pos[idx], rot[idx], pts_check, cfg)]
            if len(idx):
                got.append(
                    Grasps(
                        pos[idx].astype(np.float32),
                        rot[idx].astype(np.float32),
                        w[idx].astype(np.float32),
                    )
                )
                total += len(idx)
            if total >= n:
                break
    if not got:
        return Grasps.empty()
    allg = Grasps(*(np.concatenate([getattr(g, f) for g in got]) for f in ("pos", "rot", "width")))
    allg = allg.take(slice(0, n))
    return allg


def filter_grasps(
    grasps: Grasps,
    verify_fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
    batch_size: int | None = None,
) -> Grasps:
    """The grasps for which `verify_fn(pos [B, 3], rot [B, 3, 3]) -> bool [B]` is true.

    `verify_fn` is any check (e.g. a scripted close + lift in MuJoCo); it is called on
    chunks of `batch_size` grasps (all at once when None) and must return one flag each.
    """
    if len(grasps) == 0:
        return grasps
    step = batch_size or len(grasps)
    flags = []
    for s in range(0, len(grasps), step):
        f = np.asarray(verify_fn(grasps.pos[s : s + step], grasps.rot[s : s + step]))
        if f.shape != (min(step, len(grasps) - s),):
            raise ValueError(
                f"verify_fn: expected bool [{min(step, len(grasps) - s)}], got shape {f.shape}"
            )
        flags.append(f.astype(bool))
    return grasps.take(np.concatenate(flags))


def grasp_keep_mask(indices, n: int) -> np.ndarray:
    """bool [n]: the candidates named by `indices` (an env's `grasp_keep`: the kept set of a
    trained run, so a rebuild on another backend, whose check can keep a few others, sees
    the trained pre-grasps); ConfigError naming `grasp_keep` unless they are distinct
    indices in [0, n)."""
    from envs_mjx.core.config import ConfigError

    idx = np.asarray(indices, np.int64).ravel()
    if idx.size == 0 or idx.min() < 0 or idx.max() >= n or np.unique(idx).size != idx.size:
        raise ConfigError(
            f"grasp_keep: expected distinct candidate indices in [0, {n}), got {idx.size} "
            f"in [{idx.min() if idx.size else '-'}, {idx.max() if idx.size else '-'}] "
            "(recorded for another grasp_candidates or asset?)"
        )
    mask = np.zeros(n, bool)
    mask[idx] = True
    return mask


def kept_grasps(owner: str, subject: str, grasps, keep_indices, check):
    """(grasps, kept candidate indices [K] or None) of a one-object/handle env: the
    candidates named by `keep_indices` (its `grasp_keep`, no check), else those `check`
    (pos [N, 3], rot [N, 3, 3] -> bool [N]) passes, else all of them (None: nothing
    checked); the env's log line either way."""
    if keep_indices:
        keep = grasp_keep_mask(keep_indices, len(grasps))
        print(f"[envs_mjx] {owner}: {int(keep.sum())} of {keep.size} pre-grasps of {subject} "
              "from grasp_keep (no check)", flush=True)  # fmt: skip
    elif check is not None:
        keep = check(np.asarray(grasps.pos), np.asarray(grasps.rot))
        print(grasp_check_line(owner, subject, keep), flush=True)
    else:
        return grasps, None
    return grasps.take(keep), np.flatnonzero(keep)


def grasp_check_line(owner: str, subject: str, ok: np.ndarray, groups: list | None = None) -> str:
    """The log line an env prints after its scripted grasp check: how many of the candidate
    pre-grasps of `subject` passed (`ok`: bool [N]) and, for a multi-object/handle batch
    (`groups`: the kept grasps per object), how many objects were left with none."""
    ok = np.asarray(ok, bool)
    line = (f"[envs_mjx] {owner}: {int(ok.sum())} of {ok.size} pre-grasps of {subject} passed "
            "the scripted grasp check")
    if groups is not None:
        line += f" ({sum(len(g) == 0 for g in groups)} of {len(groups)} kept none)"
    return line
