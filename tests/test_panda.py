"""Panda model sources, JAX kinematics vs MuJoCo, IK, and the impedance controller
(MJX vs CPU MuJoCo on the same model)."""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import HAVE_MENAGERIE, SOURCES
from mujoco import mjx

from envs_mjx.robots.panda.controller import ImpedanceGains, delta_pose_target, impedance_torque
from envs_mjx.robots.panda.kinematics import (
    PandaKinematics,
    axis_angle_to_mat,
    mat_to_axis_angle,
    mat_to_quat,
    orientation_error,
    quat_to_mat,
)
from envs_mjx.robots.panda.model import ARM_JOINTS, panda_spec, resolve_source


def _model(source: str) -> mujoco.MjModel:
    spec, _ = panda_spec(source)
    spec.option.timestep = 1.0 / 120.0
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.1], contype=0, conaffinity=0)
    return spec.compile()


@pytest.mark.parametrize("source", SOURCES)
def test_source_normalised(source):
    m = _model(source)
    assert resolve_source(source).name == source
    assert [m.joint(n).id for n in ARM_JOINTS] == list(range(7))
    assert m.nu == 8 and m.site("gripper").id >= 0 and m.camera("wrist_cam").id >= 0
    coll = [m.geom(i).name for i in range(m.ngeom) if m.geom_contype[i] or m.geom_conaffinity[i]]
    # Same primitive collision set for both sources: hand capsule + 2 pads per finger.
    assert sorted(coll) == sorted(["hand_capsule", "left_finger_pad0", "left_finger_pad1",
                                   "right_finger_pad0", "right_finger_pad1"])
    mjx.put_model(m)  # compiles for MJX


def test_auto_source_prefers_menagerie():
    if not HAVE_MENAGERIE:
        pytest.skip("no menagerie copy here")
    assert resolve_source("auto").name == "menagerie"


@pytest.mark.parametrize("source", SOURCES)
def test_fk_and_jacobian_match_mujoco(source):
    m = _model(source)
    kin = PandaKinematics.from_model(m)
    d = mujoco.MjData(m)
    jac_fn = jax.jit(kin.jacobian)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(kin.lower, kin.upper)
        d.qpos[:7] = q
        mujoco.mj_forward(m, d)
        p, r, jac = jac_fn(jnp.asarray(q, jnp.float32))
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, m.site("gripper").id)
        np.testing.assert_allclose(p, d.site("gripper").xpos, atol=2e-6)
        np.testing.assert_allclose(r, d.site("gripper").xmat.reshape(3, 3), atol=2e-6)
        np.testing.assert_allclose(jac, np.vstack([jp, jr])[:, :7], atol=5e-6)


def test_sources_agree_on_joint_angles():
    """A joint vector means the same pose for both sources (the PyPI Franka's link6/link7
    frames are turned back to menagerie's), and both have Franka's joint limits."""
    if not HAVE_MENAGERIE:
        pytest.skip("no menagerie copy here")
    ms = {s: _model(s) for s in ("menagerie", "gymnasium_robotics")}
    np.testing.assert_allclose(ms["gymnasium_robotics"].jnt_range[:7], ms["menagerie"].jnt_range[:7])
    np.testing.assert_allclose(ms["menagerie"].jnt_range[5], [-0.0175, 3.7525])
    kin = PandaKinematics.from_model(ms["menagerie"])
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = rng.uniform(kin.lower, kin.upper)
        poses = []
        for m in ms.values():
            d = mujoco.MjData(m)
            d.qpos[:7] = q
            mujoco.mj_kinematics(m, d)
            poses.append((d.site("gripper").xpos.copy(), d.site("gripper").xmat.copy(),
                          d.body("left_finger").xpos.copy()))
        for a, b in zip(*poses, strict=True):
            np.testing.assert_allclose(a, b, atol=1e-9)


