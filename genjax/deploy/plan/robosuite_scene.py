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
object's narrowest top extent (`grasp_yaw`); nuts (handle grasps) are not solved by it; exported ManipGen skills are not wired here (`run(skills=...)`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from genjax.deploy.plan import perception as P
from genjax.deploy.plan.sequencing import SequencerConfig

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


def _pickplace(env: str, plan: str, objs: tuple[str, ...]) -> RobosuiteTask:
    objects = {_PP_LABEL[o]: (f"{o.capitalize()}_main",) for o in objs}
    bins = {b: o for b, o in _BINS.items() if o in objs}
    regions = {b: ("bin2", pickplace_quadrant(_PP_IDS[o])) for b, o in bins.items()}
    return RobosuiteTask(env, plan, {**objects, **{b: ("bin2",) for b in bins}}, regions)


TASKS: dict[str, RobosuiteTask] = {
    "Lift": RobosuiteTask("Lift", "RS-Lift", {"red cube": ("cube_main",)}),
    "PickPlaceCan": _pickplace("PickPlaceCan", "RS-PickPlaceCan", ("can",)),
    "PickPlaceBread": _pickplace("PickPlaceBread", "RS-PickPlaceBread", ("bread",)),
    "PickPlaceMilk": _pickplace("PickPlaceMilk", "RS-PickPlaceMilk", ("milk",)),
    "PickPlaceCereal": _pickplace("PickPlaceCereal", "RS-PickPlaceCereal", ("cereal",)),
    "NutAssemblyRound": RobosuiteTask(
        "NutAssemblyRound",
        "RS-NutAssemblyRound",
        {"silver nut": ("RoundNut_main",), "silver peg": ("peg2",)},
    ),  # fmt: skip
    "NutAssemblySquare": RobosuiteTask(
        "NutAssemblySquare",
        "RS-NutAssemblySquare",
        {"gold nut": ("SquareNut_main",), "gold peg": ("peg1",)},
    ),  # fmt: skip
    "Door": RobosuiteTask("Door", "RS-Door", {"door handle": ("Door_latch",)}),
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
    `Visual*` target markers and pixels of no geom (dropped from the obstacle cloud).
    Region labels additionally keep only pixels inside their box (base frame, xy)."""

    def __init__(self, bodies: list[str], robot_ids, labels: dict[str, tuple[str, ...]],
                 clean: bool = True):  # fmt: skip
        self.clean = clean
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
        return P.largest_component(mask) if self.clean and label != "robot" else mask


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


def grasp_yaw(points: np.ndarray, closing_dir, top: float = 0.02, tie: float = 0.004) -> float:
    """Yaw (rad, in [-pi/2, pi/2)) about z that turns the fingers' closing direction
    `closing_dir` [3] (hand y in the base frame) across the narrowest extent of the
    object's top `top` m of points [N, 3]; among yaws within `tie` m of the narrowest, the
    smallest |yaw| (a can keeps the sequencing yaw). 2 degree grid."""
    p = np.asarray(points, float)
    p = p[p[:, 2] >= p[:, 2].max() - top][:, :2]
    d0 = np.asarray(closing_dir, float)[:2]
    d0 = d0 / np.linalg.norm(d0)
    yaws = np.radians(np.arange(-90, 90, 2.0))
    dirs = np.stack([np.cos(yaws) * d0[0] - np.sin(yaws) * d0[1],
                     np.sin(yaws) * d0[0] + np.cos(yaws) * d0[1]], 1)  # fmt: skip
    proj = p @ dirs.T  # [N, Y]
    width = proj.max(0) - proj.min(0)
    ok = width <= width.min() + tie
    return float(yaws[ok][np.argmin(np.abs(yaws[ok]))])


@dataclasses.dataclass(frozen=True)
class RobosuiteSceneConfig:
    # front, top and from behind the robot: the visible-surface mean is less biased
    cameras: tuple[str, ...] = ("agentview", "birdview", "robot0_robotview")
    image: tuple[int, int] = (128, 128)  # height, width
    track_resolution: float = 0.04  # rad per tracked waypoint
    track_steps: int = 8  # physics steps (2 ms) per waypoint
    track_settle: int = 400  # physics steps at the goal (robosuite's arm armature is large)
    close_threshold: float = 0.02  # m per finger: a commanded opening below this closes
    action_gain: float = 1.5  # OSC lags: a unit action moves ~1/3 of 0.05 m in one step


def scripted_policy():
    """The scripted local policy tuned to robosuite's 20 Hz OSC and its slow gripper."""
    from genjax.deploy.plan.pipeline import ScriptedLocalPolicy

    return ScriptedLocalPolicy(max_delta=0.05, close_steps=4, until_closed=12, release_steps=5,
                               align_xy=0.01, latch=True, close_at=0.015,
                               max_depth=0.04)  # fmt: skip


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
        # bins: the held object (up to ~0.1 m tall below the TCP) must clear the bin walls
        self.OFFSETS = {"place": (0.0, 0.0, 0.2)} if self.REGIONS else {}
        psl = {"cameras": list(cfg.cameras), "size": list(cfg.image)}
        self.env = PeerEnv("robosuite", self.spec.env, seed=seed, render=video, stderr=stderr,
                           options={"psl": psl})  # fmt: skip
        info, _ = self.env.call("psl_scene")
        self.info = info
        self.w2b = base_transform(info["base_pos"], info["base_rot"])
        self.segmenter = RobosuiteSegmenter(info["bodies"], info["robot_bodies"], self.OBJECTS)
        kin = default_kinematics()
        self.kinematics = dataclasses.replace(kin, tcp_pos=np.array(ROBOSUITE_TCP_IN_HAND))
        table = to_base(self.w2b, [0.0, 0.0, info["table_top"]])[2]
        self.cloud = P.CloudConfig(workspace_low=(0.0, -0.75, table - 0.03),
                                   workspace_high=(1.1, 0.75, table + 0.9))  # fmt: skip
        self.seq_cfg = SequencerConfig(cloud=self.cloud, grasp_clearance=0.04)
        self.video = video
        self.video_frames: list[np.ndarray] = []
        self.record = False
        self._state: dict = {}
        self.down_rot: np.ndarray | None = None
        self.hold_rot: np.ndarray | None = None
        self.gripper = 0.04

    # --------------------------------------------------------------- state
    def _set_state(self, hdr: dict) -> None:
        self._state = hdr
        if self.record and self.video:
            self.video_frames.append(self.env.render())

    def reset(self, seed: int = 0) -> None:
        self.env.reset(seed)
        self.gripper = 0.04
        self.segmenter.boxes = {}
        frames = self.frames()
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
        if step.condition == "grasp":
            pts = P.object_cloud(frames, self.segmenter, step.target, self.cloud)
            if len(pts):
                yaw = grasp_yaw(pts, self.down_rot[:, 1])
                self.hold_rot = rot_z(yaw) @ self.down_rot
        return self.hold_rot

    @property
    def q(self) -> np.ndarray:
        return np.asarray(self._state["q"], float)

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

    def object_half(self, label: str, points: np.ndarray) -> float:
        """Half height (m) of a held object from its cloud's vertical extent."""
        return float(np.ptp(points[:, 2]) / 2) if len(points) else 0.02

    # --------------------------------------------------------------- control
    def track(self, path: np.ndarray) -> None:
        hdr, _ = self.env.call("psl_track", {"path": np.asarray(path, np.float64)},
                               resolution=self.cfg.track_resolution,
                               steps_per=self.cfg.track_steps, settle=self.cfg.track_settle,
                               gripper=-1.0 if self.gripper >= self.cfg.close_threshold else 1.0)  # fmt: skip
        self._set_state(hdr)

    def move_tcp(self, dpos: np.ndarray, gripper: float, sequencer) -> None:
        """One 20 Hz OSC_POSE step: TCP delta [3] (m, base frame = world axes rotated by the
        base), orientation held at `hold_rot`, gripper opening per finger (m)."""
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
        (robosuite's PickPlace success requires the gripper away from the placed object)."""
        for _ in range(steps):
            self.move_tcp(np.array([0.0, 0.0, 0.03]), self.gripper, sequencer)

    def success(self) -> bool:
        """robosuite's own `_check_success()` on the true state."""
        return bool(self.env.call("psl_obs", cameras=[])[0]["success"])

    def close(self) -> None:
        self.env.close()


def run(task: str, episodes: int, seed: int = 0, noise: float = 0.0, skills: str = "scripted",
        video: str | None = None, backend: str = "cached", log=None) -> dict:  # fmt: skip
    """`episodes` PSL episodes of robosuite:`task` (sequentially, one peer process); returns
    the JSON-able summary `genjax psl` prints."""
    import time

    from genjax.deploy.plan.pipeline import PSLPipeline
    from genjax.deploy.replay import _VideoWriter

    if skills != "scripted":
        raise NotImplementedError(
            "skills: only 'scripted' local policies run in robosuite here; exported ManipGen "
            "skills need their wrist-camera observation in the peer (not built)"
        )
    scene = RobosuiteScene(task, seed=seed, video=(240, 320) if video else None)
    try:
        pipe = PSLPipeline(scene, scripted_policy(), backend=backend, noise=noise, retreat=3)
        reports, t0 = [], time.perf_counter()
        for i in range(episodes):
            scene.record, scene.video_frames = bool(video) and i == 0, []
            r = pipe.run_episode(seed + i)
            if scene.record:
                w = _VideoWriter(video, fps=20)
                for f in scene.video_frames:
                    w.add(f)
                w.close()
            reports.append(r)
            if log:
                log(
                    f"episode {i}: success={r.success:d} stages={r.stages_completed}/{r.num_stages}"
                )
        seconds = time.perf_counter() - t0
    finally:
        scene.close()
    return {
        "task": f"robosuite:{task}", "episodes": episodes, "seed": seed, "noise_sigma": noise,
        "local_policy": "scripted (genjax.deploy.plan.robosuite_scene.scripted_policy)",
        "success_rate": sum(r.success for r in reports) / len(reports),
        "avg_stages_completed": sum(int(r.stages_completed) for r in reports) / len(reports),
        "num_stages": reports[0].num_stages, "seconds": seconds,
        "episodes_per_minute": 60.0 * episodes / max(seconds, 1e-9),
        "episodes_detail": [{"success": bool(r.success), "stages_completed": int(r.stages_completed),
                             "reach": [s.reach_status for s in r.stages],
                             "steps": [s.steps for s in r.stages]} for r in reports],
    }  # fmt: skip
