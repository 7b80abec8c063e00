"""PSL Sequencing Module (thesis ch.3): from a plan step and calibrated global views to a
collision-free reach of the target region.

target = mean of the segmented object's cleaned points + a condition-specific offset (above
the object for grasp, above the region for place, behind it for push, in front of it for
open/close/turn) -> IK (`PandaKinematics.ik`, top-down TCP) -> a joint path by the OMPL
expert (`genjax.planning.plan`) on a point-cloud collision checker: the scene cloud minus
robot (and minus the grasped object) becomes obstacle spheres; a grasped object's convex hull
joins the robot (its hand-frame bounding box, the checker's in-hand primitive, which
contains the hull). With a Neural MP checkpoint the Neural MP policy plans instead.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from genjax.deploy.plan import perception as P
from genjax.planning import CheckerConfig, CollisionChecker, ExpertConfig, Obstacles, plan

#: Offset (m, world) added to the object's mean point per condition.
OFFSETS: dict[str, tuple[float, float, float]] = {
    "grasp": (0.0, 0.0, 0.08),
    "place": (0.0, 0.0, 0.12),
    "push": (-0.08, 0.0, 0.02),
    "open": (-0.08, 0.0, 0.0),
    "close": (-0.08, 0.0, 0.0),
    "turn": (0.0, 0.0, 0.06),
}


@dataclasses.dataclass(frozen=True)
class SequencerConfig:
    cloud: P.CloudConfig = P.CloudConfig()
    collision_voxel: float = 0.025  # m: obstacle spheres from a coarser re-voxelised cloud
    checker: CheckerConfig = CheckerConfig()
    expert: ExpertConfig = ExpertConfig(
        planner="RRTConnect",
        time_limit=10.0,
        stop_at_first_solution=True,
        max_checks=200_000,
        seed=7,
    )
    ik_tolerance: float = 0.02  # m + rad: larger final IK error fails the stage target
    #: m + rad: a goal IK misses by more than `ik_tolerance` but by at most this is planned
    #: to anyway, at IK's nearest pose (a noisy pose estimate just outside the arm's reach or
    #: its joint limits: the local policy, which sees the object, makes up the rest); 0 (or
    #: below `ik_tolerance`): such a goal fails the stage. Exact goals and alternative
    #: rotations are still preferred.
    ik_fallback: float = 0.0
    grasp_clearance: float | None = None  # m above the object's top for the pre-grasp TCP
    #: m: the OMPL reach of a tall object's grasp (one whose pre-grasp `grasp_clearance`
    #: raised) plans to a pre-grasp this far above its target and ends with a straight vertical
    #: descent to it (IK along the line, every pose collision-checked): the path then
    #: arrives over the object from above instead of sweeping in at its top's height. 0:
    #: plan straight to the target; also the fallback when the upper pre-grasp or the
    #: descent is out of reach or in collision, or its plan fails.
    grasp_approach: float = 0.0
    approach_step: float = 0.01  # m between the descent's IK waypoints
    #: m: scene points within the held object's hand-frame box grown by this are dropped (its
    #: own unsegmented / depth-blended silhouette pixels; nothing else can be inside it)
    held_clear: float = 0.0


@dataclasses.dataclass(frozen=True)
class Reach:
    """One sequencing result: estimated object position, TCP target, joint goal, path."""

    label: str
    condition: str
    object_pos: np.ndarray  # [3] mean of the object's points (m)
    target_pos: np.ndarray  # [3] TCP target (m)
    q_goal: np.ndarray  # [7]
    path: np.ndarray | None  # [T, 7] rad, None when planning failed
    status: str
    rot: np.ndarray | None = None  # [3, 3] TCP rotation of the goal (an alternative's if used)


def obstacle_spheres(points: np.ndarray, voxel: float) -> Obstacles:
    """Obstacle spheres covering a cloud: one per occupied `voxel` cell, at the cell's mean
    point, radius = the cell's half diagonal (covers every point of the cell)."""
    pts = P.voxel_downsample(points, voxel)
    r = np.full(len(pts), voxel * np.sqrt(3) / 2)
    return Obstacles.make(spheres=list(zip(pts, r, strict=True)))


def held_hull_box(obj_points: np.ndarray, hand_pos, hand_rot):
    """(pos [3], quat [4], half [3]) in the hand frame of the box bounding the convex hull of
    a grasped object's points (world [N, 3])."""
    local = (np.asarray(obj_points) - np.asarray(hand_pos)) @ np.asarray(hand_rot)
    try:
        local = local[ConvexHull(local).vertices]
    except (QhullError, ValueError):  # flat or tiny clouds: the points themselves
        pass
    lo, hi = local.min(0), local.max(0)
    return (lo + hi) / 2, np.array([1.0, 0, 0, 0]), np.maximum((hi - lo) / 2, 1e-3)


