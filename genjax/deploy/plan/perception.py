"""Sequencing-module perception (thesis ch.3 app.): calibrated global cameras, depth -> point
cloud, workspace crop, 5 mm voxel down-sampling, statistical outlier removal and
segmentation-based object selection.

Conventions. Intrinsics `K` are OpenCV's (pixel centres at integer (u, v), +z forward, +y
down); a MuJoCo camera looks along its -z with +y up, so its OpenCV frame is the MuJoCo
camera frame turned by diag(1, -1, -1). Extrinsics are camera-to-world 4x4 matrices. Depth is
metric z-depth (distance along the optical axis), +inf where nothing was hit.

Frames come from `RayCamera`, which casts one ray per pixel with MuJoCo's C ray caster
(`mj_multiRay`, no GL needed) and reports the hit body per pixel: the simulator's
segmentation, which `SimSegmenter` turns into per-label masks. SAM (the thesis model) or any
other model plugs in behind the same `Segmenter.segment(frame, label)` interface.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Protocol

import mujoco
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

#: MuJoCo camera frame -> OpenCV camera frame (flip y and z).
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """OpenCV intrinsics [3, 3] of a MuJoCo camera: square pixels, focal length
    f = (height / 2) / tan(fovy / 2) pixels, principal point at the image centre."""
    f = 0.5 * height / math.tan(math.radians(fovy_deg) / 2)
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def extrinsics_from_pose(cam_pos, cam_mat) -> np.ndarray:
    """Camera-to-world [4, 4] (OpenCV camera frame) from MuJoCo's `cam_xpos` [3] and
    `cam_xmat` [9] or [3, 3]."""
    t = np.eye(4)
    t[:3, :3] = np.asarray(cam_mat, np.float64).reshape(3, 3) @ _MJ_TO_CV
    t[:3, 3] = np.asarray(cam_pos, np.float64)
    return t


def pixel_rays(k: np.ndarray, width: int, height: int) -> np.ndarray:
    """Camera-frame ray per pixel [H*W, 3] with z = 1 (row-major, row 0 at the top)."""
    v, u = np.mgrid[0:height, 0:width]
    x = (u.reshape(-1) - k[0, 2]) / k[0, 0]
    y = (v.reshape(-1) - k[1, 2]) / k[1, 1]
    return np.stack([x, y, np.ones_like(x)], 1)


def depth_to_points(depth: np.ndarray, k: np.ndarray, cam_to_world: np.ndarray, mask=None):
    """World points [N, 3] of the finite pixels of a z-depth image [H, W] (metres), optionally
    only where `mask` [H, W] is true. Returns (points [N, 3], flat pixel indices [N])."""
    h, w = depth.shape
    z = depth.reshape(-1)
    keep = np.isfinite(z) & (z > 0)
    if mask is not None:
        keep &= np.asarray(mask, bool).reshape(-1)
    idx = np.nonzero(keep)[0]
    pc = pixel_rays(k, w, h)[idx] * z[idx, None]
    return pc @ cam_to_world[:3, :3].T + cam_to_world[:3, 3], idx


def crop(points: np.ndarray, low, high) -> np.ndarray:
    """Boolean [N]: points inside the axis-aligned workspace box [low, high] (metres)."""
    return np.all((points >= np.asarray(low)) & (points <= np.asarray(high)), axis=1)


def voxel_downsample(points: np.ndarray, voxel: float = 0.005) -> np.ndarray:
    """Open3D's `voxel_down_sample`: one point per occupied voxel, the mean of its points.
    Voxels are aligned to min(points) - voxel / 2. Returns [M, 3], voxels in sorted order."""
    if len(points) == 0:
        return points.reshape(0, 3)
    origin = points.min(0) - voxel / 2
    cell = np.floor((points - origin) / voxel).astype(np.int64)
    _, inv, counts = np.unique(cell, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    out = np.zeros((len(counts), 3))
    np.add.at(out, inv, points)
    return out / counts[:, None]


def statistical_outlier_mask(
    points: np.ndarray, nb_neighbors: int = 20, std_ratio: float = 2.0
) -> np.ndarray:
    """Open3D's `remove_statistical_outlier` as a keep-mask [N]: each point's mean distance to
    its `nb_neighbors` nearest points (itself included, as Open3D's KNN returns it) is kept
    when below mean + std_ratio * std (sample std) of those means over the cloud."""
    n = len(points)
    if n < 2:
        return np.ones(n, bool)
    k = min(nb_neighbors, n)
    d, _ = cKDTree(points).query(points, k=k)
    avg = d.reshape(n, -1).mean(1)
    thr = avg.mean() + std_ratio * avg.std(ddof=1)
    return avg < thr


@dataclasses.dataclass(frozen=True)
class CloudConfig:
    """Thesis point-cloud cleaning: crop, 5 mm voxels, outlier removal with 20 neighbours."""

    workspace_low: tuple[float, float, float] = (0.1, -0.6, -0.02)
    workspace_high: tuple[float, float, float] = (1.0, 0.6, 0.8)
    voxel: float = 0.005
    nb_neighbors: int = 20
    std_ratio: float = 2.0


def clean_cloud(points: np.ndarray, cfg: CloudConfig = CloudConfig()) -> np.ndarray:
    """crop -> voxel down-sample -> statistical outlier removal; [N, 3] -> [M, 3]."""
    p = points[crop(points, cfg.workspace_low, cfg.workspace_high)]
    p = voxel_downsample(p, cfg.voxel)
    return p[statistical_outlier_mask(p, cfg.nb_neighbors, cfg.std_ratio)]


@dataclasses.dataclass(frozen=True)
class Frame:
    """One calibrated RGB-D(-segmentation) view. depth float [H, W] metres (+inf: no hit);
    body_ids int [H, W] the simulator's per-pixel body (-1: none), None for a real camera;
    rgb uint8 [H, W, 3] or None; k [3, 3]; cam_to_world [4, 4]."""

    depth: np.ndarray
    k: np.ndarray
    cam_to_world: np.ndarray
    body_ids: np.ndarray | None = None
    rgb: np.ndarray | None = None

    def points(self, mask=None) -> np.ndarray:
        return depth_to_points(self.depth, self.k, self.cam_to_world, mask)[0]


class RayCamera:
    """A named MuJoCo camera rendered by ray casting: depth + per-pixel body id."""

    def __init__(self, m: mujoco.MjModel, camera: str, width: int = 128, height: int = 96):
        self.model, self.width, self.height = m, width, height
        self.cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if self.cam_id < 0:
            raise ValueError(f"camera: no camera named {camera!r}")
        self.k = intrinsics_from_fovy(float(m.cam_fovy[self.cam_id]), width, height)
        self._rays = pixel_rays(self.k, width, height)
        self._geomid = np.zeros(len(self._rays), np.int32)
        self._dist = np.zeros(len(self._rays), np.float64)

    def render(self, d: mujoco.MjData) -> Frame:
        """A frame of `d` (after mj_forward/mj_kinematics)."""
        t = extrinsics_from_pose(d.cam_xpos[self.cam_id], d.cam_xmat[self.cam_id])
        vec = (self._rays @ t[:3, :3].T).reshape(-1)
        mujoco.mj_multiRay(
            self.model, d, t[:3, 3].copy(), vec, None, 1, -1, self._geomid, self._dist,
            None, len(self._rays), 1e6,
        )  # fmt: skip
        hit = self._geomid >= 0
        depth = np.where(hit, self._dist, np.inf).reshape(self.height, self.width)
        body = np.where(hit, self.model.geom_bodyid[np.maximum(self._geomid, 0)], -1)
        return Frame(depth, self.k, t, body.reshape(self.height, self.width).astype(np.int32))


class Segmenter(Protocol):
    """Text-prompted segmentation (SAM in the thesis): a boolean mask [H, W] of `label`."""

    def segment(self, frame: Frame, label: str) -> np.ndarray: ...


def largest_component(mask: np.ndarray) -> np.ndarray:
    """Thesis mask cleaning: fill holes, keep the largest 4-connected component."""
    mask = ndimage.binary_fill_holes(np.asarray(mask, bool))
    lab, n = ndimage.label(mask)
    if n <= 1:
        return mask
    sizes = ndimage.sum(mask, lab, index=np.arange(1, n + 1))
    return lab == (1 + int(np.argmax(sizes)))


class SimSegmenter:
    """The simulator's segmentation standing in for SAM: `labels` maps a plan label (e.g.
    "red cube") to MuJoCo body names; "robot" is built in (the Panda's bodies)."""

    ROBOT = tuple(f"link{i}" for i in range(8)) + ("hand", "left_finger", "right_finger")

    def __init__(self, m: mujoco.MjModel, labels: dict[str, tuple[str, ...]], clean: bool = True):
        self.clean = clean
        self.ids: dict[str, np.ndarray] = {}
        for label, names in {**labels, "robot": self.ROBOT}.items():
            ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in names]
            self.ids[label] = np.array([i for i in ids if i >= 0], np.int32)

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(k for k in self.ids if k != "robot")

    def segment(self, frame: Frame, label: str) -> np.ndarray:
        if frame.body_ids is None:
            raise ValueError("SimSegmenter needs simulator frames (body_ids)")
        if label not in self.ids:
            raise KeyError(f"label: {label!r} not in the scene ({sorted(self.ids)})")
        mask = np.isin(frame.body_ids, self.ids[label])
        return largest_component(mask) if self.clean and label != "robot" else mask


def object_cloud(frames, segmenter: Segmenter, label: str, cfg: CloudConfig = CloudConfig()):
    """Cleaned world points [M, 3] of `label` fused over all views."""
    pts = [f.points(segmenter.segment(f, label)) for f in frames]
    return clean_cloud(np.concatenate(pts) if pts else np.zeros((0, 3)), cfg)


def scene_cloud(frames, segmenter: Segmenter, exclude=(), cfg: CloudConfig = CloudConfig()):
    """Cleaned world points of everything but the robot and the `exclude` labels."""
    pts = []
    for f in frames:
        drop = segmenter.segment(f, "robot")
        for lab in exclude:
            drop = drop | segmenter.segment(f, lab)
        pts.append(f.points(~drop))
    return clean_cloud(np.concatenate(pts) if pts else np.zeros((0, 3)), cfg)
