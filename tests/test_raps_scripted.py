"""RAPS replica tasks are solvable by a short hand-designed primitive sequence under the PPO
preset (`experiments.raps._common.RAPS`), with real MJX physics: lift = go above the cube,
top-z-grasp, lift; door = go above the handle bar, top-z-grasp, shift left (pull the door
towards the robot). Golden sequences for a world without initial-state noise."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs_mjx
from envs_mjx.raps import RapsConfig, RapsWrapper
from experiments.raps._common import RAPS

CFG = RapsConfig(**RAPS)

#: (primitive, normalised args); positions are x pos_scale = 0.25 m per unit.
LIFT = (
    ("goto_pose", (0.2, 0.0, -0.6)),  # TCP (0.45, 0, 0.25) -> (0.50, 0, 0.10), above the cube
    ("top_z_grasp", (-0.32, 1.0)),  # down 8 cm to the cube centre, close
    ("lift", (0.4,)),  # up 10 cm
)
DOOR = (
    ("goto_pose", (0.6, 0.48, 0.2)),  # -> (0.60, 0.12, 0.30), above the handle bar
    ("top_z_grasp", (-0.2, 1.0)),  # down 5 cm (lands ~1 cm lower) onto the bar (z 0.23), close
    ("shift_left", (-0.6,)),  # 15 cm towards the robot: the door swings open
)


def _action(name: str, args) -> jax.Array:
    a = np.zeros(CFG.action_size, np.float32)
    a[CFG.primitives.index(name)] = 1.0
    a[CFG.arg_slices()[name]] = args
    return jnp.asarray(a)


def _run(task: str, seq):
    env = envs_mjx.make(task, tcp_noise=0.0, object_noise=0.0)
    w = RapsWrapper(env, CFG)
    s = jax.jit(w.reset)(jax.random.PRNGKey(0))
    step = jax.jit(w.step)
    out = []
    for name, args in seq:
        s = step(s, _action(name, args))
        out.append((float(s.metrics["success"]), float(s.reward)))
    return env, s, out


@pytest.fixture(scope="module")
def lift_run():
    return _run("raps_lift", LIFT)


@pytest.fixture(scope="module")
def door_run():
    return _run("raps_door", DOOR)


def test_preset_goto_runs_longer_than_default():
    steps = dict(zip(CFG.primitives, CFG.primitive_steps(), strict=True))
    assert steps["goto_pose"] == 30 and steps["top_z_grasp"] == 20 and CFG.horizon == 5


def test_door_handle_geometry_is_graspable_from_above():
    """The reported handle point is the bar's centre, and the bar sits high enough that the
    hand (bottom ~3.7 cm above the TCP, 7 cm half length along x) clears the panel top."""
    env = envs_mjx.make("raps_door", tcp_noise=0.0, object_noise=0.0)
    m = env.mj_model
    d = mujoco.MjData(m)
    d.mocap_pos[env._base_mocap] = [*env.BASE, 0.0]
    d.qpos[env._hinge_qadr] = 0.3
    mujoco.mj_forward(m, d)
    bar = d.geom_xpos[m.geom("door_handle").id]
    np.testing.assert_allclose(np.asarray(env._handle(d)), bar, atol=1e-6)
    assert abs(d.geom_xmat[m.geom("door_handle").id].reshape(3, 3)[2, 2]) < 1e-6  # horizontal
    panel = m.geom("door_panel").id
    panel_top = d.geom_xpos[panel][2] + m.geom_size[panel][2]
    assert env.HANDLE_Z + 0.015 < panel_top < env.HANDLE_Z + 0.037, panel_top


def test_door_follows_its_randomised_base():
    """The door hangs on a mocap base placed per episode (`object_noise`): on MJX-jax the
    panel and its bar must move with it (`follow_mocap`; before, they stayed at BASE while
    the reported handle point moved up to 3 cm away)."""
    env = envs_mjx.make("raps_door")
    assert env.config.object_noise > 0
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 4))
    base = np.asarray(s.data.mocap_pos[:, env._base_mocap])
    assert np.ptp(base[:, :2], axis=0).min() > 0.005  # the bases differ
    bar = np.asarray(s.data.geom_xpos[:, env.mj_model.geom("door_handle").id])
    np.testing.assert_allclose(np.asarray(jax.vmap(env._handle)(s.data)), bar, atol=1e-5)


@pytest.mark.slow
def test_scripted_lift_succeeds(lift_run):
    env, s, out = lift_run
    assert [o[0] for o in out] == [0.0, 0.0, 1.0], out
    cube = np.asarray(s.data.qpos[env._cube_qadr : env._cube_qadr + 3])
    assert cube[2] > 0.021 + 0.06, cube  # measured 0.13 m: carried 10 cm up
    fingers = float(np.sum(np.asarray(s.data.qpos[env._finger_qadr])))
    assert 0.012 < fingers < 0.036, fingers  # on the cube (measured 0.021), not empty (~0)
    rewards = [o[1] for o in out]
    assert rewards[0] < rewards[1] < rewards[2], rewards  # dense reward grows per primitive
    assert float(s.metrics["reward/grasp"]) == 0.25  # the shaping sees the held cube


@pytest.mark.slow
def test_scripted_door_succeeds(door_run):
    env, s, out = door_run
    assert [o[0] for o in out] == [0.0, 0.0, 1.0], out
    angle = float(s.data.qpos[env._hinge_qadr])
    assert 0.3 < angle < 0.6, angle  # measured 0.40 rad
    handle = np.asarray(env._handle(s.data))
    tcp = np.asarray(env.ee_pose(s)[0])
    # still on the bar: it slides along its axis in the fingers (measured 3.9 cm off centre)
    assert np.linalg.norm(handle - tcp) < env.BAR_HALF, (handle, tcp)
    rewards = [o[1] for o in out]
    assert rewards[0] < rewards[1] < rewards[2], rewards
