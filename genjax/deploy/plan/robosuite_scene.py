"""PSL in the real robosuite tasks: a scene adapter that drives robosuite (in its peer venv,
`genjax.deploy.peers`) with the same `PSLPipeline` as our CPU table-top.

Everything on our side is expressed in the **robot base frame** (robosuite's Panda base
stands at e.g. (-0.56, 0, 0.912) in the world): camera extrinsics, hand pose and TCP are
turned by the inverse base pose the peer reports, so the sequencer's IK (our
`PandaKinematics`, whose chain and hand frame match robosuite's Panda to < 1 mm) and the
OMPL planner on the cloud-sphere checker work unchanged. robosuite's TCP is its grip site,
0.097 m along the hand z axis (ours: 0.1 m), so the kinematics carry that offset.

Perception: robosuite's own renderer gives RGB-D + geom segmentation from `agentview`,
`birdview` and `robot0_robotview` at 128 x 128 (peer op `psl_obs`); `RobosuiteSegmenter` turns the simulator's body ids into
per-label masks behind the `Segmenter` interface (SAM's place in the thesis). A bin
quadrant ("bin 1" .. "bin 4" of the PickPlace plans) is a region, not a body: its mask is
the target bin's pixels whose points fall in that quadrant of the bin's perceived bounding
box (measured once per episode from the cloud; the bins are static).

Reaching: the planned joint path is tracked in the peer by a joint PD with gravity
compensation on the arm's torque actuators (`psl_track`), the physics stepping as in an
episode; local-policy steps are robosuite OSC_POSE delta actions at 20 Hz (`step`): TCP
delta / 0.05 m, orientation held at the top-down sequencing rotation, gripper +1 closed /
-1 open. After the last stage the hand withdraws 12 cm (`finish`); success is robosuite's own
`_check_success()`. episode i uses `reset(seed + i)`, but robosuite 1.5 draws placements
from the env's own generator, so episodes reproduce per (make seed, episode order).

Local policies: `scripted_policy()` (top-down grasp and place of `ScriptedLocalPolicy`,
tuned to the 20 Hz OSC and the slow Panda gripper). Its grasp is top-down, turned about z across the
object's narrowest top extent (`grasp_yaw`). Nut tasks use `NutPolicy` around it: a handle grasp
at the handle `nut_pose` perceives and a place around the peg (the hand turned so the handle
points at the robot, `place_turns`; the held nut's centre re-measured over the peg,
`held_nut_centre`). Door uses `DoorPolicy` (side grasp of the lever, turn the latch, pull the
door about its hinge; `door_pose` / `door_angle` perceive it) in the thesis' single
("door handle", "grasp") stage, which ends on the opened condition and gets 80 steps, not 25
(`RobosuiteTask.stage_timeout`). `stage_shift`/`stage_rot`/`extend_obs`/`stage_done` are the
scene hooks the pipeline calls.

Learned local policies (`run(skills=DIR)`): exported ManipGen students per skill
(`genjax.deploy.plan.learned_skills`), fed the wrist camera `wrist_frame` renders in the peer
at our Panda's `wrist_cam` mount (84 x 84, 46 deg, the robot hidden as in MJX).
"""

from __future__ import annotations

import dataclasses
import functools
import time

import numpy as np

from genjax.deploy.plan import perception as P
from genjax.deploy.plan.sequencing import SequencerConfig, solve_ik

POS_SCALE, ROT_SCALE = 0.05, 0.5  # robosuite OSC_POSE output_max per unit action
ROBOSUITE_TCP_IN_HAND = (0.0, 0.0, 0.097)  # grip site in robot0_right_hand (m)


@dataclasses.dataclass(frozen=True)
class RobosuiteTask:
    """How a cached thesis plan maps onto a robosuite env: plan labels -> robosuite body
    names, and container regions -> (bin body, quadrant signs (x, y))."""

    env: str
    plan: str  # key of `plans.CACHED_PLANS`
    objects: dict[str, tuple[str, ...]]
    regions: dict[str, tuple[str, tuple[int, int]]] = dataclasses.field(default_factory=dict)
    #: nut labels -> (ring outer half-width, handle end) from the nut centre (m), and whether
    #: its hole is square (the nut is turned to the peg's sides before it goes down)
    nuts: dict[str, tuple[float, float, bool]] = dataclasses.field(default_factory=dict)
    #: peg labels (a "place" on one ends with the nut lowered around it)
    pegs: tuple[str, ...] = ()
    #: robosuite objects whose bins decide success (PickPlace's full env, two-object tasks)
    success_objects: tuple[str, ...] = ()
    #: door: (handle label, panel label); its one stage ends when the door is open
    door: tuple[str, str] | None = None
    #: steps per stage (None: the thesis' 25)
    stage_timeout: int | None = None
    #: withdraw the hand after the last stage (`RobosuiteScene.finish`)
    withdraw: bool = True


def pickplace_quadrant(object_id: int) -> tuple[int, int]:
    """Signs (x, y) of robosuite PickPlace's target quadrant of object id `object_id`
    (milk 0, bread 1, cereal 2, can 3) relative to bin2's centre, as in `not_in_bin`: x low
    half for ids 0 and 2, y low half for ids < 2."""
    return (-1 if object_id in (0, 2) else 1, -1 if object_id < 2 else 1)


_PP_IDS = {"milk": 0, "bread": 1, "cereal": 2, "can": 3}
#: Thesis plan bins -> robosuite objects: "can goes into bin 1", milk bin 2, cereal bin 3,
#: bread slice bin 4 (appendix plans).
_BINS = {"bin 1": "can", "bin 2": "milk", "bin 3": "cereal", "bin 4": "bread"}
_PP_LABEL = {"can": "can", "milk": "milk", "cereal": "cereal", "bread": "bread slice"}


def _pickplace(env: str, plan: str, objs: tuple[str, ...], success=()) -> RobosuiteTask:
    objects = {_PP_LABEL[o]: (f"{o.capitalize()}_main",) for o in objs}
    bins = {b: o for b, o in _BINS.items() if o in objs}
    regions = {b: ("bin2", pickplace_quadrant(_PP_IDS[o])) for b, o in bins.items()}
    return RobosuiteTask(env, plan, {**objects, **{b: ("bin2",) for b in bins}}, regions,
                         success_objects=tuple(success))  # fmt: skip


#: robosuite 1.5.2 nuts (round-nut.xml / square-nut.xml): ring outer half-width and handle
#: end from the centre (m), square hole
_ROUND_NUT, _SQUARE_NUT = (0.054, 0.085, False), (0.044, 0.079, True)
_NUT_ROUND = {"silver nut": ("RoundNut_main",), "silver peg": ("peg2",)}
_NUT_SQUARE = {"gold nut": ("SquareNut_main",), "gold peg": ("peg1",)}


TASKS: dict[str, RobosuiteTask] = {
    "Lift": RobosuiteTask("Lift", "RS-Lift", {"red cube": ("cube_main",)}),
    "PickPlaceCan": _pickplace("PickPlaceCan", "RS-PickPlaceCan", ("can",)),
    "PickPlaceBread": _pickplace("PickPlaceBread", "RS-PickPlaceBread", ("bread",)),
    "PickPlaceMilk": _pickplace("PickPlaceMilk", "RS-PickPlaceMilk", ("milk",)),
    "PickPlaceCereal": _pickplace("PickPlaceCereal", "RS-PickPlaceCereal", ("cereal",)),
    # robosuite has no two-object PickPlace env: the full PickPlace (all four objects in the
    # scene, as in the thesis tasks), success = the two named objects in their bins
    "PickPlaceCanBread": _pickplace(
        "PickPlace", "RS-PickPlaceCanBread", ("can", "bread"), ("Can", "Bread")
    ),  # fmt: skip
    "PickPlaceCerealMilk": _pickplace(
        "PickPlace", "RS-PickPlaceCerealMilk", ("cereal", "milk"), ("Cereal", "Milk")
    ),  # fmt: skip
    "NutAssemblyRound": RobosuiteTask(
        "NutAssemblyRound",
        "RS-NutAssemblyRound",
        _NUT_ROUND,
        nuts={"silver nut": _ROUND_NUT},
        pegs=("silver peg",),
    ),  # fmt: skip
    "NutAssemblySquare": RobosuiteTask(
        "NutAssemblySquare",
        "RS-NutAssemblySquare",
        _NUT_SQUARE,
        nuts={"gold nut": _SQUARE_NUT},
        pegs=("gold peg",),
    ),  # fmt: skip
    "NutAssembly": RobosuiteTask(
        "NutAssembly",
        "RS-NutAssembly",
        {**_NUT_ROUND, **_NUT_SQUARE},
        nuts={"silver nut": _ROUND_NUT, "gold nut": _SQUARE_NUT},
        pegs=("silver peg", "gold peg"),
    ),  # fmt: skip
    # the thesis' Door plan is one ("door handle", "grasp") stage whose learned policy also
    # turns the latch and pulls the door; the scripted `DoorPolicy` needs ~60 of its 20 Hz
    # steps for that (approach + close ~15, turn >= 1.3 rad ~15, pull ~30: robosuite's OSC
    # moves the held door ~5 mm per step), so this stage gets 80, and it ends on the thesis'
    # opened condition (perceived door angle >= robosuite's 0.3 rad)
    "Door": RobosuiteTask(
        "Door",
        "RS-Door",
        {"door handle": ("Door_latch",), "door": ("Door_door",)},
        door=("door handle", "door"),
        stage_timeout=80,
        withdraw=False,
    ),  # fmt: skip
}


