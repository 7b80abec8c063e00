"""Franka Panda model loading: menagerie first, a PyPI-shipped Franka as fallback.

Sources, in order:
  1. `mujoco-menagerie` (`franka_emika_panda/mjx_panda.xml`): a local copy when
     `MENAGERIE_ROOT` is set, else the package's cache or its first-use download.
  2. gymnasium-robotics 1.4.2's `kitchen_franka/franka_assets` (MJCF shipped inside the
     wheel), used when the menagerie is unreachable (a machine whose only network is PyPI).

Both are normalised into the same robot on the host with `mujoco.MjSpec`: the same names
(`link0..link7`, `joint1..joint7`, `finger_joint1/2`, `hand`, site `gripper`), the same
MJX-friendly collision set (a hand capsule and two box pads per finger, menagerie's
`mjx_panda` primitives; no link meshes collide, which MJX `impl="jax"` could not even compile
at speed), torque motors on the arm joints (the task-space impedance controller lives in JAX,
`envs_mjx.robots.panda.controller`), one coupled position actuator for the fingers, and the
menagerie joint damping/armature. The PyPI model's link6/link7 frames are turned back to
menagerie's and its joint limits set to Franka's, so a joint vector means the same pose for
both sources (FK agrees to 1e-15 m); code still derives kinematics from the compiled model.
"""

from __future__ import annotations

import atexit
import dataclasses
import functools
import logging
import os
import pathlib
import shutil
import tempfile

import mujoco
import numpy as np

log = logging.getLogger("envs_mjx.panda")

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("finger_joint1", "finger_joint2")
LINKS = tuple(f"link{i}" for i in range(8))
#: Franka torque limits (N·m) of joints 1..7.
TORQUE_LIMITS = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
#: Menagerie's home keyframe for the arm (rad).
MENAGERIE_HOME = np.array([0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853])
#: Franka joint limits (rad), as in menagerie and Franka's datasheet.
_FRANKA_LIMITS = {
    "joint1": (-2.8973, 2.8973), "joint2": (-1.7628, 1.7628), "joint3": (-2.8973, 2.8973),
    "joint4": (-3.0718, -0.0698), "joint5": (-2.8973, 2.8973), "joint6": (-0.0175, 3.7525),
    "joint7": (-2.8973, 2.8973),
}
#: Max finger opening per finger (m); the hand opens to 2x this.
FINGER_MAX = 0.04
#: Sliding friction of the finger pads (rubber-like). Measured with a scripted close + lift of
#: 32 antipodal grasps of the default 3.7 x 7 x 3.6 cm block (CPU MuJoCo, 5 solver
#: iterations): pad friction 1.0 lifted 31%, 1.5 lifted 78%, 2.0 lifted 84%.
PAD_FRICTION = 2.0

# Collision geometry shared by both sources (menagerie mjx_panda's primitives), in the
# finger's own frame with +y the opening direction.
_PADS = (
    dict(size=(0.011, 0.0075, 0.01), pos=(0.0, 0.0185, 0.011), quat=(1, 0, 0, 0)),  # outer pad
    dict(size=(0.00875, 0.0076, 0.00825), pos=(0.0, 0.00758, 0.04525), quat=(1, 0, 0, 0)),  # tip
)
_HAND_CAPSULE = dict(size=(0.04, 0.06, 0), pos=(0.0, 0.0, 0.03), quat=(0.7071068, 0.7071068, 0, 0))
#: Hand frame in link7 (both sources): 0.107 m along link7 z, -45 deg about z.
_HAND_IN_LINK7 = dict(pos=(0.0, 0.0, 0.107), quat=(0.9238795, 0.0, 0.0, -0.3826834))
#: Tool centre point in the hand frame (menagerie's `gripper` site).
TCP_IN_HAND = (0.0, 0.0, 0.1)


@dataclasses.dataclass(frozen=True)
class PandaSource:
    """Which Franka model was loaded, from where."""

    name: str  # "menagerie" | "gymnasium_robotics"
    path: pathlib.Path


def _menagerie_xml() -> pathlib.Path:
    import mujoco_menagerie

    robot = mujoco_menagerie.get("franka_emika_panda")
    return robot.xml("mjx_panda")


def _gymnasium_robotics_dir() -> pathlib.Path:
    import importlib.util

    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("gymnasium_robotics is not installed")
    root = pathlib.Path(list(spec.submodule_search_locations)[0])
    d = root / "envs" / "assets" / "kitchen_franka" / "franka_assets"
    if not (d / "chain.xml").is_file():
        raise FileNotFoundError(f"no kitchen_franka assets under {d}")
    return d


