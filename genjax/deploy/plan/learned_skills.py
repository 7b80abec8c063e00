"""Learned ManipGen local policies in PSL scenes: distilled wrist-depth students, deployed
zero-shot (thesis ch.6, "Local Policies": segment the target in the first frame, keep that
mask and first depth map, feed current depth + proprioception each step, run the skill for a
fixed, skill-specific duration, then open or close the gripper).

A skills folder holds one `genjax.imitation.dagger.export_student` directory per skill,
named by skill (`DIR/pick`, `DIR/place`, `DIR/grasp_handle`, `DIR/open`, `DIR/close`; a
`genjax distill` OUT directory, whose student is in `OUT/export`, also works). The stage
condition picks the skill (`skills_for`): grasp -> pick (a door handle: grasp_handle, then
open, as the Door stage must open the door), place -> place, open -> open, close -> close,
turn -> open (ManipGen has no turn skill; turning a latch or knob drives an articulated
joint towards its limit with the handle held, what open is trained on), push -> close (the
one skill that pushes: a held door/drawer shut).
A `genjax export` of a state-based PPO expert is refused: its observation is privileged
simulator state (object pose + mesh key-points, clutter and wall layout, reward terms) that
no robosuite camera gives.

Observation (`StudentObsBuilder`), the same as `envs_mjx.sensors.StudentObsWrapper` builds in
MJX: 84 x 84 wrist z-depth clamped to `far` (0.30 m) and divided by it, with one frame of
latency; the first frame's depth and target mask; the TCP pose relative to the first frame
and its velocity in that frame (`StudentObsWrapper._proprio` itself, fed the TCP state our
`PandaKinematics` gives for the scene's joints, as `StudentObsWrapper._tcp` does). The scene
only renders raw arrays (metres, body ids; robosuite: peer op `psl_wrist`).
Action: the student's `[dx, dtheta]` in [-1, 1] times the skill's own scales
(`pos_action_scale`, `rot_action_scale` of its env config: 0.05 m, 0.05 rad) is a TCP
translation (robot-base frame, as in MJX where world = base) and a base-frame rotation
applied to the current TCP rotation; the scene's `move_tcp` executes it.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from typing import Any

import numpy as np

from envs_mjx.core.config import ConfigError, field, validate
from envs_mjx.sensors.student import StudentObsWrapper

SKILLS = ("pick", "place", "grasp_handle", "open", "close")
#: stage condition -> skills run in order within the stage (module docstring)
CONDITION_SKILLS: dict[str, tuple[str, ...]] = {
    "grasp": ("pick",),
    "place": ("place",),
    "open": ("open",),
    "close": ("close",),
    "turn": ("open",),
    "push": ("close",),
}
HANDLE_GRASP = ("grasp_handle", "open")
#: our Panda's wrist camera (`envs_mjx.robots.panda.model`: `wrist_cam` in the hand body):
#: position (m) and orientation (wxyz: 180 deg about hand x, so the camera looks along hand
#: +z, the fingers' direction, image up = hand -y), vertical FOV (deg)
WRIST_MOUNT_POS = (0.05, 0.0, 0.03)
WRIST_MOUNT_QUAT = (0.0, 1.0, 0.0, 0.0)
WRIST_FOVY = 46.0
OPEN, CLOSED = 0.04, 0.0  # gripper opening per finger (m) commanded to the scene


def skills_for(condition: str, handle: bool = False) -> tuple[str, ...]:
    """Skills a stage of `condition` runs (`handle`: a grasp of a door/drawer handle)."""
    if condition == "grasp" and handle:
        return HANDLE_GRASP
    if condition not in CONDITION_SKILLS:
        raise ConfigError(f"condition: no learned skill for {condition!r}")
    return CONDITION_SKILLS[condition]


@dataclasses.dataclass(frozen=True)
class LearnedSkillsConfig:
    """Deployment of the students in a 20 Hz scene (steps are the scene's control steps)."""

    pick_steps: int = field(10, doc="student steps of pick before the scripted close + lift", low=1)
    grasp_handle_steps: int = field(12, doc="student steps of grasp_handle before the close", low=1)
    place_steps: int = field(8, doc="student steps of place before the scripted release", low=1)
    open_steps: int = field(0, doc="student steps of open (0 = until the stage ends)", low=0)
    close_steps: int = field(0, doc="student steps of close (0 = until the stage ends)", low=0)
    grip_steps: int = field(4, doc="scripted close: least steps before checking the fingers", low=1)
    until_closed: int = field(12, doc="scripted close: most steps (fingers still < 0.5 mm)", low=1)
    lift: float = field(0.08, doc="scripted lift after a pick (m)", low=0.0)
    release_steps: int = field(5, doc="scripted release: open-gripper steps before rising", low=1)
    rise: float = field(0.02, doc="TCP rise per step after a release (m)", low=0.0)
    max_delta: float = field(0.03, doc="largest scripted TCP move per step (m)", low=1e-4)
    motion_scale: float = field(
        1.0,
        doc="share of a student's commanded TCP step (translation and rotation) the scene "
        "executes per step. In MJX the action is an impedance-controller target: a held "
        "command moves the TCP 8-10 % of it per 60 Hz step, robosuite's OSC 26-39 % per 20 Hz "
        "step, so ~0.25 matches a student step to MJX's (benchmarks/tcp_response.py); "
        "1 sends the command as it is",
        low=1e-3,
    )


@dataclasses.dataclass(frozen=True)
class LoadedSkill:
    """One exported student: `policy(image [B, H, W, 3], proprio [B, 15]) -> action [B, 6]`
    in [-1, 1], its wrist camera and its action scales (m, rad per unit)."""

    name: str
    path: str
    policy: Any
    image_shape: tuple[int, int, int]
    camera: Any  # envs_mjx.sensors.camera.CameraConfig
    pos_scale: float
    rot_scale: float


def _student_dir(folder: str) -> str | None:
    for d in (folder, os.path.join(folder, "export")):
        if os.path.isfile(os.path.join(d, "student.json")):
            return d
    return None


def load_skill(root: str, skill: str) -> LoadedSkill:
    """The student of `skill` in skills folder `root` (one-line `ConfigError` otherwise)."""
    from envs_mjx import default_config
    from envs_mjx.sensors.camera import CameraConfig
    from envs_mjx.sensors.student import PROPRIO_SIZE
    from genjax.imitation.dagger import STUDENT_CONFIG, load_student

    folder = os.path.join(root, skill)
    if not os.path.isdir(folder):
        raise ConfigError(
            f"skills: no {skill!r} skill folder {folder} (one exported student per skill)"
        )
    d = _student_dir(folder)
    if d is None:
        if os.path.isfile(os.path.join(folder, "policy.json")) or os.path.isfile(
            os.path.join(folder, "config.json")
        ):
            raise ConfigError(
                f"skills: {folder} is a state-based PPO {skill!r} expert; its observation "
                "(object pose + mesh key-points, clutter/wall layout, reward terms) is "
                f"simulator state robosuite cannot give; distil it (genjax distill {skill}) "
                "and give the student export"
            )
        raise ConfigError(f"skills: {folder} holds no student export ({STUDENT_CONFIG})")
    with open(os.path.join(d, STUDENT_CONFIG)) as f:
        rec = json.load(f)
    meta = rec.get("metadata", {})
    if meta.get("skill", skill) != skill:
        raise ConfigError(f"skills: {d} is a {meta['skill']!r} student, not {skill!r}")
    if rec.get("action_size") != 6 or rec.get("proprio_size") != PROPRIO_SIZE:
        raise ConfigError(
            f"skills: {d} maps proprio [{rec.get('proprio_size')}] to action "
            f"[{rec.get('action_size')}]; the {skill!r} student takes [{PROPRIO_SIZE}] -> [6]"
        )
    cam = validate(CameraConfig(**meta["camera"])) if "camera" in meta else CameraConfig()
    shape = tuple(int(x) for x in rec["image_shape"])
    if shape != (cam.height, cam.width, 3):
        raise ConfigError(f"skills: {d} image {shape} is not its camera's {cam.height}x{cam.width}")
    env_cfg = default_config(skill)
    return LoadedSkill(skill, d, load_student(d), shape, cam,
                       float(env_cfg.pos_action_scale), float(env_cfg.rot_action_scale))  # fmt: skip


def load_skills(root: str, skills, missing: str = "error") -> dict[str, LoadedSkill]:
    """`load_skill` for each of `skills` (a missing folder names the skill). `missing`
    "scripted": skills without a folder in `root` are left out (their stages run the scene's
    scripted policy, `MixedLocalPolicy`); at least one must be there."""
    if not os.path.isdir(root):
        raise ConfigError(
            f"skills: {root} is not a directory ('scripted', or a folder of exported students)"
        )
    if missing not in ("error", "scripted"):
        raise ConfigError(f"missing_skills: {missing!r} (error or scripted)")
    names = list(dict.fromkeys(skills))
    if missing == "scripted":
        names = [s for s in names if os.path.isdir(os.path.join(root, s))]
        if not names:
            raise ConfigError(f"skills: {root} holds none of the skill folders {list(skills)}")
    return {s: load_skill(root, s) for s in names}


def task_skills(spec, backend: str = "cached") -> tuple[str, ...]:
    """Skills the plan of a `robosuite_scene.RobosuiteTask` needs, in first-use order (a
    grasp of its door handle: `HANDLE_GRASP`)."""
    from genjax.deploy.plan.llm import plan_task

    plan = plan_task(spec.plan, tuple(spec.objects), backend=backend)
    handle = spec.door[0] if spec.door else None
    out = [s for st in plan.steps for s in skills_for(st.condition, st.target == handle)]
    return tuple(dict.fromkeys(out))


def wrist_request(skills: dict[str, LoadedSkill]) -> dict:
    """The scene's wrist-camera request (peer op `psl_wrist`) for the loaded students: our
    mount and FOV, their image size, the robot hidden unless their camera renders it. All
    students must share one camera."""
    cams = {dataclasses.astuple(s.camera) for s in skills.values()}
    if len(cams) != 1:
        raise ConfigError(f"skills: the students disagree on the wrist camera ({sorted(cams)})")
    cam = next(iter(skills.values())).camera
    return {"mount_pos": list(WRIST_MOUNT_POS), "mount_quat": list(WRIST_MOUNT_QUAT),
            "fovy": WRIST_FOVY, "size": [cam.height, cam.width],
            "hide_robot": not cam.include_robot}  # fmt: skip


def student_kinematics(kinematics):
    """`kinematics` with our TCP (0.1 m along the hand z, `TCP_IN_HAND`): the students'
    proprioception is that TCP's motion (robosuite's grip site is 0.097 m)."""
    from envs_mjx.robots.panda.model import TCP_IN_HAND

    return dataclasses.replace(kinematics, tcp_pos=np.array(TCP_IN_HAND, float))


# ----------------------------------------------------------------------------- observation


def wrist_images(z: np.ndarray, target: np.ndarray, far: float) -> tuple[np.ndarray, np.ndarray]:
    """(depth float32 [H, W] in [0, 1], seg float32 [H, W]) from raw z-depth `z` [H, W] (m)
    and the target-object mask `target` [H, W] (bool): `envs_mjx.sensors.camera.render`'s
    arithmetic - depth = min(z, far) / far, seg = target where z < far."""
    z = np.asarray(z, np.float32)
    depth = (np.minimum(z, np.float32(far)) / np.float32(far)).astype(np.float32)
    seg = (np.asarray(target, bool) & (z < far)).astype(np.float32)
    return depth, seg


class _TcpShim:
    """Feeds a precomputed TCP state to `StudentObsWrapper._proprio` (its `_tcp(data)` reads
    (p, r, vel) from an mjx.Data; here `data` is that triple)."""

    _proprio = StudentObsWrapper._proprio

    def _tcp(self, tcp):
        return tcp


class StudentObsBuilder:
    """The student observation of one skill execution from raw wrist frames and joint
    states, step by step (call `reset` at the skill's start)."""

    def __init__(self, kinematics, camera):
        """`kinematics`: our `PandaKinematics` (TCP 0.1 m along the hand z: the TCP the
        students were trained with); `camera`: the student's `CameraConfig` (`far`)."""
        import jax

        self.kin, self.far = kinematics, float(camera.far)
        self._jac = jax.jit(kinematics.jacobian)
        self._shim = _TcpShim()
        self.reset()

    def reset(self) -> None:
        self.first: dict | None = None
        self._prev: np.ndarray | None = None

    def tcp(self, q, qd):
        """(p [3], r [3, 3], twist [6]) of the TCP: `StudentObsWrapper._tcp` on joints."""
        import jax.numpy as jnp

        p, r, jac = self._jac(jnp.asarray(q, jnp.float32))
        return p, r, jac @ jnp.asarray(qd, jnp.float32)

    def __call__(self, z, target, q, qd) -> dict[str, np.ndarray]:
        """{depth, depth0, seg0 float32 [H, W], proprio float32 [15]} after this frame (raw
        z-depth [H, W] m, target mask [H, W], arm joints q [7] rad, qd [7] rad/s)."""
        depth, seg = wrist_images(z, target, self.far)
        p, r, vel = self.tcp(q, qd)
        if self.first is None:
            self.first = {"depth0": depth, "seg0": seg, "p0": p, "r0": r}
        shown = depth if self._prev is None else self._prev  # one frame of latency
        self._prev = depth
        f = self.first
        proprio = self._shim._proprio((p, r, vel), f["p0"], f["r0"])
        return {"depth": shown, "depth0": f["depth0"], "seg0": f["seg0"],
                "proprio": np.asarray(proprio, np.float32)}  # fmt: skip


# ----------------------------------------------------------------------------- policy


def student_tcp_step(a, pos_scale: float, rot_scale: float, motion_scale: float, rot):
    """What the scene executes for a student action `a` [6] in [-1, 1]: the TCP translation
    [3] (m, base frame) and the new TCP rotation [3, 3] (`rot` turned by the base-frame
    axis-angle), both `motion_scale` of the command (`LearnedSkillsConfig.motion_scale`)."""
    from envs_mjx.robots.panda.kinematics import axis_angle_to_mat

    a = np.asarray(a, float)
    turn = np.asarray(axis_angle_to_mat(motion_scale * rot_scale * a[3:]), float)
    return motion_scale * pos_scale * a[:3], turn @ np.asarray(rot, float)


class LearnedLocalPolicy:
    """PSL `LocalPolicy` over exported students. Per stage it runs `skills_for(condition,
    handle)` in order: a skill's student for its `*_steps`, then its scripted gripper phase
    (pick: close until still, lift; grasp_handle: close; place: open, rise; open/close:
    none). `obs` must carry the scene's raw `wrist` frame {z, target, q, qd}, or a callable
    rendering it now (and `handle` when the stage grasps a handle). Returns (TCP delta [3] m, gripper opening m, TCP
    rotation [3, 3]) in the scene's base frame."""

    def __init__(self, skills: dict[str, LoadedSkill], kinematics,
                 cfg: LearnedSkillsConfig = LearnedSkillsConfig()):  # fmt: skip
        self.skills, self.cfg = skills, validate(cfg)
        self.builders = {n: StudentObsBuilder(kinematics, s.camera) for n, s in skills.items()}
        #: per executed skill: seg0 pixels, depth range, student steps and each step's
        #: commanded TCP translation (m)
        self.log: list[dict] = []
        self.student_s: list[float] = []

    def reset(self, condition: str) -> None:
        self.condition, self.chain, self.index = condition, None, 0
        self.last_opening, self.lift_from = None, None

    def _start(self, skill: str) -> None:
        self.skill, self.phase, self.count = skill, "student", 0
        self.builders[skill].reset()
        self.log.append({"skill": skill, "student_steps": 0, "seg0_pixels": 0,
                         "depth_min": 1.0, "depth_max": 0.0, "commanded_m": []})  # fmt: skip

    def _steps(self, skill: str) -> int:
        return int(getattr(self.cfg, f"{skill}_steps"))

    def _holding(self, skill: str) -> bool:
        return skill in ("place", "open", "close")

    def __call__(self, obs: dict):
        if self.chain is None:
            self.chain = skills_for(self.condition, bool(obs.get("handle", False)))
            self._start(self.chain[0])
        rot = np.asarray(obs["hand"][1], float)
        if self.phase == "student":
            steps = self._steps(self.skill)
            if steps == 0 or self.count < steps:
                return self._student(obs, rot)
            self.phase, self.count = "scripted", 0
        return self._scripted(obs, rot)

    def _student(self, obs: dict, rot: np.ndarray):
        from envs_mjx.sensors.student import student_image

        sk, w = self.skills[self.skill], obs["wrist"]
        w = w() if callable(w) else w  # a scene may render on demand
        stu = self.builders[self.skill](w["z"], w["target"], w["q"], w["qd"])
        t0 = time.perf_counter()
        a = np.asarray(sk.policy(np.asarray(student_image(stu))[None], stu["proprio"][None]))[0]
        self.student_s.append(time.perf_counter() - t0)
        rec = self.log[-1]
        rec["student_steps"] += 1
        rec["seg0_pixels"] = int(stu["seg0"].sum())
        rec["depth_min"] = min(rec["depth_min"], float(stu["depth"].min()))
        rec["depth_max"] = max(rec["depth_max"], float(stu["depth"].max()))
        self.count += 1
        a = np.clip(a, -1.0, 1.0)
        rec["commanded_m"].append(round(float(sk.pos_scale * np.linalg.norm(a[:3])), 4))
        dpos, new_rot = student_tcp_step(a, sk.pos_scale, sk.rot_scale, self.cfg.motion_scale, rot)
        grip = CLOSED if self._holding(self.skill) else OPEN
        return dpos, grip, new_rot

    def _toward(self, d):
        n = float(np.linalg.norm(d))
        return d if n <= self.cfg.max_delta else d * self.cfg.max_delta / n

    def _scripted(self, obs: dict, rot: np.ndarray):
        cfg, skill = self.cfg, self.skill
        self.count += 1
        if skill in ("pick", "grasp_handle"):
            if self.lift_from is None:  # close until the fingers stop
                o, last = obs["opening"], self.last_opening
                self.last_opening = o
                still = last is not None and last - o < 5e-4
                if self.count >= cfg.grip_steps and (still or self.count >= cfg.until_closed):
                    if skill == "grasp_handle" and self.index + 1 < len(self.chain):
                        self.index += 1
                        self._start(self.chain[self.index])
                        return np.zeros(3), CLOSED, rot
                    self.lift_from = np.asarray(obs["tcp"], float).copy()
                return np.zeros(3), CLOSED, rot
            goal = self.lift_from + np.array([0.0, 0.0, cfg.lift])
            return self._toward(goal - np.asarray(obs["tcp"], float)), CLOSED, rot
        if skill == "place":
            up = np.array([0.0, 0.0, cfg.rise])
            return (np.zeros(3) if self.count < cfg.release_steps else up), OPEN, rot
        return np.zeros(3), CLOSED, rot  # open/close with a fixed duration: hold


class MixedLocalPolicy:
    """Learned where there is a student, scripted elsewhere: a stage whose skills
    (`skills_for`) all have a student runs `learned`, any other stage `scripted` (both PSL
    `LocalPolicy`s over the same scene), so one student can be measured inside a whole task
    before the others exist. `stage_policies` records each stage's choice."""

    def __init__(self, learned: LearnedLocalPolicy, scripted):
        self.learned, self.scripted = learned, scripted
        self.stage_policies: list[str] = []

    @property
    def log(self) -> list[dict]:
        return self.learned.log

    @property
    def student_s(self) -> list[float]:
        return self.learned.student_s

    def reset(self, condition: str) -> None:
        self.condition, self.active = condition, None
        self.learned.reset(condition)
        self.scripted.reset(condition)

    def __call__(self, obs: dict):
        if self.active is None:  # the handle flag comes with the stage's first observation
            need = skills_for(self.condition, bool(obs.get("handle", False)))
            learned = all(s in self.learned.skills for s in need)
            self.active = self.learned if learned else self.scripted
            self.stage_policies.append("learned" if learned else "scripted")
        return self.active(obs)


def stats_ms(samples: list[float]) -> dict[str, float]:
    """{mean, p50, max} of durations (s) in ms (empty: zeros)."""
    if not samples:
        return {"mean": 0.0, "p50": 0.0, "max": 0.0, "n": 0}
    a = 1e3 * np.asarray(samples)
    return {"mean": float(a.mean()), "p50": float(np.median(a)), "max": float(a.max()),
            "n": int(a.size)}  # fmt: skip


__all__ = [
    "CONDITION_SKILLS",
    "HANDLE_GRASP",
    "SKILLS",
    "LearnedLocalPolicy",
    "LearnedSkillsConfig",
    "LoadedSkill",
    "StudentObsBuilder",
    "load_skill",
    "load_skills",
    "skills_for",
    "wrist_images",
]