def orientation_error(r_target: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Rotation vector [3] (rad) taking rotation `r` onto `r_target` (both [3, 3])."""
    e = np.asarray(r_target) @ np.asarray(r).T
    angle = float(np.arccos(np.clip((np.trace(e) - 1) / 2, -1.0, 1.0)))
    axis = np.array([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]])
    n = float(np.linalg.norm(axis))
    return np.zeros(3) if angle < 1e-6 or n < 1e-9 else axis / n * angle


def base_transform(base_pos, base_rot) -> np.ndarray:
    """World-to-base 4x4 from the base's world position [3] and rotation [9] or [3, 3]."""
    r = np.asarray(base_rot, float).reshape(3, 3)
    t = np.eye(4)
    t[:3, :3] = r.T
    t[:3, 3] = -r.T @ np.asarray(base_pos, float)
    return t


def to_base(world_to_base: np.ndarray, pos, rot=None):
    """A world position [3] (and rotation [3, 3]) in the base frame."""
    p = world_to_base[:3, :3] @ np.asarray(pos, float) + world_to_base[:3, 3]
    if rot is None:
        return p
    return p, world_to_base[:3, :3] @ np.asarray(rot, float).reshape(3, 3)


class RobosuiteSegmenter:
    """Simulator segmentation of robosuite frames: plan labels -> body ids (names from the
    peer's `psl_scene`); "robot" holds the arm, gripper and mount, robosuite's non-physical
    `Visual*` target markers, pixels of no geom and the pixels a ring's cleaning drops
    (all dropped from the obstacle cloud).
    Region labels additionally keep only pixels inside their box (base frame, xy)."""

    def __init__(self, bodies: list[str], robot_ids, labels: dict[str, tuple[str, ...]],
                 clean: bool = True, rings: tuple[str, ...] = ()):  # fmt: skip
        """`rings`: labels of objects with a hole (nuts), cleaned by `ring_mask` instead of
        the thesis' fill-holes + largest component (which fills the hole with the table or
        peg behind it, and keeps one of the pieces the fingers cut a held nut into), less
        their `mixed_pixels` (> 3 cm behind a neighbour, more than the ring is thick: silhouette pixels of a held nut
        that carry the table's depth)."""
        self.clean, self.rings, self.edge = clean, tuple(rings), 0.03
        index = {n: i for i, n in enumerate(bodies)}
        self.ids = {lab: np.array([index[n] for n in names if n in index], np.int32)
                    for lab, names in labels.items()}  # fmt: skip
        missing = [lab for lab, ids in self.ids.items() if len(ids) == 0]
        if missing:
            raise KeyError(f"labels: no robosuite body for {missing}")
        ghosts = [i for i, n in enumerate(bodies) if n.startswith("Visual")]
        # -1: pixels robosuite's element segmentation gives no geom (sites, markers, sky)
        self.ids["robot"] = np.array(sorted({-1, *robot_ids, *ghosts}), np.int32)
        self.boxes: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(k for k in self.ids if k != "robot")

    def segment(self, frame: P.Frame, label: str) -> np.ndarray:
        if label not in self.ids:
            raise KeyError(f"label: {label!r} not in the scene ({sorted(self.ids)})")
        mask = np.isin(frame.body_ids, self.ids[label])
        if label in self.boxes:
            lo, hi = self.boxes[label]
            pts, idx = P.depth_to_points(frame.depth, frame.k, frame.cam_to_world, mask)
            keep = np.all((pts[:, :2] >= lo) & (pts[:, :2] <= hi), axis=1)
            mask = np.zeros(mask.size, bool)
            mask[idx[keep]] = True
            mask = mask.reshape(frame.depth.shape)
        if not self.clean:
            return mask
        if label == "robot":
            # a ring's pixels its cleaning drops (silhouette pixels, specks) are no obstacle
            # either: next to a held nut they would put the start state in collision
            for ring in self.rings:
                raw = np.isin(frame.body_ids, self.ids[ring])
                mask = mask | (raw & ~self._ring(frame, raw))
            return mask
        if label in self.rings:
            return self._ring(frame, mask)
        return P.largest_component(mask)

    def _ring(self, frame: P.Frame, mask: np.ndarray) -> np.ndarray:
        return ring_mask(mask & ~mixed_pixels(frame.depth, mask, self.edge))


def mixed_pixels(depth: np.ndarray, mask: np.ndarray, jump: float) -> np.ndarray:
    """Pixels of `mask` [H, W] lying more than `jump` m behind a 4-neighbour of the mask: at
    a silhouette the segmentation says object where the depth is the background's."""
    d = np.where(mask, np.asarray(depth, float), np.inf)
    near = np.full(d.shape, np.inf)
    near[1:] = np.minimum(near[1:], d[:-1])
    near[:-1] = np.minimum(near[:-1], d[1:])
    near[:, 1:] = np.minimum(near[:, 1:], d[:, :-1])
    near[:, :-1] = np.minimum(near[:, :-1], d[:, 1:])
    return mask & (np.asarray(depth, float) > near + jump)


def ring_mask(mask: np.ndarray, min_pixels: int = 4) -> np.ndarray:
    """Mask cleaning for an object with a hole: every 4-connected component of at least
    `min_pixels` pixels, holes left open."""
    from scipy import ndimage

    lab, n = ndimage.label(np.asarray(mask, bool))
    if n == 0:
        return np.asarray(mask, bool)
    sizes = ndimage.sum(mask, lab, index=np.arange(1, n + 1))
    return np.isin(lab, 1 + np.flatnonzero(sizes >= min_pixels))


def quadrant_box(points: np.ndarray, signs: tuple[int, int], margin: float = 0.02):
    """xy box (lo [2], hi [2]) of one quadrant of a bin's cloud [N, 3]: between the bbox
    centre and its edge on the `signs` side, shrunk by `margin` (walls) on the outer sides."""
    lo, hi = points[:, :2].min(0), points[:, :2].max(0)
    c = (lo + hi) / 2
    s = np.asarray(signs, float)
    edge = np.where(s > 0, hi - margin, lo + margin)
    return np.minimum(c, edge), np.maximum(c, edge)


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _grasp_widths(points: np.ndarray, closing_dir, top: float, step_deg: float):
    """(yaws [Y] rad on a `step_deg` grid over [-pi/2, pi/2), widths [Y] m): the extent of
    the object's top `top` m of points [N, 3] along the closing direction `closing_dir` [3]
    turned by each yaw about z."""
    p = np.asarray(points, float)
    p = p[p[:, 2] >= p[:, 2].max() - top][:, :2]
    d0 = np.asarray(closing_dir, float)[:2]
    d0 = d0 / np.linalg.norm(d0)
    yaws = np.radians(np.arange(-90, 90, step_deg))
    dirs = np.stack([np.cos(yaws) * d0[0] - np.sin(yaws) * d0[1],
                     np.sin(yaws) * d0[0] + np.cos(yaws) * d0[1]], 1)  # fmt: skip
    proj = p @ dirs.T  # [N, Y]
    return yaws, proj.max(0) - proj.min(0)


def grasp_yaw(points: np.ndarray, closing_dir, top: float = 0.02, tie: float = 0.004) -> float:
    """Yaw (rad, in [-pi/2, pi/2)) about z that turns the fingers' closing direction
    `closing_dir` [3] (hand y in the base frame) across the narrowest extent of the
    object's top `top` m of points [N, 3]; among yaws within `tie` m of the narrowest, the
    smallest |yaw| (a can keeps the sequencing yaw). 2 degree grid."""
    yaws, width = _grasp_widths(points, closing_dir, top, 2.0)
    ok = width <= width.min() + tie
    return float(yaws[ok][np.argmin(np.abs(yaws[ok]))])


def grasp_yaw_alternatives(points: np.ndarray, closing_dir, first: float, top: float = 0.02,
                           max_width: float = 0.075, step_deg: float = 15.0) -> list[float]:  # fmt: skip
    """Other grasp yaws (rad) after `first` (the `grasp_yaw` choice), for when its goal is
    blocked, e.g. a neighbour beside the fingers: the `step_deg` grid's yaws at least half a
    step from `first` whose closing width is at most `max_width` m (the Panda opens 0.08),
    narrowest first, ties nearer `first` first (a can: every yaw, nearest first)."""
    yaws, width = _grasp_widths(points, closing_dir, top, step_deg)
    apart = np.abs((yaws - first + np.pi / 2) % np.pi - np.pi / 2)  # a half turn: same grasp
    keep = (apart >= np.radians(step_deg) / 2) & (width <= max_width)
    order = np.lexsort((apart[keep], np.round(width[keep], 3)))
    return [float(y) for y in yaws[keep][order]]


def region_place_turns(hold_rot, step_deg: int = 15, max_deg: int = 90) -> list[np.ndarray]:
    """A region place's alternative TCP rotations: `hold_rot` [3, 3] turned about z by
    +-step, +-2 step, ... up to `max_deg` (smallest first; further would wind the wrist up
    for the next grasp's IK)."""
    return [rot_z(np.radians(s * d)) @ np.asarray(hold_rot, float)
            for d in range(step_deg, max_deg + 1, step_deg) for s in (1, -1)]  # fmt: skip


def top_centre(points: np.ndarray, layer: float = 0.01) -> np.ndarray:
    """xy centre [2] of an object's top `layer` m of points [N, 3]: the middle of their xy
    bounding box. The cameras see an object's near sides and its top, so the mean of its
    points leans toward them (~1 cm for robosuite's can from its three views); the top face
    is seen whole from above while the arm is elsewhere, and its box centre is 1.3 mm rms
    off then, against 11 mm for the mean (PickPlace resets; `grasp_centre_error` in
    `benchmarks/results/2026-12-13_psl_robosuite_cpu.json`). The descending hand hides the
    top face, so this holds only for the stage-start frames."""
    top = top_layer(points, layer)[:, :2]
    return (top.min(0) + top.max(0)) / 2


def top_layer(points: np.ndarray, layer: float = 0.01) -> np.ndarray:
    """The points [M, 3] of `points` [N, 3] within `layer` m of the highest one."""
    p = np.asarray(points, float)
    return p[p[:, 2] >= p[:, 2].max() - layer]


def nut_pose(points: np.ndarray, ring: float, layer: float = 0.012):
    """(centre [3], handle direction [3] (unit, horizontal), handle point [3]) of a flat nut
    from its cloud [N, 3]. Only the top `layer` m is used (the top face; the side faces
    reach down to the table). The handle direction points
    from the xy mean to the farthest 3 % of the points; the centre is the mean of the points outside the handle's strip and its
    mirror image (the ring is point-symmetric, so the cut keeps the mean unbiased); the
    handle point is the mean of the strip's points beyond the ring's outer half-width `ring`
    (the part of the handle a grasp can close on), z at the nut's top."""
    p = np.asarray(points, float)
    p = p[p[:, 2] >= p[:, 2].max() - layer]
    top = float(p[:, 2].max())
    c = p[:, :2].mean(0)
    d = np.array([1.0, 0.0])
    for _ in range(2):
        r = np.linalg.norm(p[:, :2] - c, axis=1)
        far = p[r >= np.percentile(r, 97), :2].mean(0) - c
        d = far / max(np.linalg.norm(far), 1e-9)
        rel = p[:, :2] - c
        proj, perp = rel @ d, np.abs(rel @ np.array([-d[1], d[0]]))
        strip = (np.abs(proj) > 0.6 * ring) & (perp < 0.025)
        if np.sum(~strip) >= 10:
            c = p[~strip, :2].mean(0)
    rel = p[:, :2] - c
    proj, perp = rel @ d, np.abs(rel @ np.array([-d[1], d[0]]))
    handle = p[(proj > ring) & (perp < 0.025), :2]
    h = handle.mean(0) if len(handle) >= 3 else c + (ring + 0.015) * d
    z = float(np.median(p[:, 2]))
    return np.array([*c, z]), np.array([*d, 0.0]), np.array([*h, top])


#: robosuite 1.5.2 nuts' top faces in the nut frame (x along the handle), m: ring outer and
#: inner half-width (square) or radius (round), handle start and end along x, handle half
#: width (square-nut.xml / round-nut.xml geoms)
NUT_FACES = {"square": (0.04375, 0.02275, 0.02875, 0.07925, 0.015875),
             "round": (0.0537, 0.0312, 0.035, 0.085, 0.015875)}  # fmt: skip


def nut_face(local: np.ndarray, square: bool, tol: float) -> np.ndarray:
    """[...] bool: nut-frame xy points [..., 2] within `tol` m of the nut's top face
    (`NUT_FACES`: the ring, square or round, and the handle along +x)."""
    outer, inner, h0, h1, hw = NUT_FACES["square" if square else "round"]
    x, y = local[..., 0], local[..., 1]
    r = np.maximum(np.abs(x), np.abs(y)) if square else np.hypot(x, y)
    ring = (r <= outer + tol) & (r >= inner - tol)
    return ring | ((x >= h0 - tol) & (x <= h1 + tol) & (np.abs(y) <= hw + tol))


def fit_nut_pose(points: np.ndarray, square: bool, layer: float = 0.012, tol: float = 0.004):
    """(centre [3], handle direction [3] (unit, horizontal), handle point [3]) of a flat nut
    lying on the table, by fitting its known top face (`nut_face`) to the top `layer` m of
    its cloud [N, 3]: the planar pose (centre, yaw) that puts the most points on the face
    (within `tol`), searched on a grid (centre +-4 cm around the points' mean in 4 mm
    steps, yaw in 3 degree steps), then refined (+-6 mm in 1 mm, +-6 degrees in 0.5); of
    the refined poses that hold the most points, their mean. The handle point is the middle
    of the handle's part beyond the ring (what a grasp closes on), z at the nut's top.
    `nut_pose`'s moment estimate took the farthest points for the handle's end, but a
    square ring's corners lie as far from a handle-biased mean: the gold nut's direction
    was 52-155 degrees off in 4 of 6 NutAssembly episodes traced (three failed grasps, one
    failed place), this fit 0-1.8 degrees and <= 1.3 mm on the same clouds (the silver
    nut's: 0.2-2.2 degrees, <= 2.1 mm)."""
    p = np.asarray(points, float)
    p = p[p[:, 2] >= p[:, 2].max() - layer]
    xy, top = p[:, :2], float(p[:, 2].max())

    def counts(centres, yaws):  # [T, C] points on the face per (yaw, centre)
        out = np.zeros((len(yaws), len(centres)), int)
        for i, t in enumerate(yaws):
            to_nut = np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])
            local = (xy[None, :, :] - centres[:, None, :]) @ to_nut.T
            out[i] = nut_face(local, square, tol).sum(1)
        return out

    def grid(c, half, step):
        g = np.arange(-half, half + 1e-9, step)
        return c + np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)

    centres, yaws = grid(xy.mean(0), 0.04, 0.004), np.radians(np.arange(0.0, 360.0, 3.0))
    n = counts(centres, yaws)
    i, k = np.unravel_index(int(np.argmax(n)), n.shape)
    centres, yaws = grid(centres[k], 0.006, 0.001), yaws[i] + np.radians(np.arange(-6, 6.01, 0.5))
    n = counts(centres, yaws)
    ii, kk = np.nonzero(n == n.max())
    c, t = centres[kk].mean(0), float(np.mean(yaws[ii]))
    d = np.array([np.cos(t), np.sin(t)])
    outer, _, _, h1, _ = NUT_FACES["square" if square else "round"]
    h = c + (outer + h1) / 2 * d
    return np.array([*c, top]), np.array([*d, 0.0]), np.array([*h, top])