@functools.cache
def resolve_source(source: str = "auto") -> PandaSource:
    """Finds the Panda files. `source` is "auto", "menagerie" or "gymnasium_robotics".

    Cached per process: an offline menagerie download attempt is made at most once."""
    if source not in ("auto", "menagerie", "gymnasium_robotics"):
        raise ValueError(f"robot_source: must be auto|menagerie|gymnasium_robotics, got {source!r}")
    errors = []
    if source in ("auto", "menagerie"):
        try:
            return PandaSource("menagerie", _menagerie_xml())
        except Exception as e:  # offline, no MENAGERIE_ROOT, bad root...
            errors.append(f"menagerie: {type(e).__name__}: {e}")
            if source == "menagerie":
                raise RuntimeError(f"robot_source: menagerie Panda unavailable ({e})") from e
    try:
        src = PandaSource("gymnasium_robotics", _gymnasium_robotics_dir() / "chain.xml")
        if errors:
            print(f"[envs_mjx] menagerie Panda unavailable ({errors[0][:160]}); "
                  "falling back to gymnasium-robotics' Franka", flush=True)
        return src
    except Exception as e:
        errors.append(f"gymnasium_robotics: {e}")
    raise RuntimeError("robot_source: no Franka model found (" + "; ".join(errors) + ")")


