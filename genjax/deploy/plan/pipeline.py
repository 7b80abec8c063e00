"""The PSL pipeline on a CPU MuJoCo scene: plan -> per stage (sequence -> local policy until
the stage condition holds or the stage times out), reporting success and stages completed.

`TabletopScene` is our two-stage task ("the red cube goes onto the green plate"): the
normalised Panda on the ManipGen table-top (`envs_mjx.skills._tabletop.build_tabletop`), a
free cube, a static plate and two calibrated global cameras. The arm is torque-driven: joint
targets are tracked by a joint PD with gravity compensation; a local-policy action is a TCP
position delta (m, <= `max_delta` per step) and a gripper command, turned into joint targets
by IK. `ScriptedLocalPolicy` (top-down grasp / lower-and-release place) acts from the same
estimated poses the stage conditions use; a learned PSL or distilled ManipGen policy plugs in
through the same `LocalPolicy` call.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Protocol

import mujoco
import numpy as np

from envs_mjx.core import stages as S
from genjax.deploy.plan import perception as P
from genjax.deploy.plan.llm import plan_task
from genjax.deploy.plan.parser import ParsedPlan
from genjax.deploy.plan.sequencing import Sequencer, SequencerConfig

log = logging.getLogger("genjax.psl")

_KP = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
_KD = np.array([50.0, 50.0, 50.0, 20.0, 20.0, 20.0, 10.0])


def _look_at_quat(pos, target) -> list[float]:
    f = np.asarray(target, float) - np.asarray(pos, float)
    f /= np.linalg.norm(f)
    x = np.cross(f, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    z = -f
    y = np.cross(z, x)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.stack([x, y, z], 1).reshape(-1))
    return list(q)


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    cube_half: float = 0.02
    cube_xy: tuple[float, float] = (0.5, -0.12)
    plate_xy: tuple[float, float] = (0.5, 0.15)
    plate_half: tuple[float, float, float] = (0.06, 0.06, 0.005)
    xy_noise: float = 0.03  # uniform +- noise on both positions per episode (m)
    substeps: int = 25  # physics steps per local-policy step (2 ms each)
    cameras: tuple[tuple[str, tuple, tuple], ...] = (
        ("global_front", (1.35, 0.0, 0.75), (0.5, 0.0, 0.0)),
        ("global_side", (0.55, -0.85, 0.7), (0.5, 0.05, 0.0)),
    )
    image: tuple[int, int] = (128, 96)  # width, height


class TabletopScene:
    """CPU MuJoCo pick-place scene with global ray-cast RGB-D-segmentation cameras."""

    OBJECTS = {"red cube": ("cube",), "green plate": ("plate",)}

    def __init__(self, cfg: SceneConfig = SceneConfig()):
        from envs_mjx.robots.panda.model import ARM_JOINTS, MENAGERIE_HOME, TORQUE_LIMITS
        from envs_mjx.skills._tabletop import OBJECT, TABLE, build_tabletop, set_collision

        self.cfg = cfg

        def add(spec):
            wb = spec.worldbody
            b = wb.add_body(name="cube", pos=[*cfg.cube_xy, cfg.cube_half])
            b.add_freejoint(name="cube_joint")
            g = b.add_geom(name="cube_geom", type=mujoco.mjtGeom.mjGEOM_BOX,
                           size=[cfg.cube_half] * 3, rgba=[0.9, 0.1, 0.1, 1], density=500.0,
                           condim=4, friction=[1.0, 0.005, 0.0001])  # fmt: skip
            set_collision(g, OBJECT)
            p = wb.add_body(name="plate", pos=[*cfg.plate_xy, cfg.plate_half[2]], mocap=True)
            g = p.add_geom(name="plate_geom", type=mujoco.mjtGeom.mjGEOM_BOX,
                           size=list(cfg.plate_half), rgba=[0.1, 0.8, 0.2, 1])  # fmt: skip
            set_collision(g, TABLE)
            for name, pos, tgt in cfg.cameras:
                wb.add_camera(name=name, pos=list(pos), quat=_look_at_quat(pos, tgt), fovy=50.0)

        self.model, _ = build_tabletop(add, 0, 0.02, 0.05, 0, (0.05, 0.05, 0.05), 0.002, 20, 10)
        m = self.model
        self.data = mujoco.MjData(m)
        self.qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in ARM_JOINTS])
        self.dadr = np.array([m.jnt_dofadr[m.joint(j).id] for j in ARM_JOINTS])
        self.act_ids = np.array([m.actuator(f"torque_{j}").id for j in ARM_JOINTS])
        self.finger_act = m.actuator("fingers").id
        self.finger_q = m.jnt_qposadr[m.joint("finger_joint1").id]
        self.cube_q = m.jnt_qposadr[m.joint("cube_joint").id]
        self.plate_mocap = m.body_mocapid[m.body("plate").id]
        self.hand_id = m.body("hand").id
        self.tcp_site = m.site("gripper").id
        self.home = MENAGERIE_HOME.copy()
        self.torque_limits = TORQUE_LIMITS
        w, h = cfg.image
        self.cameras = [P.RayCamera(m, name, w, h) for name, _, _ in cfg.cameras]
        self.q_target = self.home.copy()
        self.gripper = 0.04

    # --------------------------------------------------------------- state
    def reset(self, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self.qadr] = self.home
        d.qpos[self.finger_q : self.finger_q + 2] = 0.04
        n = self.cfg.xy_noise
        cube = np.asarray(self.cfg.cube_xy) + rng.uniform(-n, n, 2)
        d.qpos[self.cube_q : self.cube_q + 7] = [*cube, self.cfg.cube_half, 1, 0, 0, 0]
        d.mocap_pos[self.plate_mocap] = [
            *(np.asarray(self.cfg.plate_xy) + rng.uniform(-n, n, 2)), self.cfg.plate_half[2]]  # fmt: skip
        self.q_target, self.gripper = self.home.copy(), 0.04
        mujoco.mj_forward(m, d)
        self.settle(100)

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos[self.qadr].copy()

    @property
    def ik_seeds(self) -> tuple[np.ndarray, ...]:
        """Joints the sequencer's IK restarts from when it misses from the current ones."""
        return (self.home,)

    @property
    def finger_opening(self) -> float:
        return float(self.data.qpos[self.finger_q])

    def hand_pose(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.data
        return d.xpos[self.hand_id].copy(), d.xmat[self.hand_id].reshape(3, 3).copy()

    def tcp(self) -> np.ndarray:
        return self.data.site_xpos[self.tcp_site].copy()

    def frames(self) -> list[P.Frame]:
        return [c.render(self.data) for c in self.cameras]

    def true_pos(self, label: str) -> np.ndarray:
        return self.data.xpos[self.model.body(self.OBJECTS[label][0]).id].copy()

    # --------------------------------------------------------------- control
    def _physics(self, n: int) -> None:
        m, d = self.model, self.data
        for _ in range(n):
            q, qd = d.qpos[self.qadr], d.qvel[self.dadr]
            tau = _KP * (self.q_target - q) - _KD * qd + d.qfrc_bias[self.dadr]
            d.ctrl[self.act_ids] = np.clip(tau, -self.torque_limits, self.torque_limits)
            d.ctrl[self.finger_act] = self.gripper
            mujoco.mj_step(m, d)

    def settle(self, n: int) -> None:
        self._physics(n)

    def track(self, path: np.ndarray, resolution: float = 0.04, steps_per: int = 8) -> None:
        """Follows a joint path [T, 7] (densified to `resolution` rad per waypoint)."""
        for a, b in zip(path[:-1], path[1:], strict=True):
            k = max(1, int(np.ceil(np.max(np.abs(b - a)) / resolution)))
            for t in np.arange(1, k + 1) / k:
                self.q_target = a + t * (b - a)
                self._physics(steps_per)
        self._physics(150)

    def act(self, q_target: np.ndarray, gripper: float) -> None:
        self.q_target, self.gripper = np.asarray(q_target, float), float(gripper)
        self._physics(self.cfg.substeps)

    def move_tcp(self, dpos: np.ndarray, gripper: float, sequencer: Sequencer) -> None:
        """One local-policy step: TCP position delta [3] (m) by IK to joint targets, gripper
        opening per finger (m)."""
        q, _ = sequencer.ik(self.q_target, self.tcp() + dpos, sequencer.down_rot)
        self.act(q, gripper)

    def object_half(self, label: str, points: np.ndarray) -> float:
        """Half height (m) of a held object, for placing it (the cube's known size here)."""
        return self.cfg.cube_half

    def success(self) -> bool:
        """True poses: cube resting on the plate (centre within the plate, bottom on its top)
        and released (fingers open wider than the cube)."""
        c = self.true_pos("red cube")
        p = self.data.mocap_pos[self.plate_mocap]
        h = self.cfg.plate_half
        on = np.all(np.abs(c[:2] - p[:2]) <= np.asarray(h[:2]))
        z_ok = abs(c[2] - (2 * h[2] + self.cfg.cube_half)) < 0.01
        return bool(on and z_ok and self.finger_opening > self.cfg.cube_half + 0.003)


def pose_noise(seed: int, stage: int, sigma: float) -> np.ndarray | None:
    """Target-position noise [3] (m) of one stage: N(0, sigma^2 I), reproducible per (seed,
    stage); None when sigma is 0 (thesis pose-noise ablation)."""
    if sigma <= 0:
        return None
    return np.random.default_rng([seed, stage, 7]).normal(0.0, sigma, 3)


class LocalPolicy(Protocol):
    """One stage's local controller: `reset(condition)` at stage start, then `__call__(obs)`
    -> (TCP position delta [3] m, gripper opening per finger m), optionally followed by the
    TCP rotation [3, 3] to hold (scenes whose `move_tcp` takes `rot`, e.g. robosuite's)."""

    def reset(self, condition: str) -> None: ...
    def __call__(self, obs: dict) -> tuple[np.ndarray, float]: ...


class ScriptedLocalPolicy:
    """Top-down grasp (descend onto the estimated centre, close, lift) and place (lower the
    held object onto the estimated region, open, retreat), from estimated poses only."""

    def __init__(self, max_delta: float = 0.03, close_steps: int = 3, lift: float = 0.08,
                 until_closed: int = 0, release_steps: int = 3,
                 align_xy: float = 0.0, latch: bool = False,
                 close_at: float = 0.008, max_depth: float | None = None,
                 close_above: float = 0.0, until_open: int = 0,
                 freed: float = 0.008, open_within: float = 0.0):  # fmt: skip
        """`until_closed` > 0: keep closing after `close_steps` until the fingers stop moving
        (< 0.5 mm per step), at most `until_closed` steps (grippers that close slowly,
        e.g. robosuite's Panda: ~8 steps of 20 Hz from open to closed). `align_xy` > 0: the
        grasp approach descends only once the TCP is within that xy distance (m). `latch`:
        the grasp goal freezes when the descent starts (the descending hand occludes the
        object, which drags a visible-surface mean down); the place goal at the first step.
        `close_at`: distance (m) to the grasp goal at which the fingers start closing;
        `max_depth`: the TCP goes at most this far (m) below the object's top (the palm
        stays above a tall object). `close_above` > 0: the fingers start closing while the
        hand is still descending, once it is that far (m) above the grasp goal (a gripper
        that lags, e.g. robosuite's: its fingers barely move for the first ~3 steps); those
        steps count toward `close_steps` / `until_closed`. `until_open` > 0: a release
        rises only once each finger has opened `freed` m beyond its opening at the release
        (at most `until_open` steps; robosuite's fingers pressed on an object start opening
        ~7 steps after the command, and a hand rising earlier carries a flat object up).
        `open_within` > 0: the fingers start opening once the held object is that close (m)
        to its place goal, still on the way in."""
        self.max_delta, self.close_steps, self.lift = max_delta, close_steps, lift
        self.until_closed, self.release_steps = until_closed, release_steps
        self.align_xy, self.latch, self.close_at = align_xy, latch, close_at
        self.max_depth, self.close_above = max_depth, close_above
        self.until_open, self.freed, self.open_within = until_open, freed, open_within

    def reset(self, condition: str) -> None:
        self.condition, self.phase, self.count = condition, "approach", 0
        self.last_opening, self.goal, self.descending = None, None, False

    def _toward(self, tcp, goal):
        d = np.asarray(goal) - tcp
        n = np.linalg.norm(d)
        return d if n <= self.max_delta else d * self.max_delta / n

    def _closed(self, obs: dict) -> bool:
        """Counts one closing step; True once the fingers are done closing: `close_steps`
        steps, and with `until_closed`, fingers that moved (> 2 mm) and then stopped
        (< 0.5 mm in a step), or `until_closed` steps."""
        self.count += 1
        o, last = obs["opening"], self.last_opening
        self.last_opening = o
        self.open0 = o if self.count == 1 else self.open0
        still = last is not None and last - o < 5e-4 and o < self.open0 - 0.002
        return self.count >= self.close_steps and (
            not self.until_closed or still or self.count >= self.until_closed
        )

    def __call__(self, obs: dict) -> tuple[np.ndarray, float]:
        tcp = obs["tcp"]
        if self.condition == "grasp":
            obj = obs["object_pos"]
            goal = np.array([obj[0], obj[1], obj[2] - 0.012])
            if self.max_depth is not None and len(obs["object_points"]):
                goal[2] = max(goal[2], float(obs["object_points"][:, 2].max()) - self.max_depth)
            if self.latch:  # follow the estimate until the descent starts, then freeze it
                self.goal = goal if self.goal is None or not self.descending else self.goal
                goal = self.goal
            if self.phase == "approach":
                if np.linalg.norm(goal - tcp) < self.close_at:
                    self.phase = "close"
                if self.align_xy and np.linalg.norm(goal[:2] - tcp[:2]) > self.align_xy:
                    goal = np.array([goal[0], goal[1], tcp[2]])  # align above, then descend
                else:
                    self.descending = True
                early = self.descending and tcp[2] - goal[2] < self.close_above
                if self.phase == "approach":
                    if not early or not self._closed(obs):  # closing on the way down
                        return self._toward(tcp, goal), 0.0 if early else 0.04
                    self.phase, self.lift_from = "lift", tcp.copy()
            if self.phase == "close":
                if not self._closed(obs):
                    return np.zeros(3), 0.0
                self.phase, self.lift_from = "lift", tcp.copy()
            return self._toward(tcp, self.lift_from + [0, 0, self.lift]), 0.0
        if self.condition == "place":
            tgt, obj = obs["target_pos"], obs["object_pos"]
            goal_obj = np.array([tgt[0], tgt[1], obs["target_top"] + obs["object_half"] + 0.01])
            if self.latch:  # the arm and the held object occlude the region as they arrive
                self.goal = goal_obj if self.goal is None else self.goal
                goal_obj = self.goal
            if self.phase == "approach":
                d = np.linalg.norm(goal_obj - obj)
                if d < (0.02 if self.latch else 0.01):
                    self.phase = "release"
                grip = 0.04 if d < self.open_within else 0.0  # opening on the way in
                return self._toward(tcp, tcp + (goal_obj - obj)), grip
            self.count += 1
            self.open0 = obs["opening"] if self.count == 1 else self.open0
            freed = obs["opening"] - self.open0 >= self.freed or self.count >= self.until_open
            stay = self.count < self.release_steps or (self.until_open and not freed)
            return (np.zeros(3) if stay else np.array([0, 0, 0.02])), 0.04
        raise ValueError(f"condition: scripted policy has no {self.condition!r} behaviour")


@dataclasses.dataclass(frozen=True)
class StageReport:
    target: str
    condition: str
    reach_status: str
    steps: int
    completed: bool
    #: looks at the stage's object or place target that fell back on its last sighting
    #: (`PSLPipeline._look`)
    stale_looks: int = 0
    #: the stage ended because its object was out of every view with no earlier sighting
    lost: bool = False


@dataclasses.dataclass(frozen=True)
class EpisodeReport:
    success: bool
    stages_completed: int
    num_stages: int
    stages: tuple[StageReport, ...]
    pruned: tuple = ()


class PSLPipeline:
    """plan -> (sequence -> local policy until condition or timeout) per stage."""

    def __init__(self, scene: TabletopScene, policy: LocalPolicy | None = None,
                 task: str = "tabletop-pick-place", backend: str = "cached",
                 timeout: int = S.STAGE_TIMEOUT, seq_cfg: SequencerConfig | None = None,
                 neural_mp: str | None = None, noise: float = 0.0,
                 retreat: int = 0, goal_rise: float | tuple[float, ...] = 0.0,
                 retreat_more: int = 0):  # fmt: skip
        """Any scene with TabletopScene's interface plugs in (`robosuite_scene.RobosuiteScene`
        brings its own `segmenter`, `kinematics`, `down_rot`, `regions`). `noise`: std (m) of
        the zero-mean Gaussian added to each stage's estimated target position before
        sequencing (the thesis pose-noise ablation). `retreat` > 0: when a stage's start
        state is in collision, that many 3 cm TCP rises at once (outside the stage's steps)
        and a replanning; `retreat_more`: then, while the start is still in collision, up to
        that many single 3 cm rises, each followed by a replanning. `goal_rise` > 0 (m, or
        a tuple of them, lowest first): when a stage's goal is in collision, a replanning
        with the TCP target that much higher (the next rise while still in collision)."""
        self.scene, self.timeout, self.noise = scene, timeout, float(noise)
        self.retreat = int(retreat)
        rises = goal_rise if isinstance(goal_rise, (tuple, list)) else (goal_rise,)
        self.goal_rise = tuple(float(r) for r in rises if r > 0)
        self.retreat_more = int(retreat_more)
        self.policy = policy or ScriptedLocalPolicy()
        self.plan: ParsedPlan = plan_task(
            getattr(scene, "PLAN", task), tuple(scene.OBJECTS), backend=backend
        )
        self.segmenter = getattr(scene, "segmenter", None) or P.SimSegmenter(
            scene.model, scene.OBJECTS
        )
        scene.reset(0)
        down = getattr(scene, "down_rot", None)
        if down is None:
            _, down = self._fk(scene.home)
        if seq_cfg is None:  # a scene may bring its own sequencer settings (its base frame)
            seq_cfg = getattr(scene, "seq_cfg", None) or SequencerConfig()
        self.sequencer = Sequencer(
            self.segmenter, seq_cfg, getattr(scene, "kinematics", None),
            down_rot=down, neural_mp=neural_mp,
        )  # fmt: skip
        self.sequencer.offsets.update(getattr(scene, "OFFSETS", {}))
        self.grasp, self.place = S.GraspCondition(), S.PlaceCondition()
        self.in_region = S.InRegionCondition()
        self.regions = tuple(getattr(scene, "REGIONS", ()))
        self.held: str | None = None
        #: per stage: label -> (points [N, 3], hand pose, carried) of its last sighting (the
        #: stage's object from before the reach on, a place target from after it)
        self._seen: dict[str, tuple] = {}
        self._stale = 0  # looks this stage that used `_seen`

    def _fk(self, q):
        from genjax.planning.collision import default_kinematics

        p, r = default_kinematics().fk(np.asarray(q, np.float32))
        return np.asarray(p), np.asarray(r)

    def _look(self, frames, label: str, hand) -> tuple[np.ndarray, np.ndarray]:
        """(mean [3], points [N, 3]) of `label` in `frames`. When no camera sees it (the
        arriving hand hides a small object below it from every global view: PickPlaceCanBread
        episode 42's can after an exact reach), its last sighting in this stage stands in:
        where it lay, or, for the held object (`self.held`), moved along with the hand since.
        A stale look of an object not held never rises (no grasp completes on it), and a
        carried one stays where the hand holds it. LookupError when the object was not seen
        in the stage at all."""
        try:
            pos, pts = self.sequencer.estimate(frames, label)
        except LookupError:
            if label not in self._seen:
                raise
            pts, (p0, r0), carried = self._seen[label]
            if carried:  # the hand's motion since: p' = R R0^T (p - p0) + p_hand
                pts = (pts - p0) @ r0 @ np.asarray(hand[1]).T + np.asarray(hand[0])
            self._stale += 1
            return pts.mean(0), pts
        self._seen[label] = (pts, hand, label == self.held)
        return pos, pts

    def _obs(self, frames, step) -> dict:
        sc = self.scene
        label = self.held if step.condition == "place" else step.target
        hand = sc.hand_pose()
        pos, pts = self._look(frames, label, hand)
        obs = dict(tcp=sc.tcp(), object_pos=pos, object_points=pts, hand=hand,
                   opening=sc.finger_opening, object_half=sc.object_half(label, pts))  # fmt: skip
        if step.condition == "place":
            # the arriving arm/object may hide the (static) target: its last sighting then
            tpos, tpts = self._look(frames, step.target, hand)
            obs.update(target_pos=tpos, target_top=float(tpts[:, 2].max()), target_points=tpts)
        if hasattr(sc, "extend_obs"):  # scene-specific estimates (e.g. a nut's handle)
            obs = sc.extend_obs(step, obs, frames)
        return obs

    def _done(self, step, obs, start) -> bool:
        if hasattr(self.scene, "stage_done"):  # a scene's own check (None: the default one)
            out = self.scene.stage_done(step, obs, start)
            if out is not None:
                return bool(out)
        caged = self.grasp.caged(obs["object_points"], *obs["hand"], obs["opening"])
        if step.condition == "grasp":
            return self.grasp(start, obs["object_pos"], obs["object_points"], *obs["hand"],
                              obs["opening"])  # fmt: skip
        if step.condition == "place":
            if step.target in self.regions:  # a container region: inside its box, released
                return self.in_region(obs["object_pos"], obs["target_points"]) and not caged
            bottom = obs["object_pos"][2] - obs["object_half"]
            pos = np.array([*obs["object_pos"][:2], bottom])
            return self.place(pos, obs["target_pos"], obs["target_top"]) and not caged
        raise ValueError(f"condition: no CPU check wired for {step.condition!r}")

    def run_episode(self, seed: int = 0) -> EpisodeReport:
        sc = self.scene
        sc.reset(seed)
        self.held, reports = None, []
        for i, step in enumerate(self.plan.steps):
            frames = sc.frames()
            hand = sc.hand_pose()
            self._seen, self._stale = {}, 0
            try:  # the stage's object as seen before the reach (`_look`'s fallback)
                self._look(frames, self.held if step.condition == "place" else step.target, hand)
            except LookupError:
                pass  # out of view now: the reach below reports it
            noise = pose_noise(seed, i, self.noise)
            # a scene may choose the stage's TCP rotation (e.g. a yawed top-down grasp)
            rot = sc.stage_rot(step, frames) if hasattr(sc, "stage_rot") else None
            # ... and shift the stage's TCP target (e.g. over a nut's handle, not its centre)
            shift = sc.stage_shift(step, frames) if hasattr(sc, "stage_shift") else None
            # ... and offer other rotations when that one's goal is blocked (a grasp's other
            # finger yaws between neighbours); the scene then holds the one planned to
            alts = sc.stage_rot_alternatives(step) if hasattr(sc, "stage_rot_alternatives") else ()

            def reach_from(frames, hand, shift=shift, step=step, noise=noise, rot=rot, alts=alts):
                return self.sequencer.reach(frames, sc.q, step.target, step.condition,
                                            held=self.held, hand_pose=hand, target_noise=noise,
                                            target_rot=rot, target_shift=shift,
                                            target_rot_alternatives=alts,
                                            ik_seeds=getattr(sc, "ik_seeds", ()))  # fmt: skip

            try:
                reach = reach_from(frames, hand)
                # start-state recovery: a held object or the fingers graze the cloud after
                # the last stage (e.g. a flat object just off the floor, a can lifted beside
                # a tall box); rise `retreat` x 3 cm and replan, then up to `retreat_more`
                # further 3 cm rises, replanning after each
                rises = [self.retreat] + [1] * self.retreat_more if self.retreat else []
                for n in rises:
                    if reach.status != "invalid start":
                        break
                    tcp0 = sc.tcp()
                    if hasattr(sc, "retreat"):  # a scene's own rise (e.g. a tracked joint move)
                        sc.retreat(0.03 * n, self.sequencer)
                    else:
                        for _ in range(n):
                            sc.move_tcp(np.array([0.0, 0.0, 0.03]), sc.gripper, self.sequencer)
                    if sc.tcp()[2] - tcp0[2] < 0.005:  # the arm cannot rise further
                        break
                    frames, hand = sc.frames(), sc.hand_pose()
                    reach = reach_from(frames, hand)
                for rise in self.goal_rise:  # lowest first: each cm up costs local steps
                    if reach.status != "invalid goal":
                        break
                    up = np.array([0.0, 0.0, rise])
                    reach = reach_from(frames, hand, up if shift is None else shift + up)
            except LookupError:  # the stage's (or the held) object is out of every view
                reports.append(StageReport(step.target, step.condition, "not visible", 0, False))
                break
            if reach.path is None:
                reports.append(StageReport(step.target, step.condition, reach.status, 0, False))
                break
            if rot is not None and reach.rot is not None and not np.allclose(reach.rot, rot):
                sc.use_stage_rot(reach.rot)  # an alternative rotation was planned to
            sc.track(reach.path)
            self.policy.reset(step.condition)
            clock, done, lost = S.StageClock(self.timeout), False, False
            try:
                start = self._obs(sc.frames(), step)["object_pos"]
            except LookupError:  # the stage's object is out of every view: the stage fails
                start, lost = None, True
            while not done and not lost:
                try:
                    obs = self._obs(sc.frames(), step)
                except LookupError:
                    lost = True
                    break
                if self._done(step, obs, start):
                    done = True
                    break
                if clock.tick():
                    break
                # (TCP delta, gripper) or, for a scene with orientation control, (.., rotation)
                act = self.policy(obs)
                sc.move_tcp(act[0], act[1], self.sequencer, *act[2:])
            if not done and not lost:  # a last look after the final action
                try:
                    done = self._done(step, self._obs(sc.frames(), step), start)
                except LookupError:
                    done = False
            reports.append(StageReport(step.target, step.condition, reach.status,
                                       clock.steps, done, self._stale, lost))  # fmt: skip
            log.info("PSL stage %s: %s", step, reports[-1])
            if not done:
                break
            self.held = step.target if step.condition == "grasp" else None
        n_done = sum(r.completed for r in reports)
        if n_done == len(self.plan.steps) and hasattr(sc, "finish"):
            sc.finish(self.sequencer)  # e.g. withdraw the hand before the task's own check
        return EpisodeReport(sc.success() and n_done == len(self.plan.steps), n_done,
                             len(self.plan.steps), tuple(reports), self.plan.pruned)  # fmt: skip