def held_nut_centre(
    points: np.ndarray, tcp, handle_dir, ring: float, layer: float = 0.012
) -> np.ndarray:
    """Centre [3] of a nut held by its handle, from its cloud [N, 3], the TCP [3] (on the
    handle) and the handle's direction `handle_dir` [3] (centre -> handle, from the grasp):
    the hand hides the ring's side at the handle, so a mean leans away from it. Along the
    handle axis the centre is the ring's far edge less its outer half-width `ring`; across
    it, the middle of the ring's extent (all points: a nut hanging from its handle tilts,
    its far edge droops); z: the median of the top `layer` m."""
    p = np.asarray(points, float)
    z = float(np.median(p[p[:, 2] >= p[:, 2].max() - layer, 2]))
    e = -np.asarray(handle_dir, float)[:2]
    e = e / np.linalg.norm(e)
    perp = np.array([-e[1], e[0]])
    rel = p[:, :2] - np.asarray(tcp, float)[:2]
    a, b = rel @ e, rel @ perp
    far = float(a.max())
    ring_pts = a > far - 2 * ring + 0.01  # the ring, not the handle
    mid = float(b[ring_pts].max() + b[ring_pts].min()) / 2
    xy = np.asarray(tcp, float)[:2] + (far - ring) * e + mid * perp
    return np.array([*xy, z])


def handle_grasped(
    start_pos, obj_pos, obj_points, hand_pos, hand_rot, opening, reach: float = 0.06
) -> bool:
    """The grasp condition for an object held by a handle: risen by `GraspCondition.lift`
    since the stage began, fingers not closed on nothing, and >= `min_points` object points
    within `reach` m of the pads (hand frame |x|, |y| <= reach, z within the cage's span):
    the palm and fingers hide the handle between the pads from every camera, so the cage
    test looks at the object beside them."""
    from envs_mjx.core import stages as S

    g = S.GraspCondition()
    if float(obj_pos[2] - start_pos[2]) < g.lift or opening < g.min_opening:
        return False
    local = (np.asarray(obj_points) - np.asarray(hand_pos)) @ np.asarray(hand_rot)
    inside = (np.all(np.abs(local[:, :2]) <= reach, axis=1)
              & (np.abs(local[:, 2] - g.cage_z) <= g.cage_half[1]))  # fmt: skip
    return int(inside.sum()) >= g.min_points


def plain_grasped(start_top: float, obj_points, hand_pos, hand_rot, opening,
                  hand_rise: float) -> bool:  # fmt: skip
    """The grasp condition of a plain top-down grasp seen by robosuite's global cameras: the
    top of the object's cloud [N, 3] (its highest point) risen by `GraspCondition.lift`
    since the stage began (`start_top`, m) and the hand too (`hand_rise`: m the TCP rose
    from its lowest point in the stage), and the object caged: `GraspCondition.caged`, or,
    with the fingers not closed on nothing, `min_points` of its points in the fingers' slab
    between the pads or beside them on either side (within `span`). The palm and fingers
    hide the held object's top and its part between the pads, so (i) its mean point sinks
    up to 2 cm below where it rose to (its highest point, seen by the side views, tracks the
    true rise within ~2 mm on average), and (ii) for some hand yaws the cameras see it beside
    one pad only (a lifted can: 0-4 points between the pads, 20-45 beside one of them, none
    beside the other; traced, PickPlaceCanBread). Risen with the rising hand, an object
    beside one pad in the slab goes up with the fingers: it is held. The hand's rise keeps a
    top that only looked lower at the stage start from passing for a lift (a 6-step 'grasp'
    with the hand still on its way down)."""
    from envs_mjx.core import stages as S

    g = S.GraspCondition()
    if len(obj_points) == 0 or hand_rise < g.lift:
        return False
    if float(np.max(np.asarray(obj_points)[:, 2]) - start_top) < g.lift:
        return False
    if opening < g.min_opening:
        return False
    # `caged` (pads, or both sides) or one side only: all three counts together suffice
    return sum(g.cage_counts(obj_points, hand_pos, hand_rot, opening)) >= g.min_points


def peg_top(points: np.ndarray, face: float = 0.01) -> tuple[np.ndarray, float]:
    """(xy centre [2], top z) of a vertical peg's cloud [N, 3]: the mean of its top face (the
    face points within `face` m of the top; a side's visible-surface mean leans towards the
    cameras)."""
    p = np.asarray(points, float)
    top = float(p[:, 2].max())
    return p[p[:, 2] >= top - face, :2].mean(0), top