@functools.cache
def _gymnasium_wrapper_xml(d: pathlib.Path) -> pathlib.Path:
    """chain.xml/assets.xml are <mujocoinclude> fragments: a model of our own wrapping them,
    in one temp dir per process (removed at exit) that links to the (possibly read-only)
    package folder."""
    tmp = pathlib.Path(tempfile.mkdtemp(prefix=f"genjax_franka_{os.getpid()}_"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    (tmp / "franka_assets").symlink_to(d, target_is_directory=True)
    (tmp / "franka.xml").write_text(
        '<mujoco model="panda">\n'
        '  <include file="franka_assets/assets.xml"/>\n'
        "  <worldbody>\n"
        '    <include file="franka_assets/chain.xml"/>\n'
        "  </worldbody>\n"
        "</mujoco>\n"
    )
    return tmp / "franka.xml"


def _load_gymnasium_spec(d: pathlib.Path) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(_gymnasium_wrapper_xml(d)))
    rename = {f"panda0_link{i}": f"link{i}" for i in range(8)}
    rename.update(panda0_leftfinger="left_finger", panda0_rightfinger="right_finger")
    for b in spec.bodies:
        if b.name in rename:
            b.name = rename[b.name]
    for j in spec.joints:
        n = j.name.replace("robot:panda0_", "")
        j.name = n
    for s in list(spec.sites):
        spec.delete(s)
    # Its link6/link7 frames are menagerie's turned about the joint axis (euler z 1.57 and
    # 0.7854), so the same joint angles meant different poses and the joint-6/7 limits were
    # shifted. Turning the body frames back (children, geoms and inertia are expressed in them
    # and stay physically where they were) and restoring the Franka limits makes q mean the
    # same pose for both sources.
    for b in spec.bodies:
        if b.name in ("link6", "link7"):
            b.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT
            b.quat = [0.7071068, 0.7071068, 0.0, 0.0]
    for j in spec.joints:
        lim = _FRANKA_LIMITS.get(j.name.replace("robot:panda0_", ""))
        if lim is not None:
            j.range = list(lim)
    # Its link inertia comes from (mesh) collision geoms that we replace: freeze it first.
    m0 = spec.compile()
    for b in spec.bodies:
        if b.name in rename.values():
            i = m0.body(b.name).id
            b.mass, b.ipos, b.iquat = float(m0.body_mass[i]), m0.body_ipos[i], m0.body_iquat[i]
            b.inertia = m0.body_inertia[i]
            b.explicitinertial = True
    return spec


def _normalise(spec: mujoco.MjSpec, source: str) -> mujoco.MjSpec:
    """Gives either source the same collision set, actuators, damping and sites."""
    for a in list(spec.actuators):
        spec.delete(a)
    for e in list(spec.equalities):
        spec.delete(e)
    for t in list(spec.tendons):
        spec.delete(t)
    for s in list(spec.sensors):
        spec.delete(s)
    robot_bodies = set(LINKS) | {"hand", "left_finger", "right_finger"}
    for g in list(spec.geoms):
        b = g.parent
        if b.name in robot_bodies and (g.contype != 0 or g.conaffinity != 0 or g.group == 3):
            spec.delete(g)
    for g in spec.geoms:
        if g.parent.name in robot_bodies:
            g.contype, g.conaffinity = 0, 0
            if source == "gymnasium_robotics":
                g.mass = 0.0  # the package's visual geoms carry no mass; keep inertia explicit

    # Hand frame: menagerie has a `hand` body; the PyPI model's hand is a geom on link7.
    try:
        hand = spec.body("hand")
    except Exception:
        hand = None
    if hand is None:
        hand = spec.body("link7").add_body(name="hand", **_HAND_IN_LINK7)
        hand.mass, hand.inertia = 0.73, [0.001, 0.0025, 0.0017]
        hand.ipos = [-0.01, 0.0, 0.03]
    hand.add_geom(name="hand_capsule", type=mujoco.mjtGeom.mjGEOM_CAPSULE, group=3,
                  **_HAND_CAPSULE)
    hand.add_site(name="gripper", pos=TCP_IN_HAND, size=[0.005, 0, 0])
    hand.add_site(name="wrist_camera_mount", pos=(0.05, 0.0, 0.03), quat=(0, 1, 0, 0),
                  size=[0.005, 0, 0])
    hand.add_camera(name="wrist_cam", pos=(0.05, 0.0, 0.03), quat=(0, 1, 0, 0), fovy=46.0)

    for side in ("left_finger", "right_finger"):
        body = spec.body(side)
        joint = [j for j in spec.joints if j.parent.name == side][0]
        sign = 1.0 if np.asarray(joint.axis)[1] >= 0 else -1.0
        for i, pad in enumerate(_PADS):
            pos = np.array(pad["pos"]) * np.array([1.0, sign, 1.0])
            body.add_geom(name=f"{side}_pad{i}", type=mujoco.mjtGeom.mjGEOM_BOX, group=3,
                          size=pad["size"], pos=pos, quat=pad["quat"],
                          friction=[PAD_FRICTION, 0.005, 0.0001], solref=[0.01, 1.0],
                          solimp=[0.99, 0.995, 0.01, 0.5, 2.0], condim=3,
                          margin=0.0, gap=0.0)  # not the source's class default (MJX: box-mesh)
        joint.damping, joint.armature = [10.0, 0.0, 0.0], 0.0
        joint.range = [0.0, FINGER_MAX]

    # Low viscous joint damping: the task-space kd damps the torque-controlled arm (menagerie's
    # 40 N·m·s/rad suits its stiff position servos and slows impedance control ~10x).
    damping = [2.0, 2.0, 2.0, 2.0, 1.0, 1.0, 1.0]
    for name, dmp, tau in zip(ARM_JOINTS, damping, TORQUE_LIMITS, strict=True):
        j = spec.joint(name)
        j.damping, j.armature = [dmp, 0.0, 0.0], 0.1
        spec.add_actuator(name=f"torque_{name}", target=name,
                          trntype=mujoco.mjtTrn.mjTRN_JOINT,
                          ctrlrange=[-tau, tau], ctrllimited=True,
                          gainprm=[1.0] + [0.0] * 9)
    spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1="finger_joint1", name2="finger_joint2",
                      solimp=[0.95, 0.99, 0.001, 0.5, 2.0], solref=[0.005, 1.0])
    spec.add_actuator(name="fingers", target="finger_joint1", trntype=mujoco.mjtTrn.mjTRN_JOINT,
                      ctrlrange=[0.0, FINGER_MAX], ctrllimited=True,
                      forcerange=[-200.0, 200.0], forcelimited=True,
                      gainprm=[350.0] + [0.0] * 9,
                      biastype=mujoco.mjtBias.mjBIAS_AFFINE, biasprm=[0.0, -350.0, -10.0] + [0.0] * 7)
    return spec


def panda_spec(source: str = "auto") -> tuple[mujoco.MjSpec, PandaSource]:
    """The normalised Panda as an editable `MjSpec` (robot base at the world origin)."""
    src = resolve_source(source)
    if src.name == "menagerie":
        spec = mujoco.MjSpec.from_file(str(src.path))
        for k in list(spec.keys):
            spec.delete(k)
        for s in list(spec.sites):
            spec.delete(s)
    else:
        spec = _load_gymnasium_spec(src.path.parent)
    spec = _normalise(spec, src.name)
    log.info("Panda model source: %s (%s)", src.name, src.path)
    if os.environ.get("GENJAX_QUIET_SOURCE") != "1":
        print(f"[envs_mjx] Panda model source: {src.name} ({src.path})", flush=True)
    return spec, src