def outside_box(points: np.ndarray, hand_pos, hand_rot, box, margin: float) -> np.ndarray:
    """The points [N, 3] (world) outside a hand-frame box (`held_hull_box`'s (pos, quat
    (identity), half)) grown by `margin` m."""
    local = (np.asarray(points) - np.asarray(hand_pos)) @ np.asarray(hand_rot)
    inside = np.all(np.abs(local - box[0]) <= np.asarray(box[2]) + margin, axis=1)
    return np.asarray(points)[~inside]


def solve_ik(ik, q, pos, rot, seeds, tol: float) -> tuple[np.ndarray, float]:
    """`ik(q0, pos, rot) -> (q [7], err)` from `q`; when err > `tol`, restarts from each of
    `seeds` and keeps, of the solutions within `tol`, the one nearest `q` in joint space
    (else the smallest error's). Shared by `Sequencer.solve` and the robosuite scene."""
    best = ik(q, pos, rot)
    if best[1] <= tol:
        return best
    ok = []
    for seed in seeds:
        qs, err = ik(seed, pos, rot)
        if err <= tol:
            ok.append((qs, err))
        elif err < best[1]:
            best = (qs, err)
    if ok:
        return min(ok, key=lambda r: float(np.linalg.norm(r[0] - np.asarray(q, float))))
    return best