def place_turns(hold_rot, offset, handle_dir, square: bool, peg_xy, z: float):
    """Candidate (TCP rotation [3, 3], TCP target [3]) pairs that put a held nut's centre
    over a peg at `peg_xy` [2], TCP height `z`: the held rotation `hold_rot` turned about z
    (a square hole: by the turn making the nut's sides parallel to the peg's, `handle_dir`
    [3] in the TCP frame, plus multiples of 90 deg; a round one: multiples of 45 deg) by at
    most 135 deg, the nut centre at `offset` [3] (TCP frame) from the TCP. Nearest TCP to
    the robot's base first (the handle then points at the robot: with it outward, a peg at
    0.8 m puts the TCP out of reach), then the smallest turn."""
    hold_rot = np.asarray(hold_rot, float)
    if square:
        first, step = wrap(-yaw_of(hold_rot @ np.asarray(handle_dir, float)), np.pi / 2), np.pi / 2
    else:
        first, step = 0.0, np.pi / 4
    yaws = [y for k in range(-3, 4) if abs(y := first + k * step) <= 0.75 * np.pi + 1e-9]
    cands = []
    for y in yaws:
        rot = rot_z(y) @ hold_rot
        tcp = np.array([*(np.asarray(peg_xy, float) - (rot @ offset)[:2]), z])
        cands.append((float(np.linalg.norm(tcp[:2])), abs(y), rot, tcp))
    cands.sort(key=lambda c: c[:2])
    return [(rot, tcp) for _, _, rot, tcp in cands]


def yaw_of(v) -> float:
    return float(np.arctan2(v[1], v[0]))


def wrap(a: float, period: float = 2 * np.pi) -> float:
    """`a` wrapped into [-period / 2, period / 2)."""
    return float((a + period / 2) % period - period / 2)


def panel_normal(points: np.ndarray) -> np.ndarray:
    """Horizontal unit normal [3] of a vertical panel's cloud [N, 3]: the least-variance
    direction of its xy points (sign arbitrary)."""
    xy = np.asarray(points, float)[:, :2]
    _, vecs = np.linalg.eigh(np.cov((xy - xy.mean(0)).T))
    return np.array([*vecs[:, 0], 0.0])


def door_angle(points: np.ndarray, normal0) -> float:
    """Angle (rad, >= 0) between a door panel's current normal (`panel_normal` of its cloud
    [N, 3]) and its normal at the stage start `normal0` [3]: the door's hinge angle (the
    thesis' opened condition estimates it from the handle relative to the hinge)."""
    n = panel_normal(points)
    return float(np.arccos(np.clip(abs(n[:2] @ np.asarray(normal0, float)[:2]), 0.0, 1.0)))


#: robosuite 1.5.2 door_lock.xml: lever from its axis to its end (m), lever half height,
#: latch axis to hinge along the panel (0.175 + 0.255 m), cylinder radius at the axis
DOOR_LEVER, DOOR_LEVER_HALF_Z, DOOR_HINGE, DOOR_HUB = 0.15, 0.02, 0.43, 0.025
#: rad: joint 7 left to spare at the end of the door lever's turn (`_door_grasp_rot`)
DOOR_WRIST_MARGIN = 0.15


def door_pose(latch: np.ndarray, panel: np.ndarray) -> dict[str, np.ndarray]:
    """Lever-handle door geometry from the latch's cloud [N, 3] (hub cylinder + horizontal
    lever parallel to the panel) and the panel's [M, 3], all [3] in the cloud's frame:
    `n` panel normal towards the lever, `u` along the lever from its axis to its free end
    (towards the panel's centre: robosuite's lever points away from the door's edge),
    `axis` a point on the latch's rotation axis (along `n`) at the lever's mid-plane,
    `lever_z` the lever's centre height, `hinge` the door's vertical hinge line (xy, z of
    the lever)."""
    latch, panel = np.asarray(latch, float), np.asarray(panel, float)
    n = panel_normal(panel)
    if (latch.mean(0) - panel.mean(0))[:2] @ n[:2] < 0:
        n = -n
    u = np.array([-n[1], n[0], 0.0])
    if (panel.mean(0) - latch.mean(0))[:2] @ u[:2] < 0:
        u = -u
    rel = latch - latch.mean(0)
    s = rel @ u
    # the lever: points beyond the hub (> 2 hub radii along u from the hub's side)
    lever = latch[s > s.min() + 2 * DOOR_HUB]
    if len(lever) < 5:
        lever = latch
    top = float(lever[:, 2].max())
    z = top - DOOR_LEVER_HALF_Z
    # mid-plane: the middle of the lever's extent across its thickness (its top face spans
    # it; the visible side face is one of the two)
    out_n = float(np.mean(np.percentile((lever - latch.mean(0)) @ n, [5, 95])))
    axis = latch.mean(0) + (s.min() + DOOR_HUB) * u + out_n * n
    axis[2] = z
    hinge = axis + DOOR_HINGE * u
    return dict(n=n, u=u, axis=axis, lever_z=np.array(z), hinge=hinge)


