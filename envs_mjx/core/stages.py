"""Stage termination conditions of the PSL Learning Module (thesis ch.3 app., "Stage
Termination Details"), computed from estimated poses, plus the per-stage timeout. NumPy only:
the CPU PSL pipeline (`genjax.deploy.plan`) calls them, and the MJX PSL tasks
(`envs_mjx.psl_tasks`) trace the same conditions with these thresholds.

grasp: the object's estimated position rose by `lift` since the stage began AND the gripper
  cages it (enough object points inside the closed fingers' box in the hand frame and the
  fingers not closed on nothing); place: the object within a region around the target (or,
  for a container region such as a bin quadrant, inside the region's points' box);
push: moved `distance` forward (xy, along a direction) from the stage's start; open/close:
  door angle (from the handle pose relative to the hinge) or drawer/slide opening against a
  threshold; turn: the knob's principal axis (PCA of its points) away from vertical.
Thresholds default to the environment's success values where the thesis takes them.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

#: Thesis PSL: 25 low-level steps per stage before it times out.
STAGE_TIMEOUT = 25


@dataclasses.dataclass(frozen=True)
class GraspCondition:
    lift: float = 0.03  # m the object must rise above its stage-start height
    min_points: int = 5  # object points inside the finger cage
    min_opening: float = 0.002  # m per finger: below this the fingers closed on nothing
    cage_half: tuple[float, float] = (0.012, 0.03)  # (x, z) half extents of the cage box (m)
    cage_z: float = 0.09  # cage centre along the hand z axis: between the finger pads (m)
    #: m along the hand x axis (the pads' width) on each side of the pads within which an
    #: object spanning the gap counts (`caged`); 0: the pad box only
    span: float = 0.06

    def caged(self, obj_points, hand_pos, hand_rot, finger_opening: float) -> bool:
        """The object is between the fingers: `min_points` of its points [N, 3] (world) in
        the box between the finger pads (hand frame |x| <= cage_half[0], |y| <= opening +
        5 mm, |z - cage_z| <= cage_half[1]), or, for an object wider than the pads (whose
        part between them the pads and palm hide from every camera), `min_points` on EACH
        side of the pads in the same slab (cage_half[0] < |x| <= span): it passes through
        the gap. One side only is an object beside the fingers."""
        if finger_opening < self.min_opening or len(obj_points) == 0:
            return False
        pads, left, right = self.cage_counts(obj_points, hand_pos, hand_rot, finger_opening)
        return pads >= self.min_points or min(left, right) >= self.min_points

    def cage_counts(self, obj_points, hand_pos, hand_rot, finger_opening: float):
        """(pads, left, right): how many object points [N, 3] (world) lie in the fingers'
        slab (hand frame |y| <= opening + 5 mm, |z - cage_z| <= cage_half[1]) between the
        pads (|x| <= cage_half[0]) and beside them on each side (cage_half[0] < |x| <=
        span)."""
        local = (np.asarray(obj_points) - np.asarray(hand_pos)) @ np.asarray(hand_rot)
        slab = (np.abs(local[:, 1]) <= finger_opening + 0.005) & (
            np.abs(local[:, 2] - self.cage_z) <= self.cage_half[1]
        )
        x = local[:, 0]
        pads = int((slab & (np.abs(x) <= self.cage_half[0])).sum())
        left = int((slab & (x < -self.cage_half[0]) & (x >= -self.span)).sum())
        right = int((slab & (x > self.cage_half[0]) & (x <= self.span)).sum())
        return pads, left, right

    def __call__(self, start_pos, obj_pos, obj_points, hand_pos, hand_rot, opening) -> bool:
        lifted = float(obj_pos[2] - start_pos[2]) >= self.lift
        return lifted and self.caged(obj_points, hand_pos, hand_rot, opening)


@dataclasses.dataclass(frozen=True)
class PlaceCondition:
    xy_radius: float = 0.05  # m from the target's centre in the plane
    z_above: tuple[float, float] = (-0.01, 0.06)  # object height above the target top (m)

    def __call__(self, obj_pos, target_pos, target_top: float | None = None) -> bool:
        top = float(target_pos[2] if target_top is None else target_top)
        dxy = float(np.linalg.norm(np.asarray(obj_pos[:2]) - np.asarray(target_pos[:2])))
        dz = float(obj_pos[2]) - top
        return dxy <= self.xy_radius and self.z_above[0] <= dz <= self.z_above[1]


@dataclasses.dataclass(frozen=True)
class InRegionCondition:
    """Place into a container region (a bin quadrant): the object's estimated position inside
    the xy bounding box of the region's points (shrunk by `inset`) and between the region's
    lowest point - `below` and its highest point + `above` (m)."""

    inset: float = 0.01
    below: float = 0.01
    above: float = 0.02

    def __call__(self, obj_pos, region_points) -> bool:
        pts = np.asarray(region_points, float)
        if len(pts) == 0:
            return False
        lo, hi = pts.min(0), pts.max(0)
        p = np.asarray(obj_pos, float)
        in_xy = bool(np.all(p[:2] >= lo[:2] + self.inset) and np.all(p[:2] <= hi[:2] - self.inset))
        return in_xy and lo[2] - self.below <= p[2] <= hi[2] + self.above


@dataclasses.dataclass(frozen=True)
class PushCondition:
    distance: float = 0.05  # m forward
    direction: tuple[float, float] = (1.0, 0.0)  # xy "forward" (unit)

    def __call__(self, start_pos, obj_pos) -> bool:
        d = np.asarray(obj_pos[:2], float) - np.asarray(start_pos[:2], float)
        return float(d @ np.asarray(self.direction)) >= self.distance


def door_angle(handle_pos, hinge_pos, hinge_axis, closed_handle_pos) -> float:
    """Door opening angle (rad, >= 0) from the handle's estimated position relative to the
    hinge: the angle, about the hinge axis, between the closed and current handle radii."""
    a = np.asarray(hinge_axis, float)
    a = a / np.linalg.norm(a)

    def radial(p):
        r = np.asarray(p, float) - np.asarray(hinge_pos, float)
        return r - (r @ a) * a

    r0, r1 = radial(closed_handle_pos), radial(handle_pos)
    cos = float(r0 @ r1 / (np.linalg.norm(r0) * np.linalg.norm(r1) + 1e-12))
    return math.acos(max(-1.0, min(1.0, cos)))


@dataclasses.dataclass(frozen=True)
class OpenCondition:
    """Opened when the angle (door, rad) or opening (drawer/slide, m) reaches `threshold`;
    with `close=True` closed when it falls to `threshold` or below (the inverse test)."""

    threshold: float = math.radians(30)
    close: bool = False

    def __call__(self, value: float) -> bool:
        return value <= self.threshold if self.close else value >= self.threshold


def principal_axis_angle(points, up=(0.0, 0.0, 1.0), normal=None) -> float:
    """Angle (rad, in [0, pi/2]) between the principal axis of `points` [N, 3] (largest PCA
    component; projected onto the plane orthogonal to `normal` when given, e.g. the knob's
    rotation axis) and `up`; a line has no sign, so the angle is folded."""
    p = np.asarray(points, float)
    p = p - p.mean(0)
    if normal is not None:
        n = np.asarray(normal, float) / np.linalg.norm(normal)
        p = p - np.outer(p @ n, n)
    axis = np.linalg.svd(p, full_matrices=False)[2][0]
    up = np.asarray(up, float) / np.linalg.norm(up)
    return math.acos(min(1.0, abs(float(axis @ up))))


@dataclasses.dataclass(frozen=True)
class TurnCondition:
    threshold: float = math.radians(45)  # knob axis angle from vertical (rad)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    normal: tuple[float, float, float] | None = None

    def __call__(self, knob_points) -> bool:
        return principal_axis_angle(knob_points, self.up, self.normal) >= self.threshold


@dataclasses.dataclass
class StageClock:
    """Per-stage step counter: `tick()` returns True once `timeout` steps have run."""

    timeout: int = STAGE_TIMEOUT
    steps: int = 0

    def tick(self) -> bool:
        self.steps += 1
        return self.steps >= self.timeout