class Sequencer:
    """Perception + IK + motion planning for one plan step at a time."""

    def __init__(self, segmenter: P.Segmenter, cfg: SequencerConfig = SequencerConfig(),
                 kinematics=None, down_rot: np.ndarray | None = None,
                 neural_mp: str | None = None):  # fmt: skip
        from genjax.planning.collision import default_kinematics

        self.cfg, self.segmenter = cfg, segmenter
        self.kin = kinematics or default_kinematics()
        self._ik = jax.jit(functools.partial(self.kin.ik, iters=100))
        self.down_rot = down_rot
        self.offsets = dict(OFFSETS)  # a scene may override per condition
        self._nmp = None
        if neural_mp:
            from genjax.neural_mp import NeuralMPPlanner
            from genjax.neural_mp.export import load_policy

            params, mcfg, kind = load_policy(neural_mp)
            self._nmp = NeuralMPPlanner(params, mcfg, robot_points_kind=kind)

    def estimate(self, frames, label: str) -> tuple[np.ndarray, np.ndarray]:
        """(mean [3], cleaned points [M, 3]) of `label` over the views."""
        pts = P.object_cloud(frames, self.segmenter, label, self.cfg.cloud)
        if len(pts) == 0:
            raise LookupError(f"{label!r} not visible in any view")
        return pts.mean(0), pts

    def ik(self, q0, pos, rot) -> tuple[np.ndarray, float]:
        q, err = self._ik(np.asarray(q0, np.float32), np.asarray(pos, np.float32),
                          np.asarray(rot, np.float32))  # fmt: skip
        return np.asarray(q, np.float64), float(err)

    def solve(self, q, pos, rot, seeds=()) -> tuple[np.ndarray, float]:
        """IK to a TCP pose from joints `q` [7]; when that misses `ik_tolerance` (a local
        minimum against a joint limit, e.g. the wrist wound up by the last stage), it restarts
        from each of `seeds` [K, 7] and keeps, of the solutions within tolerance, the one
        nearest `q` in joint space (else the smallest error's)."""
        return solve_ik(self.ik, q, pos, rot, seeds, self.cfg.ik_tolerance)

    def reach(self, frames, q, label: str, condition: str, held: str | None = None,
              hand_pose=None, target_rot=None, target_noise=None,
              target_shift=None, target_rot_alternatives=(), ik_seeds=()) -> Reach:  # fmt: skip
        """Plans from joints `q` [7] to the region of `label` for `condition`. `held`: label
        of a grasped object (removed from the scene, its hull joins the robot); `hand_pose`:
        (pos [3], rot [3, 3]) of the hand, needed with `held`; `target_noise` [3] (m) is
        added to the estimated position (the thesis pose-noise ablation); `target_shift` [3]
        (m) to the TCP target (a scene's condition-specific correction, e.g. a held
        object's offset from the TCP). `target_rot_alternatives`: further TCP rotations (e.g.
        a grasp's other finger yaws), tried in order when `target_rot`'s goal is out of IK
        reach or in collision; the first valid one is planned to (`Reach.rot`). `ik_seeds`
        [K, 7]: joints IK restarts from when it misses from `q` (`solve`)."""
        obj_pos, obj_pts = self.estimate(frames, label)
        if target_noise is not None:
            obj_pos = obj_pos + np.asarray(target_noise, float)
        target = obj_pos + np.asarray(self.offsets[condition])
        if target_shift is not None:
            target = target + np.asarray(target_shift, float)
        tall = False  # the clearance raised the pre-grasp (`grasp_approach` applies)
        if condition == "grasp" and self.cfg.grasp_clearance is not None:
            # tall objects: the pre-grasp TCP stays `grasp_clearance` above the object's top
            dz = 0.0 if target_noise is None else float(np.asarray(target_noise)[2])
            top = float(obj_pts[:, 2].max()) + dz
            tall = top + self.cfg.grasp_clearance > target[2]
            target[2] = max(target[2], top + self.cfg.grasp_clearance)
        rot = self.down_rot if target_rot is None else target_rot
        q_goal, err = self.solve(q, target, rot, ik_seeds)
        alts = [np.asarray(r, float) for r in target_rot_alternatives]
        accept = max(self.cfg.ik_tolerance, self.cfg.ik_fallback)
        if err > accept and not alts:
            return Reach(label, condition, obj_pos, target, q_goal, None, f"ik error {err:.3f}",
                         rot)  # fmt: skip
        exclude = (held,) if held else ()
        scene = P.scene_cloud(frames, self.segmenter, exclude, self.cfg.cloud)
        held_kw = {}
        if held:
            _, held_pts = self.estimate(frames, held)
            held_kw["held_box"] = box = held_hull_box(held_pts, *hand_pose)
            if self.cfg.held_clear > 0:
                scene = outside_box(scene, *hand_pose, box, self.cfg.held_clear)
        checker = None
        if self._nmp is None or alts:
            checker = CollisionChecker(
                obstacle_spheres(scene, self.cfg.collision_voxel), self.cfg.checker, self.kin,
                **held_kw,
            )  # fmt: skip
        if alts and not (err <= self.cfg.ik_tolerance and checker.check(q_goal[None])[0]):
            first = (q_goal, err)
            for alt in alts:  # the first alternative rotation with a valid goal
                qa, ea = self.solve(q, target, alt, ik_seeds)
                if ea <= self.cfg.ik_tolerance and checker.check(qa[None])[0]:
                    q_goal, err, rot = qa, ea, alt
                    break
            else:
                q_goal, err = first
            if err > accept:
                return Reach(label, condition, obj_pos, target, q_goal, None,
                             f"ik error {err:.3f}", rot)  # fmt: skip
        if self._nmp is not None:
            n = self._nmp.model_cfg.num_obstacle_points
            pts = scene[np.random.default_rng(0).choice(len(scene), n, len(scene) < n)]
            out = self._nmp.plan(q, q_goal, pts)
            status = "neural_mp reached" if out.reached else "neural_mp not reached"
            return Reach(label, condition, obj_pos, target, q_goal, out.path, status, rot)
        descent = None
        if tall and self.cfg.grasp_approach > 0:
            descent = self.descent(checker, q_goal, target, rot)
        if descent is not None:  # plan to the upper pre-grasp, then descend to the target
            res = plan(checker, q, descent[0], self.cfg.expert)
            if res.exact:
                path = np.concatenate([res.path, descent[1:]])
                return Reach(label, condition, obj_pos, target, q_goal, path, res.status, rot)
        res = plan(checker, q, q_goal, self.cfg.expert)
        path = res.path if res.exact else None
        return Reach(label, condition, obj_pos, target, q_goal, path, res.status, rot)

    def descent(self, checker, q_goal, target, rot) -> np.ndarray | None:
        """Joint waypoints [K, 7] of a straight vertical TCP line from `grasp_approach` m
        above `target` down to it (rotation `rot` held), the last = `q_goal`; IK from the
        goal upwards (each solve seeded by the one below, so the line stays on the goal's
        branch). None when a pose is off the line by more than the IK tolerance or any
        waypoint is in collision."""
        n = max(1, int(np.ceil(self.cfg.grasp_approach / self.cfg.approach_step)))
        qs, qk = [np.asarray(q_goal, np.float64)], np.asarray(q_goal, np.float64)
        for k in range(1, n + 1):
            up = np.asarray(target, float) + [0.0, 0.0, self.cfg.grasp_approach * k / n]
            qk, err = self.ik(qk, up, rot)
            if err > self.cfg.ik_tolerance:
                return None
            qs.append(qk)
        qs = np.stack(qs[::-1])
        return qs if checker.check_path(qs) else None