def test_gymnasium_source_leaves_no_temp_dirs():
    """The PyPI Franka's wrapper model lives in one temp dir per process (named by its pid, so
    other processes' dirs, e.g. parallel test workers', do not count), removed at exit (it
    used to leave one dir per model build in /tmp)."""
    code = (
        "import glob, os, tempfile\n"
        "from envs_mjx.robots.panda.model import panda_spec\n"
        "before = set(glob.glob(f'{tempfile.gettempdir()}/genjax_franka_{os.getpid()}_*'))\n"
        "for _ in range(3):\n"
        "    spec, _ = panda_spec('gymnasium_robotics'); spec.compile()\n"
        "new = set(glob.glob(f'{tempfile.gettempdir()}/genjax_franka_{os.getpid()}_*')) - before\n"
        "print(len(new), *new)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "GENJAX_QUIET_SOURCE": "1"})  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    count, *dirs = r.stdout.split()
    assert count == "1" and not os.path.exists(dirs[0])


def test_rotation_helpers_golden():
    # 90 deg about z: R = [[0,-1,0],[1,0,0],[0,0,1]], q = (cos45, 0, 0, sin45).
    r = axis_angle_to_mat(jnp.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(r, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-6)
    np.testing.assert_allclose(mat_to_quat(r), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-6)
    np.testing.assert_allclose(quat_to_mat(mat_to_quat(r)), r, atol=1e-6)
    # Near pi the log map must still be exact: 179 deg about x.
    v = jnp.array([np.deg2rad(179.0), 0.0, 0.0])
    np.testing.assert_allclose(mat_to_axis_angle(axis_angle_to_mat(v)), v, atol=1e-5)
    np.testing.assert_allclose(orientation_error(r, jnp.eye(3)), [0, 0, np.pi / 2], atol=1e-6)


@pytest.mark.parametrize("source", SOURCES)
def test_ik_reaches_pose(source):
    kin = PandaKinematics.from_model(_model(source))
    q_true = jnp.asarray(np.clip([0.3, -0.2, 0.1, -2.0, 0.1, 1.9, 0.4], kin.lower, kin.upper), jnp.float32)
    p, r = kin.fk(q_true)
    seed = jnp.asarray((kin.lower + kin.upper) / 2, jnp.float32)
    q, err = jax.jit(kin.ik, static_argnames="iters")(seed, p, r, iters=100)
    p2, r2 = kin.fk(q)
    assert float(err) < 1e-4
    np.testing.assert_allclose(p2, p, atol=1e-4)
    assert np.all(np.asarray(q) >= kin.lower - 1e-6) and np.all(np.asarray(q) <= kin.upper + 1e-6)


def _home(kin):
    return jnp.asarray(np.clip([0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853], kin.lower, kin.upper), jnp.float32)


def test_impedance_controller_reaches_target_and_matches_cpu_mujoco():
    """Drive the TCP to a pose 6 cm / 0.2 rad away; MJX and CPU MuJoCo (same model, same
    JAX control law) must both converge within 2 mm / 0.01 rad and agree within 2 mm."""
    source = "menagerie" if HAVE_MENAGERIE else "gymnasium_robotics"
    m = _model(source)
    kin = PandaKinematics.from_model(m)
    q0 = _home(kin)
    p0, r0 = kin.fk(q0)
    tp, tr = delta_pose_target(p0, r0, jnp.array([0.8, -0.6, -0.8, 0.0, 0.0, 1.0]), 0.05, 0.2)
    gains = ImpedanceGains()
    torque = jax.jit(lambda q, qd, b: impedance_torque(kin, q, qd, b, tp, tr, q0, gains))
    steps = 240  # 2 s at 120 Hz

    # CPU MuJoCo, torques from the JAX law each physics step.
    d = mujoco.MjData(m)
    d.qpos[:7] = np.asarray(q0)
    mujoco.mj_forward(m, d)
    for _ in range(steps):
        tau = np.asarray(torque(jnp.asarray(d.qpos[:7], jnp.float32), jnp.asarray(d.qvel[:7], jnp.float32),
                                jnp.asarray(d.qfrc_bias[:7], jnp.float32)))
        d.ctrl[:7] = tau
        d.ctrl[7] = 0.04
        mujoco.mj_step(m, d)
    cpu_q = d.qpos[:7].copy()

    # MJX, the same law inside a jitted scan.
    mm = mjx.put_model(m)
    dx = mjx.make_data(mm).replace(qpos=jnp.asarray(m.qpos0, jnp.float32).at[:7].set(q0))
    dx = mjx.forward(mm, dx)

    def body(dx, _):
        tau = torque(dx.qpos[:7], dx.qvel[:7], dx.qfrc_bias[:7])
        return mjx.step(mm, dx.replace(ctrl=jnp.concatenate([tau, jnp.array([0.04])]))), None

    dx, _ = jax.jit(lambda dx: jax.lax.scan(body, dx, (), steps))(dx)
    for q in (cpu_q, np.asarray(dx.qpos[:7])):
        p, r = kin.fk(jnp.asarray(q, jnp.float32))
        assert float(jnp.linalg.norm(p - tp)) < 2e-3
        assert float(jnp.linalg.norm(orientation_error(tr, r))) < 1e-2
    p_cpu, _ = kin.fk(jnp.asarray(cpu_q, jnp.float32))
    p_mjx, _ = kin.fk(dx.qpos[:7])
    assert float(jnp.linalg.norm(p_cpu - p_mjx)) < 2e-3


def test_finger_close_command_golden():
    from envs_mjx.robots.panda.controller import finger_close_command

    steps = jnp.arange(12, dtype=jnp.float32)
    ramp = jax.vmap(lambda i: finger_close_command(i, 10, 0.04))(steps)
    np.testing.assert_allclose(ramp[:3], [0.036, 0.032, 0.028], atol=1e-7)
    np.testing.assert_allclose(ramp[9:], 0.0, atol=1e-9)  # closed from step 9 on
    assert np.all(np.diff(np.asarray(ramp)) <= 0)
    for n in (0, 1):  # a step command
        step = jax.vmap(lambda i, n=n: finger_close_command(i, n, 0.04))(steps)
        np.testing.assert_allclose(step, 0.0, atol=1e-9)