def rot_axis(axis, angle: float) -> np.ndarray:
    """Rotation [3, 3] by `angle` (rad) about the unit vector `axis` [3] (Rodrigues)."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


@dataclasses.dataclass(frozen=True)
class RobosuiteSceneConfig:
    # front, top and from behind the robot: the visible-surface mean is less biased
    cameras: tuple[str, ...] = ("agentview", "birdview", "robot0_robotview")
    image: tuple[int, int] = (128, 128)  # height, width
    track_resolution: float = 0.04  # rad per tracked waypoint
    track_steps: int = 8  # physics steps (2 ms) per waypoint
    track_settle: int = 400  # physics steps at the goal (robosuite's arm armature is large)
    #: rad: after `track_settle`, up to `track_settle_max` more steps while a joint is further
    #: than this from the goal (a wrist unwinding ~2.8 rad after a turned place lagged ~1 rad,
    #: the TCP 3-5 cm off the gold nut's pre-grasp in NutAssembly seeds 16 and 26)
    track_settle_tol: float = 0.01
    track_settle_max: int = 1500
    close_threshold: float = 0.02  # m per finger: a commanded opening below this closes
    action_gain: float = 1.5  # OSC lags: a unit action moves ~1/3 of 0.05 m in one step
    nut_settle: int = 10  # zero-action steps after a NutAssembly reset (outside any stage)
    released_opening: float = 0.025  # m per finger: a nut's handle (1.6 cm half width) is free
    calib_above: float = 0.01  # m: a held nut's top this far over the peg's re-measures its offset
    door_open: float = 0.3  # rad: the door's opened condition (robosuite's success threshold)
    door_standoff: float = 0.08  # m out from the lever (along the panel normal): pre-grasp TCP
    held_track_steps: int = 16  # physics steps per waypoint while a nut hangs from its handle
    #: m: a grasped object whose cloud is taller than this (cereal 0.16, milk 0.15; can 0.08,
    #: bread 0.05) hangs from its top few cm (the policy's `max_depth` 4 cm): held, it is
    #: tracked at `held_track_steps` as a nut is (a fast swing flung such boxes off the arm).
    #: Not the sequencer's "tall" (a pre-grasp raised by `grasp_clearance`, a reach question):
    #: this is how the object hangs once held, read from its stage-start cloud
    tall_held: float = 0.1
    #: m + rad: a stage goal IK misses by up to this is reached at IK's nearest pose
    #: (`SequencerConfig.ik_fallback`; 0: it fails the stage, as before)
    ik_fallback: float = 0.0


def scripted_policy(task: str | None = None):
    """The scripted local policy tuned to robosuite's 20 Hz OSC and its slow gripper; nut
    tasks get `NutPolicy` around it."""
    from genjax.deploy.plan.pipeline import ScriptedLocalPolicy

    kw = dict(max_delta=0.05, close_steps=4, until_closed=12, release_steps=5, align_xy=0.01,
              latch=True, close_at=0.015, max_depth=0.04)  # fmt: skip
    if task is not None and TASKS[task].nuts:  # it closes on the way down itself
        return NutPolicy(ScriptedLocalPolicy(**kw))
    if task is not None and TASKS[task].door:
        return DoorPolicy()
    # the fingers start closing 3 cm above the grasp goal: robosuite's barely move for ~3
    # steps, and the 25-step stage cut lifts short otherwise (close ~11 of ~25 steps)
    return ScriptedLocalPolicy(**kw, close_above=0.03, until_open=12, open_within=0.05)


class NutPolicy:
    """Nut assembly local policy: a handle grasp (the top-down grasp of `ScriptedLocalPolicy`
    aimed at the perceived handle, `nut_pose`) and a place around a peg: carry the nut's
    centre (TCP + its grasp-time offset in the hand frame, `obs["nut_centre_held"]`) over the
    peg's top-face centre, lower it until its centre is `depth` m below the peg's top while
    correcting xy, open, rise. From estimated poses only."""

    def __init__(self, grasp, max_delta: float = 0.05, align: float = 0.006,
                 depth: float = 0.1, release_steps: int = 5, close_above: float = 0.05,
                 stall: float = 0.002, around: float = 0.03):  # fmt: skip
        """`close_above`: the fingers start closing this far (m) above the grasp goal and
        the hand keeps descending while they close (robosuite's gripper needs ~10 steps).
        `stall`, `around`: the lowering also releases once the nut descends less than
        `stall` m in a step while its centre is at least `around` m below the peg's top."""
        self.grasp, self.max_delta, self.align = grasp, max_delta, align
        self.depth, self.release_steps, self.close_above = depth, release_steps, close_above
        self.stall, self.around = stall, around

    def reset(self, condition: str) -> None:
        self.condition, self.phase, self.count, self.last_z = condition, "align", 0, None
        self.grasp.reset(condition)

    def _toward(self, d):
        n = float(np.linalg.norm(d))
        return d if n <= self.max_delta else d * self.max_delta / n

    def __call__(self, obs: dict):
        if self.condition == "grasp":  # on the handle: its point, its points
            h = obs["nut_handle"]
            o = dict(obs, object_pos=np.array([h[0], h[1], h[2] + 0.002]),
                     object_points=obs["nut_handle_points"])  # fmt: skip
            g = self.grasp
            dpos, grip = g(o)
            tcp = obs["tcp"]
            if g.phase != "approach" or (g.descending and tcp[2] - g.goal[2] < self.close_above):
                grip = 0.0  # close while descending the last few cm
            if g.phase == "close" and tcp[2] > g.goal[2] + 0.003:
                dpos = self._toward(g.goal - tcp)
            return dpos, grip
        if self.condition != "place":
            raise ValueError(f"condition: nut policy has no {self.condition!r} behaviour")
        centre, peg, top = obs["nut_centre_held"], obs["peg_xy"], obs["peg_top"]
        err = np.array([peg[0] - centre[0], peg[1] - centre[1], 0.0])
        if self.phase == "align":
            # above the peg's top first (the nut's underside clears it by 2 cm)
            err[2] = max(0.0, top + 0.03 - centre[2])
            if np.linalg.norm(err[:2]) < self.align and err[2] < 0.01:
                self.phase = "lower"
            return self._toward(err), 0.0
        if self.phase == "lower":
            err[2] = top - self.depth - centre[2]
            # around the peg the nut may come to rest above the goal depth (on the table or
            # the fingertips on it): it stalled (< `stall` m since the last step) => release
            last, self.last_z = self.last_z, float(centre[2])
            stalled = last is not None and last - centre[2] < self.stall
            if err[2] > -0.005 or (stalled and centre[2] < top - self.around):
                self.phase = "release"
            # around the peg: open while still lowering (robosuite's fingers take ~5 steps
            # to let go of the handle, the nut drops the rest of the way around the peg)
            return self._toward(err), (0.04 if centre[2] < top - self.around else 0.0)
        self.count += 1
        up = np.array([0.0, 0.0, 0.02])
        return (np.zeros(3) if self.count < self.release_steps else up), 0.04


class DoorPolicy:
    """Door local policy (robosuite's lever-latched door): side grasp of the lever at
    `reach` m from its axis (hand pointing at the panel, `_door_grasp_rot`), turn it `turn` rad
    about the latch axis, free end down (or up when `obs["turn_sense"]` is -1: the latch
    joint turns either way, +-1.57 rad), the TCP on the circle about the axis and the hand
    turning with the lever, then pull the door open about its hinge (TCP swung about the hinge, the hand
    turning with the door) until its perceived angle `obs["door_angle"]` reaches `pull` rad. Returns (TCP delta [3] m, gripper
    opening m, TCP rotation [3, 3]). From the door geometry estimated at the stage start
    (`door_pose`: the arm hides the lever as it arrives) and the TCP."""

    def __init__(self, max_delta: float = 0.05, reach: float = 0.1, turn: float = 1.45,
                 pull: float = 0.5, d_turn: float = 0.25, d_pull: float = 0.12,
                 follow: float = 0.03, close_at: float = 0.02, close_steps: int = 4, until_closed: int = 12):  # fmt: skip
        """`d_turn`: angle (rad) the turn's target advances per step, only while the TCP is
        within `follow` m of it (the OSC lags: a target far ahead would cut across the
        circle); `d_pull`: the pull's target is the TCP swung this far about the hinge."""
        self.max_delta, self.reach, self.turn, self.pull = max_delta, reach, turn, pull
        self.d_turn, self.d_pull, self.follow = d_turn, d_pull, follow
        self.close_steps, self.until_closed, self.close_at = close_steps, until_closed, close_at

    def reset(self, condition: str) -> None:
        self.condition, self.phase, self.count = condition, "approach", 0
        self.angle, self.last_opening, self.r = 0.0, None, None

    def _toward(self, d):
        n = float(np.linalg.norm(d))
        return d if n <= self.max_delta else d * self.max_delta / n

    def __call__(self, obs: dict):
        if self.condition != "grasp":
            raise ValueError(f"condition: door policy has no {self.condition!r} behaviour")
        door, tcp, rot0 = obs["door"], obs["tcp"], obs["grasp_rot"]
        axis, n, u = door["axis"], door["n"], door["u"]
        lever = float(obs.get("turn_sense", 1.0))  # 1: the lever's free end down, -1: up
        if self.phase == "approach":  # in front of the lever, then in along -n
            goal = axis + self.reach * u
            along = float((tcp - goal) @ n)
            if np.linalg.norm(tcp - goal - along * n) > 0.01:
                goal = goal + max(along, 0.0) * n
            elif np.linalg.norm(goal - tcp) < 0.012:
                self.phase = "close"
            # the fingers start closing the last `close_at` m in (the gripper is slow)
            grip = 0.0 if np.linalg.norm(goal - tcp) < self.close_at else 0.04
            return self._toward(goal - tcp), grip, rot0
        if self.phase == "close":
            self.count += 1
            o, last = obs["opening"], self.last_opening
            self.last_opening = o
            still = last is not None and last - o < 5e-4
            if self.count >= self.close_steps and (still or self.count >= self.until_closed):
                self.phase, self.r = "turn", tcp - axis  # the grasp as it closed
            return np.zeros(3), 0.0, rot0
        if self.phase == "turn":  # free end down: about n, u turns towards -z (sense 1)
            if np.linalg.norm(axis + rot_axis(n, -lever * self.angle) @ self.r - tcp) < self.follow:
                if self.angle >= self.turn:
                    self.phase, self.angle = "pull", 0.0
                else:
                    self.angle = min(self.angle + self.d_turn, self.turn)
            if self.phase == "turn":
                turn = rot_axis(n, -lever * self.angle)
                return self._toward(axis + turn @ self.r - tcp), 0.0, turn @ rot0
        # pull: about the vertical hinge, from where the hand is (the lever turns on in the
        # grasp after the turn, and slips), the sense that moves the handle along +n; the
        # hand turns with the door (its perceived angle)
        turn = rot_axis(n, -lever * self.turn)
        hinge = np.array([door["hinge"][0], door["hinge"][1], tcp[2]])
        sense = 1.0 if np.cross([0.0, 0.0, 1.0], tcp - hinge) @ n > 0 else -1.0
        self.angle = float(obs.get("door_angle", 0.0))
        swing = rot_axis([0.0, 0.0, 1.0], sense * self.angle)
        if self.angle >= self.pull:
            return np.zeros(3), 0.0, swing @ turn @ rot0
        goal = hinge + rot_axis([0.0, 0.0, 1.0], sense * self.d_pull) @ (tcp - hinge)
        return self._toward(goal - tcp), 0.0, swing @ turn @ rot0


class RobosuiteScene:
    """A robosuite task behind the peer bridge, with TabletopScene's interface (base frame)."""

    def __init__(self, task: str, seed: int = 0, cfg: RobosuiteSceneConfig = RobosuiteSceneConfig(),
                 video: tuple[int, int] | None = None, stderr=None):  # fmt: skip
        from genjax.deploy.peers import PeerEnv
        from genjax.planning.collision import default_kinematics

        if task not in TASKS:
            raise ValueError(f"task: robosuite:{task} has no PSL mapping (known: {sorted(TASKS)})")
        self.spec, self.cfg = TASKS[task], cfg
        self.PLAN = self.spec.plan
        self.OBJECTS = self.spec.objects
        self.REGIONS = tuple(self.spec.regions)
        # bins: the held object (up to ~0.1 m tall below the TCP) must clear the bin walls;
        # pegs: the held nut's underside ~6 cm over the peg's top
        self.OFFSETS = {"place": (0.0, 0.0, 0.2)} if self.REGIONS else {}
        if self.spec.pegs:  # pre-grasp TCP ~6 cm over the nut (the fingers clear its cloud)
            self.OFFSETS = {"place": (0.0, 0.0, 0.12), "grasp": (0.0, 0.0, 0.07)}
        self.nut_grip: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.nut_handle: np.ndarray | None = None
        self._nut_fit: tuple | None = None  # (frames, label, fit_nut_pose's result): `_fit_nut`
        self.nut_calib: list[np.ndarray] = []  # held-nut offsets measured during a place
        psl = {"cameras": list(cfg.cameras), "size": list(cfg.image)}
        if self.spec.success_objects:
            psl["success_objects"] = list(self.spec.success_objects)
        self.env = PeerEnv("robosuite", self.spec.env, seed=seed, render=video, stderr=stderr,
                           options={"psl": psl})  # fmt: skip
        info, _ = self.env.call("psl_scene")
        self.info = info
        self.w2b = base_transform(info["base_pos"], info["base_rot"])
        table = to_base(self.w2b, [0.0, 0.0, info["table_top"]])[2]
        self.segmenter = RobosuiteSegmenter(info["bodies"], info["robot_bodies"], self.OBJECTS,
                                            rings=tuple(self.spec.nuts))  # fmt: skip
        kin = default_kinematics()
        self.kinematics = dataclasses.replace(kin, tcp_pos=np.array(ROBOSUITE_TCP_IN_HAND))
        self.cloud = P.CloudConfig(workspace_low=(0.0, -0.75, table - 0.03),
                                   workspace_high=(1.1, 0.75, table + 0.9))  # fmt: skip
        # a door's pre-grasp is in front of its lever (`stage_shift`), not above it; tall
        # objects (cereal, milk): the reach arrives 4 cm higher and descends vertically onto
        # the pre-grasp (a reach sweeping in 4 cm over the top knocked the light cereal box
        # over in 6 of 50 episodes)
        self.seq_cfg = SequencerConfig(cloud=self.cloud, held_clear=0.02,
                                       grasp_clearance=None if self.spec.door else 0.04,
                                       grasp_approach=0.04,
                                       ik_fallback=cfg.ik_fallback)  # fmt: skip
        if self.spec.door:
            self.OFFSETS = {"grasp": (0.0, 0.0, 0.0)}
            # the sideways pre-grasp is a longer query: RRTConnect hit its 10 s cap on the
            # shared 2-core machine (load ~9) in one of 3 episodes
            expert = dataclasses.replace(self.seq_cfg.expert, time_limit=30.0)
            self.seq_cfg = dataclasses.replace(self.seq_cfg, expert=expert)
        self.video = video
        self.video_frames: list[np.ndarray] = []
        self.record = False
        self._state: dict = {}
        self.down_rot: np.ndarray | None = None
        self.hold_rot: np.ndarray | None = None
        self._rot_alts: list[np.ndarray] = []  # `stage_rot_alternatives`
        self.gripper = 0.04
        self._ik = None
        self._q_start = np.zeros(7)  # the episode's start joints (`ik_seeds`; set by reset)
        self.door_est: dict | None = None  # door geometry at the stage start (`door_pose`)
        self.door_rot0: np.ndarray | None = None
        self.door_turn_sense = 1.0  # `_door_grasp_rot`'s choice (the DoorPolicy's turn sense)
        #: learned skills: the `psl_wrist` request (`wrist_request`; None: no wrist camera)
        self.wrist: dict | None = None
        self.wrist_s: list[float] = []  # seconds per wrist render round trip
        self._grasped: str | None = None  # target of the last grasp stage (a place's object)
        self._grasped_tall = False  # ... and whether it hangs from its top (`cfg.tall_held`)
        self.grasp_xy: np.ndarray | None = None  # a plain grasp's stage-start `top_centre`
        self.grasp_top: float | None = None  # ... and its cloud's top at the stage start (m)
        self.grasp_low: float | None = None  # ... and the TCP's lowest z in the stage (m)

    # --------------------------------------------------------------- state
    def _set_state(self, hdr: dict) -> None:
        self._state = hdr
        if self.record and self.video:
            self.video_frames.append(self.env.render())

    def reset(self, seed: int = 0) -> None:
        self.env.reset(seed)
        if self.spec.nuts:  # NutAssembly drops its nuts from 2 cm: let them land first
            for _ in range(self.cfg.nut_settle):
                self.env.step(np.zeros(self.env.action_size))
        self.gripper = 0.04
        self.nut_grip, self.nut_handle, self.nut_calib = {}, None, []
        self._grasped_tall = False
        self.segmenter.boxes = {}
        frames = self.frames()
        self._q_start = self.q.copy()  # `ik_seeds`
        for label, (_, signs) in self.spec.regions.items():  # static bins: once per episode
            pts = P.clean_cloud(np.concatenate([f.points(np.isin(f.body_ids,
                                self.segmenter.ids[label])) for f in frames]), self.cloud)  # fmt: skip
            self.segmenter.boxes[label] = quadrant_box(pts, signs)
        if self.down_rot is None:  # the top-down TCP rotation robosuite starts in
            self.down_rot = self.hand_pose()[1]
        self.hold_rot = self.down_rot

    def stage_rot(self, step, frames) -> np.ndarray:
        """TCP rotation of a stage (sequencing target and held by the local steps): for a
        grasp the top-down rotation turned about z to close across the object's narrowest
        top extent (`grasp_yaw`); later stages keep the grasp's rotation."""
        nuts = self.spec.nuts
        self._rot_alts = []
        if step.condition == "grasp":
            self._grasped, self.grasp_xy, self._grasped_tall = step.target, None, False
            self.grasp_top = self.grasp_low = None
        if self.spec.door and step.target == self.spec.door[0]:
            handle, panel = (P.object_cloud(frames, self.segmenter, lab, self.cloud)
                             for lab in self.spec.door)  # fmt: skip
            if len(handle) and len(panel) >= 10:
                self.door_est = door_pose(handle, panel)
                self.hold_rot = self.door_rot0 = self._door_grasp_rot(self.door_est)
        elif step.condition == "grasp":
            pts = P.object_cloud(frames, self.segmenter, step.target, self.cloud)
            if len(pts) and step.target in nuts:
                # fingers close across the handle; the nut's centre and handle direction are
                # kept in the grasp's TCP frame (for the place)
                centre, d, h = self._fit_nut(frames, step.target, pts)
                c0 = self.down_rot[:2, 1]
                yaw = wrap(yaw_of([-d[1], d[0]]) - yaw_of(c0), np.pi)
                self.hold_rot = rot_z(yaw) @ self.down_rot
                off = np.array([centre[0] - h[0], centre[1] - h[1], 0.0])
                self.nut_grip[step.target] = (self.hold_rot.T @ off, self.hold_rot.T @ d)
            elif len(pts):
                self._grasped_tall = float(np.ptp(pts[:, 2])) > self.cfg.tall_held
                self.grasp_xy = top_centre(pts)  # the arm elsewhere: the top face in view
                self.grasp_top = float(pts[:, 2].max())
                yaw = grasp_yaw(pts, self.down_rot[:, 1])
                self.hold_rot = rot_z(yaw) @ self.down_rot
                self._rot_alts = [rot_z(y) @ self.down_rot
                                  for y in grasp_yaw_alternatives(pts, self.down_rot[:, 1], yaw)]  # fmt: skip
        elif step.condition == "place" and step.target in self.spec.pegs and self._held_nut():
            pts = P.object_cloud(frames, self.segmenter, step.target, self.cloud)
            if len(pts):
                self.hold_rot = self._place_rot(self._held_nut(), pts)
        elif step.condition == "place":  # a held object over a region: any yaw will do
            self._rot_alts = region_place_turns(self.hold_rot)
        return self.hold_rot

    def stage_rot_alternatives(self, step) -> list[np.ndarray]:
        """Rotations the sequencer may plan to instead of `stage_rot`'s when its goal is
        blocked (computed by `stage_rot`, called first): a plain top-down grasp's other
        finger yaws (`grasp_yaw_alternatives`), a region place's turns about z in 15 degree
        steps up to 90 (smallest first; more would wind the wrist up for the next grasp);
        none for nuts (their handle fixes the yaw) and the door."""
        return list(self._rot_alts)

    def use_stage_rot(self, rot) -> None:
        """The sequencer planned to alternative `rot` [3, 3]: the stage holds it."""
        self.hold_rot = np.asarray(rot, float)

    def _place_rot(self, label: str, peg_points: np.ndarray) -> np.ndarray:
        """TCP rotation that carries the held nut over the peg: the first of `place_turns`
        with an IK solution from the current joints."""
        off, d = self.nut_grip[label]
        xy, _ = peg_top(peg_points)
        z = float(peg_points.mean(0)[2]) + self.OFFSETS["place"][2]
        cands = place_turns(self.hold_rot, off, d, self.spec.nuts[label][2], xy, z)
        for rot, tcp in cands:
            if self._ik_error(tcp, rot) <= self.seq_cfg.ik_tolerance:
                return rot
        return cands[0][0]

    def _door_grasp_rot(self, door: dict) -> np.ndarray:
        """Side grasp of a door lever: the hand points at the panel (-n), fingers closing
        vertically across the lever's height (a top-down hand, ~0.2 m long along its
        fingers' axis, would reach into the panel 0.1 m behind the lever); the turn is then
        a wrist roll. Sets `door_turn_sense` (the `DoorPolicy` turn: 1 free end down, -1 up).
        Of fingers-axis up / down and the two senses, one whose pre-grasp, grasp and 1.45 rad
        turned poses our IK reaches from the current joints and whose wrist (joint 7, the roll about
        the approach axis) can make the turn from the grasp's IK solution with
        `DOOR_WRIST_MARGIN` rad to spare (IK solves each pose on its own, but the hand turns
        the lever continuously: Door seed 3, the wrist at 1.97 rad reached its limit 2.90
        mid-turn, the hand stuck with the door at 0.26 of 0.3 rad); end down first, then the
        smallest IK error."""
        n = door["n"]
        pol = DoorPolicy()
        g = door["axis"] + pol.reach * door["u"]
        lo, hi = float(self.kinematics.lower[6]), float(self.kinematics.upper[6])
        tol = self.seq_cfg.ik_tolerance
        best = None
        for up in (1.0, -1.0):
            y = np.array([0.0, 0.0, up])
            rot = np.stack([np.cross(y, -n), y, -n], 1)
            q_g, err_g = self._ik_solve(g, rot)
            # and the pre-grasp the sequencer reaches first (`stage_shift`)
            err_g = max(err_g, self._ik_error(g + self.cfg.door_standoff * n, rot))
            for sense in (1.0, -1.0):
                turn = rot_axis(n, -sense * pol.turn)
                err_t = self._ik_error(door["axis"] + turn @ (g - door["axis"]), turn @ rot)
                # the turn as a roll about the hand's own z (the approach axis): joint 7's travel
                rel = rot.T @ turn @ rot
                q7 = float(q_g[6]) + float(np.arctan2(rel[1, 0], rel[0, 0]))
                bad = (max(err_g, err_t) > tol
                       or not lo + DOOR_WRIST_MARGIN <= q7 <= hi - DOOR_WRIST_MARGIN)  # fmt: skip
                cand = ((bad, sense != 1.0, err_g + err_t), sense, rot)
                best = cand if best is None or cand[0] < best[0] else best
        self.door_turn_sense = best[1]
        return best[2]

    @property
    def ik_seeds(self) -> tuple[np.ndarray, ...]:
        """Joints the sequencer's IK restarts from when it misses from the current ones: the
        episode's start joints (robosuite's home; after a turned place the wrist can sit
        against its limit, a local minimum for the next grasp's IK)."""
        return (self._q_start,)

    def _ik_error(self, pos, rot) -> float:
        """Final error (m + rad) of our IK to a TCP pose: from the current joints, else the
        smallest from `ik_seeds` (the sequencer's restarts)."""
        return self._ik_solve(pos, rot)[1]

    def _ik_solve(self, pos, rot) -> tuple[np.ndarray, float]:
        """(joints [7], final error m + rad) of `_ik_error`'s IK."""
        if self._ik is None:
            import functools

            import jax

            self._ik = jax.jit(functools.partial(self.kinematics.ik, iters=100))
        def ik(q0, p, r):
            q, err = self._ik(np.asarray(q0, np.float32), np.asarray(p, np.float32),
                              np.asarray(r, np.float32))  # fmt: skip
            return q, float(err)

        return solve_ik(ik, self.q, pos, rot, self.ik_seeds, self.seq_cfg.ik_tolerance)

    def _fit_nut(self, frames, label: str, points: np.ndarray):
        """`fit_nut_pose` of nut `label` from its cloud `points` in `frames`, fitted once per
        frames (`stage_rot` and `stage_shift` look at the same stage-start frames; a fit
        costs ~0.3-0.6 s here)."""
        f = self._nut_fit
        if f is None or f[0] is not frames or f[1] != label:
            f = self._nut_fit = (frames, label, fit_nut_pose(points, self.spec.nuts[label][2]))
        return f[2]

    def _held_nut(self) -> str | None:
        """The nut grasped last (its grasp offset is the latest one recorded)."""
        return next(reversed(self.nut_grip), None)

    def stage_shift(self, step, frames) -> np.ndarray | None:
        """TCP target shift (m) of a stage, after `stage_rot`: a nut grasp aims over the
        handle instead of the nut's mean; a place on a peg puts the held nut's centre (not
        the TCP) over the peg's top-face centre."""
        if self.spec.door and step.target == self.spec.door[0] and self.door_est:
            # pre-grasp: `door_standoff` m out from the lever along the panel normal
            pts = P.object_cloud(frames, self.segmenter, step.target, self.cloud)
            d = self.door_est
            g = d["axis"] + DoorPolicy().reach * d["u"] + self.cfg.door_standoff * d["n"]
            return g - pts.mean(0)
        if step.condition == "grasp" and step.target in self.spec.nuts:
            pts = P.object_cloud(frames, self.segmenter, step.target, self.cloud)
            if len(pts):
                _, _, h = self._fit_nut(frames, step.target, pts)
                self.nut_handle = h
                return np.array([*(h[:2] - pts.mean(0)[:2]), 0.0])
        if step.condition == "place" and step.target in self.spec.pegs and self._held_nut():
            pts = P.object_cloud(frames, self.segmenter, step.target, self.cloud)
            if len(pts):
                xy, top = peg_top(pts)
                self.peg_est = (xy, top)  # static peg: the arriving nut hides its top
                self.nut_calib = []
                off = self.hold_rot @ self.nut_grip[self._held_nut()][0]
                return np.array([*(xy - pts.mean(0)[:2] - off[:2]), 0.0])
        return None

    def extend_obs(self, step, obs: dict, frames) -> dict:
        """Nut and peg estimates for `NutPolicy` and the peg place check: the nut's
        handle point and handle points (grasp), its held centre from the TCP and the
        grasp-time offset, its cloud centre, the peg's top-face centre and top (place)."""
        nuts = self.spec.nuts
        out = dict(obs)
        door = self.spec.door and step.target == self.spec.door[0]
        plain = step.condition == "grasp" and step.target not in nuts and not door
        if plain and self.grasp_xy is not None:  # the top face's centre at the stage start
            out["object_pos"] = np.array([*self.grasp_xy, obs["object_pos"][2]])
        if plain and self.grasp_top is not None:
            pts, z = obs["object_points"], float(obs["tcp"][2])
            if self.grasp_low is None and len(pts):  # the stage's first look (its start):
                # the lift is measured from the higher of this top and the one seen with
                # the arm elsewhere (the hand over the object may hide its top)
                self.grasp_top = max(self.grasp_top, float(pts[:, 2].max()))
            self.grasp_low = z if self.grasp_low is None else min(self.grasp_low, z)
        if self.wrist is not None:  # learned skills: the raw wrist frame of the stage's object,
            # rendered when the policy asks (its scripted phases need none)
            label = self._grasped if step.condition == "place" else step.target
            out["wrist"] = functools.partial(self.wrist_frame, label)
            out["handle"] = bool(self.spec.door) and step.target == self.spec.door[0]
        if self.spec.door and step.target == self.spec.door[0]:
            out.update(door=self.door_est, grasp_rot=self.door_rot0, turn_sense=self.door_turn_sense)
            panel = P.object_cloud(frames, self.segmenter, self.spec.door[1], self.cloud)
            if len(panel) >= 10:
                out["door_angle"] = door_angle(panel, self.door_est["n"])
        if step.condition == "grasp" and step.target in nuts:
            # the handle as estimated for sequencing (the arm elsewhere): the nut does not
            # move before it is grasped, and the arriving hand occludes the handle
            h = self.nut_handle
            pts = obs["object_points"]
            near = pts[np.linalg.norm(pts[:, :2] - h[:2], axis=1) < 0.02]
            out.update(nut_handle=h, nut_handle_points=near if len(near) >= 3 else h[None])
        if step.condition == "place" and step.target in self.spec.pegs:
            label = self._held_nut()
            _, rot = obs["hand"]
            off, d = self.nut_grip[label]
            if len(obs["object_points"]):
                pts = obs["object_points"]
                out["nut_centre"] = nut_pose(pts, nuts[label][0])[0]
                c = held_nut_centre(pts, obs["tcp"], rot @ d, nuts[label][0])
                if c[2] > self.peg_est[1] + self.cfg.calib_above:
                    # clear of the peg the held nut's cloud is whole: its centre re-measures
                    # the offset (the nut turns and slides on its handle while carried)
                    self.nut_calib.append(rot.T @ np.array([*(c[:2] - obs["tcp"][:2]),
                                                            (rot @ off)[2]]))  # fmt: skip
            if self.nut_calib:
                off = np.mean(self.nut_calib, axis=0)
            out["nut_centre_held"] = obs["tcp"] + rot @ off
            out["peg_xy"], out["peg_top"] = self.peg_est
        return out

    def stage_done(self, step, obs: dict, start) -> bool | None:
        """A plain grasp: `plain_grasped` (lifted by its cloud's top, caged also when seen
        beside one pad only). A place on a peg: the nut's cloud centre within 3 cm (xy,
        robosuite's `on_peg` tolerance) of the peg's top-face centre and at least 3 cm below
        the peg's top (around it, not on it), released (fingers opened past
        `released_opening`). None: the pipeline's default checks."""
        from envs_mjx.core import stages as S

        if self.spec.door and step.target == self.spec.door[0]:
            return obs.get("door_angle", 0.0) >= self.cfg.door_open
        if step.condition == "grasp" and step.target in self.spec.nuts:
            return handle_grasped(start, obs["object_pos"], obs["object_points"], *obs["hand"],
                                  obs["opening"])  # fmt: skip
        if step.condition == "grasp" and self.grasp_low is not None:
            rise = float(obs["tcp"][2]) - self.grasp_low
            return plain_grasped(self.grasp_top, obs["object_points"], *obs["hand"],
                                 obs["opening"], rise)  # fmt: skip
        if step.condition == "place" and step.target in self.spec.pegs:
            if "nut_centre" not in obs:
                return False
            # released: the cage test cannot see a handle between the pads (`handle_grasped`),
            # so the fingers must have opened well past the handle's width
            released = obs["opening"] > self.cfg.released_opening
            on = S.PlaceCondition(xy_radius=0.03, z_above=(-0.2, -0.03))
            return (
                on(obs["nut_centre"], [*obs["peg_xy"], obs["peg_top"]], obs["peg_top"]) and released
            )
        return None

    @property
    def q(self) -> np.ndarray:
        """Arm joints [7] (rad), clipped to our kinematics' limits: robosuite's soft joint
        limits let the OSC push a joint (the wrist, after a turned place) a little past
        them, and a start state outside the limits is invalid to the planner."""
        k = self.kinematics
        return np.clip(np.asarray(self._state["q"], float), k.lower, k.upper)

    @property
    def finger_opening(self) -> float:
        g = self._state["gripper_q"]
        return float(g[0] - g[1]) / 2

    def hand_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return to_base(self.w2b, self._state["hand_pos"], self._state["hand_rot"])

    def tcp(self) -> np.ndarray:
        return to_base(self.w2b, self._state["eef_pos"])

    def frames(self) -> list[P.Frame]:
        hdr, a = self.env.call("psl_obs")
        self._state = hdr
        out = []
        for cam in self.cfg.cameras:
            out.append(P.Frame(a[f"{cam}_depth"].astype(np.float64), a[f"{cam}_k"],
                               self.w2b @ a[f"{cam}_ext"], a[f"{cam}_body"]))  # fmt: skip
        return out

    def wrist_frame(self, label: str | None) -> dict[str, np.ndarray]:
        """The learned skills' raw wrist frame (peer op `psl_wrist`, the request in
        `self.wrist`): z-depth `z` float32 [H, W] (m), `target` bool [H, W] (pixels of
        `label`'s bodies), arm joints `q` [7] (rad) and velocities `qd` [7] (rad/s).
        The camera is mounted on robosuite's `robot0_right_hand`, which is our hand frame
        (same chain: link7 + 0.1065 m, -45 deg about z; `test_our_kinematics_reproduce_
        robosuite_grip_site`), at our `wrist_cam` pose: the image equals the MJX student's
        up to the renderer (OpenGL here, ray casting there; both z-depth, row 0 = camera
        +y, column 0 = camera -x, pixel centres at half-integers)."""
        t0 = time.perf_counter()
        hdr, a = self.env.call("psl_wrist", **self.wrist)
        self.wrist_s.append(time.perf_counter() - t0)
        self._state = {k: v for k, v in hdr.items() if k != "qd"}
        ids = self.segmenter.ids[label] if label in self.segmenter.ids else np.zeros(0, np.int32)
        return {"z": a["wrist_depth"], "target": np.isin(a["wrist_body"], ids),
                "body": a["wrist_body"], "q": np.asarray(hdr["q"], float),
                "qd": np.asarray(hdr["qd"], float)}  # fmt: skip

    def object_half(self, label: str, points: np.ndarray) -> float:
        """Half height (m) of a held object from its cloud's vertical extent."""
        return float(np.ptp(points[:, 2]) / 2) if len(points) else 0.02

    # --------------------------------------------------------------- control
    def track(self, path: np.ndarray) -> None:
        """Tracks a planned joint path [T, 7] in the peer; slower with a nut held by its
        handle or a tall object by its top (a fast swing shakes it out of the fingers)."""
        closed = self.gripper < self.cfg.close_threshold
        held = closed and (self._held_nut() or self._grasped_tall)
        steps = self.cfg.held_track_steps if held else self.cfg.track_steps
        hdr, _ = self.env.call("psl_track", {"path": np.asarray(path, np.float64)},
                               resolution=self.cfg.track_resolution,
                               steps_per=steps, settle=self.cfg.track_settle,
                               settle_tol=self.cfg.track_settle_tol,
                               settle_max=self.cfg.track_settle_max,
                               gripper=-1.0 if self.gripper >= self.cfg.close_threshold else 1.0)  # fmt: skip
        self._set_state(hdr)

    def retreat(self, height: float, sequencer) -> None:
        """Start-state recovery: the TCP straight up `height` m (IK, rotation kept) by a
        tracked joint move; OSC rises stall with the arm stretched low over a peg (6
        commanded 3 cm rises moved the TCP 3 cm)."""
        up = self.tcp() + [0.0, 0.0, height]
        q_goal, err = sequencer.ik(self.q, up, self.hand_pose()[1])
        if err <= self.seq_cfg.ik_tolerance:
            self.track(np.stack([self.q, q_goal]))

    def move_tcp(self, dpos: np.ndarray, gripper: float, sequencer, rot=None) -> None:
        """One 20 Hz OSC_POSE step: TCP delta [3] (m, base frame = world axes rotated by the
        base), orientation held at `hold_rot` (`rot` [3, 3]: the new one to hold), gripper
        opening per finger (m)."""
        if rot is not None:
            self.hold_rot = np.asarray(rot, float)
        b2w = self.w2b[:3, :3].T
        _, rot = self.hand_pose()
        a = np.zeros(self.env.action_size)
        a[:3] = np.clip(self.cfg.action_gain * b2w @ np.asarray(dpos, float) / POS_SCALE, -1, 1)
        a[3:6] = np.clip(b2w @ orientation_error(self.hold_rot, rot) / ROT_SCALE, -1, 1)
        self.gripper = float(gripper)
        a[-1] = 1.0 if gripper < self.cfg.close_threshold else -1.0
        self.env.step(a)
        self._state = self.env.call("psl_obs", cameras=[])[0]
        if self.record and self.video:
            self.video_frames.append(self.env.render())

    def finish(self, sequencer, steps: int = 4) -> None:
        """After the last stage: the hand rises 3 cm per step with the gripper as it is
        (robosuite's PickPlace success requires the gripper away from the placed object);
        none for a task without `withdraw` (Door: the hand holds the opened door)."""
        if not self.spec.withdraw:
            return
        for _ in range(steps):
            self.move_tcp(np.array([0.0, 0.0, 0.03]), self.gripper, sequencer)

    def success(self) -> bool:
        """robosuite's own `_check_success()` on the true state."""
        return bool(self.env.call("psl_obs", cameras=[])[0]["success"])

    def close(self) -> None:
        self.env.close()


def stage_timeout(spec: RobosuiteTask, timeout: int | None = None) -> int:
    """Steps per stage of a task (`TASKS[name]`): `timeout` when given, else the task's own
    (`RobosuiteTask.stage_timeout`), else the default (25)."""
    from envs_mjx.core import stages as S

    return int(timeout or spec.stage_timeout or S.STAGE_TIMEOUT)


def pipeline(scene: RobosuiteScene, policy, backend: str = "cached", noise: float = 0.0,
             timeout: int | None = None):
    """The PSL pipeline `run` (`genjax psl --task robosuite:...`) steps `scene` with: the
    task's stage timeout (or `timeout`), start-state rises and goal rises."""
    from genjax.deploy.plan.pipeline import PSLPipeline

    timeout = stage_timeout(scene.spec, timeout)
    # nut tasks: after a place the open fingers straddle the peg (its top ~10 cm up)
    retreat = 5 if scene.spec.nuts else 3
    return PSLPipeline(scene, policy, backend=backend, noise=noise, retreat=retreat,
                       timeout=timeout, goal_rise=(0.02, 0.05), retreat_more=3)  # fmt: skip


def run(task: str, episodes: int, seed: int = 0, noise: float = 0.0, skills: str = "scripted",
        video: str | None = None, backend: str = "cached", log=None,
        camera_size: int = 0, missing_skills: str = "error",
        learned=None, timeout: int | None = None, ik_fallback: float = 0.0) -> dict:  # fmt: skip
    """`episodes` PSL episodes of robosuite:`task` (sequentially, one peer process); returns
    the JSON-able summary `genjax psl` prints. `camera_size` > 0: the global cameras render
    that many pixels square instead of `RobosuiteSceneConfig.image` (the stage checks' point
    counts were tuned at 128). `missing_skills` "scripted": stages whose skill has no student
    in `skills` run the scripted policy (`learned_skills.MixedLocalPolicy`; each episode's
    `stage_policies` says which ran). `learned`: a `learned_skills.LearnedSkillsConfig` for
    the students (default: its defaults). `timeout`: steps per stage (default: the task's).
    `ik_fallback`: `RobosuiteSceneConfig.ik_fallback`."""
    import time

    from genjax.deploy.replay import _VideoWriter

    loaded = None
    if skills != "scripted":  # learned: every skill the plan needs, loaded before the peer starts
        from genjax.deploy.plan import learned_skills as L

        need = L.task_skills(TASKS[task], backend)
        loaded = L.load_skills(skills, need, missing_skills)
    cfg = RobosuiteSceneConfig(ik_fallback=float(ik_fallback))
    if camera_size:
        cfg = dataclasses.replace(cfg, image=(int(camera_size), int(camera_size)))
    scene = RobosuiteScene(task, seed=seed, cfg=cfg, video=(240, 320) if video else None)
    try:
        if loaded is None:
            policy = scripted_policy(task)
            label = f"scripted (genjax.deploy.plan.robosuite_scene.scripted_policy({task!r}))"
        else:
            scene.wrist = L.wrist_request(loaded)
            students = L.LearnedLocalPolicy(loaded, L.student_kinematics(scene.kinematics),
                                            learned or L.LearnedSkillsConfig())  # fmt: skip
            policy = students
            label = f"learned ({skills}: {', '.join(loaded)})"
            rest = [s for s in need if s not in loaded]
            if rest:
                policy = L.MixedLocalPolicy(policy, scripted_policy(task))
                label += f" + scripted ({', '.join(rest)})"
        pipe = pipeline(scene, policy, backend, noise, timeout)
        reports, logs, stage_policies, t0 = [], [], [], time.perf_counter()
        for i in range(episodes):
            scene.record, scene.video_frames = bool(video) and i == 0, []
            n_log = len(getattr(policy, "log", ()))
            n_stage = len(getattr(policy, "stage_policies", ()))
            r = pipe.run_episode(seed + i)
            logs.append(list(getattr(policy, "log", ()))[n_log:])
            stage_policies.append(list(getattr(policy, "stage_policies", ()))[n_stage:])
            if scene.record:
                w = _VideoWriter(video, fps=20)
                for f in scene.video_frames:
                    w.add(f)
                w.close()
            reports.append(r)
            if log:
                log(f"episode {i}: success={r.success:d} stages={r.stages_completed}/{r.num_stages}"
                    f" reach={[s.reach_status for s in r.stages]} steps={[s.steps for s in r.stages]}")  # fmt: skip
        seconds = time.perf_counter() - t0
    finally:
        scene.close()
    out = {
        "task": f"robosuite:{task}", "episodes": episodes, "seed": seed, "noise_sigma": noise,
        "camera_size": list(cfg.image), "stage_timeout": pipe.timeout,
        "ik_fallback": cfg.ik_fallback,
        "local_policy": label,
        **({"learned_skills_config": dataclasses.asdict(students.cfg)} if loaded else {}),
        "success_rate": sum(r.success for r in reports) / len(reports),
        "avg_stages_completed": sum(int(r.stages_completed) for r in reports) / len(reports),
        "num_stages": reports[0].num_stages, "seconds": seconds,
        "episodes_per_minute": 60.0 * episodes / max(seconds, 1e-9),
        "episodes_detail": [{"success": bool(r.success), "stages_completed": int(r.stages_completed),
                             "reach": [s.reach_status for s in r.stages],
                             "steps": [s.steps for s in r.stages],
                             "stale_looks": [s.stale_looks for s in r.stages],
                             "lost": [s.lost for s in r.stages]} for r in reports],
    }  # fmt: skip
    if loaded is not None:  # per executed skill: student steps, first-frame mask, depth range
        from genjax.deploy.plan.learned_skills import stats_ms

        for d, lg, sp in zip(out["episodes_detail"], logs, stage_policies, strict=True):
            d["skills"] = lg
            if isinstance(policy, L.MixedLocalPolicy):
                d["stage_policies"] = sp
        out["per_step_ms"] = {"wrist_render": stats_ms(scene.wrist_s),
                              "student": stats_ms(policy.student_s)}  # fmt: skip
    return out
