"""RAPS library: tables, hybrid-action parsing, reward summation / success latching, the
frozen tail of short primitives and workspace clipping (on a kinematic end-effector env, so
the arithmetic is exact). Golden primitives on the Panda and MJX-vs-CPU parity of the
wrapper are in test_deploy_adapter.py."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx.core.config import ConfigError
from envs_mjx.core.env import Env, State
from envs_mjx.raps import (
    LIBRARY,
    SUITES,
    RapsConfig,
    RapsWrapper,
    make_tables,
    parse_action,
    random_action,
)


class KinematicEE(Env):
    """A real (if tiny) env: the TCP moves exactly `0.01 * a[:3]` m per step, the gripper
    command is stored; reward = success = TCP z inside the band [0.095, 0.125] m."""

    pos_action_scale = 0.01
    rot_action_scale = 0.1

    def reset(self, key):
        data = {"pos": jnp.array([0.5, 0.0, 0.0]), "grip": jnp.ones(())}
        return State(
            data=data,
            obs=data["pos"],
            reward=jnp.zeros(()),
            done=jnp.zeros(()),
            metrics={"success": jnp.zeros(())},
            info={"rng": key},
        )

    def policy_step(self, state, action):
        pos = state.data["pos"] + self.pos_action_scale * jnp.clip(action[:3], -1, 1)
        ok = ((pos[2] >= 0.095) & (pos[2] <= 0.125)).astype(jnp.float32)
        return state.replace(
            data={"pos": pos, "grip": action[6]}, obs=pos, reward=ok, metrics={"success": ok}
        )

    def ee_pose(self, state):
        return state.data["pos"], jnp.eye(3)

    @property
    def action_size(self):
        return 7


def _action(cfg: RapsConfig, name: str, *args) -> jnp.ndarray:
    a = np.zeros(cfg.action_size, np.float32)
    a[cfg.primitives.index(name)] = 1.0
    a[cfg.arg_slices()[name]] = args
    return jnp.asarray(a)


def test_library_and_suite_sizes():
    assert len(LIBRARY) == 14
    assert {p.name for p in LIBRARY.values()} >= {
        "grasp",
        "release",
        "lift",
        "drop",
        "push",
        "pull",
        "shift_left",
        "shift_right",
        "goto_pose",
        "x_twist",
        "y_twist",
        "angled_forward_grasp",
        "top_z_grasp",
        "top_grasp",
    }
    # kitchen: 12 primitives, args 8*1 + 3 + 2*1 + 4 = 17 -> 29-D (the RAPS code's kitchen size)
    sizes = {s: RapsConfig(primitives=p).action_size for s, p in SUITES.items()}
    assert sizes == {"kitchen": 29, "metaworld": 25, "robosuite": 23}
    with pytest.raises(ConfigError, match="primitives"):
        RapsConfig(primitives=("lift", "fly"))
    with pytest.raises(ConfigError, match="steps"):
        RapsConfig(primitives=("lift", "drop"), steps=(10,))


def test_phase_tables():
    cfg = RapsConfig(primitives=("top_grasp", "lift"), steps=(20, 7))
    t = make_tables(cfg)
    # top_grasp phases: 0.35 * 20 = 7 steps xy, 7 steps z, the rest closing
    assert t.starts[0].tolist() == [0, 7, 14] and t.steps.tolist() == [20, 7] and t.max_steps == 20
    assert t.offsets.tolist() == [0, 4] and t.nargs.tolist() == [4, 1]
    assert t.move[0, 0, 0, 0] == 1 and t.move[0, 0, 1, 1] == 1 and t.move[0, 1, 2, 2] == 1
    assert t.grip_arg[0].tolist() == [-1, -1, 3] and t.starts[1, 1] > 10**6


def test_parse_action_argmax_slices_clip_scale():
    cfg = RapsConfig(primitives=("lift", "goto_pose", "x_twist", "grasp"), pos_scale=0.5)
    a = np.zeros(cfg.action_size, np.float32)  # [4 one-hot | z | x y z | theta | d]
    a[:4] = [0.1, 0.9, 0.3, -2.0]
    a[4:] = [0.7, 0.2, -1.5, 0.4, 0.5, 0.6]
    idx, args = parse_action(cfg, jnp.asarray(a))
    assert int(idx) == 1
    np.testing.assert_allclose(args, [0.1, -0.5, 0.2, 0.0], atol=1e-6)  # clip -1.5 -> -1; x 0.5 m
    a[:4] = [0, 0, 1, 0]
    np.testing.assert_allclose(
        parse_action(cfg, jnp.asarray(a))[1], [0.5 * np.pi, 0, 0, 0], atol=1e-6
    )
    a[:4] = [0, 0, 0, 1]
    np.testing.assert_allclose(parse_action(cfg, jnp.asarray(a))[1], [0.6, 0, 0, 0], atol=1e-6)
    a[:4], a[4] = [1, 0, 0, 0], -0.3  # lift's search space is [0, 1]: negative -> 0
    np.testing.assert_allclose(parse_action(cfg, jnp.asarray(a))[1], [0, 0, 0, 0], atol=1e-6)
    for s in range(20):
        r = np.asarray(random_action(jax.random.PRNGKey(s), cfg))
        assert r[:4].sum() == 1 and 0 <= r[4] <= 1 and 0 <= r[9] <= 1 and np.all(np.abs(r[4:]) <= 1)


@pytest.fixture(scope="module")
def kinematic():
    cfg = RapsConfig(
        primitives=("lift", "drop", "grasp"),
        steps=(40, 10, 5),
        pos_scale=1.0,
        workspace_low=(-1.0, -1.0, 0.0),
        workspace_high=(1.0, 1.0, 1.0),
    )
    w = RapsWrapper(KinematicEE(), cfg)
    return cfg, w, jax.jit(w.reset), jax.jit(w.step)


def test_reward_summed_and_success_latched(kinematic):
    cfg, w, reset, step = kinematic
    s = step(reset(jax.random.PRNGKey(0)), _action(cfg, "lift", 0.3))
    # z = 0.01, 0.02, ..., 0.30 then holds: in the band at z = 0.10, 0.11, 0.12 -> 3 steps
    assert float(s.reward) == pytest.approx(3.0)
    assert float(s.metrics["success"]) == 1.0  # latched although the final z = 0.30 is outside
    assert float(s.data["pos"][2]) == pytest.approx(0.30, abs=1e-5)
    assert (
        float(s.metrics["raps/low_level_steps"]) == 40 and float(s.metrics["raps/primitive"]) == 0
    )
    # drop 0.2 runs 10 steps: z 0.29 ... 0.20, never in the band -> no reward, no success
    s2 = step(s, _action(cfg, "drop", -0.2))
    assert float(s2.reward) == 0.0 and float(s2.metrics["success"]) == 0.0
    assert float(s2.data["pos"][2]) == pytest.approx(0.20, abs=1e-5)
    assert w.discount == pytest.approx(0.8) and w.episode_length == 5


def test_short_primitive_freezes_and_gripper_carries(kinematic):
    cfg, _, reset, step = kinematic
    s = step(reset(jax.random.PRNGKey(0)), _action(cfg, "grasp", 0.75))
    assert float(s.info["raps_grip"]) == pytest.approx(-0.75)
    assert float(s.data["grip"]) == pytest.approx(-0.75)
    s = step(s, _action(cfg, "lift", 0.05))  # the gripper command persists across primitives
    assert float(s.data["grip"]) == pytest.approx(-0.75) and float(s.reward) == 0.0
    # drop by 0.5 from z 0.05: clipped to the workspace floor z = 0 after 5 steps
    s = step(s, _action(cfg, "drop", -0.5))
    assert float(s.data["pos"][2]) == pytest.approx(0.0, abs=1e-6)


def test_workspace_clip(kinematic):
    cfg, _, _, _ = kinematic
    cfg2 = dataclasses.replace(cfg, workspace_high=(1.0, 1.0, 0.11))
    w2 = RapsWrapper(KinematicEE(), cfg2)
    s = jax.jit(w2.step)(w2.reset(jax.random.PRNGKey(0)), _action(cfg2, "lift", 0.9))
    assert float(s.data["pos"][2]) == pytest.approx(0.11, abs=1e-5)
    # target clipped to z = 0.11: in the band at step 10 (z 0.10) and steps 11..40 (z 0.11)
    assert float(s.reward) == pytest.approx(31.0)


@pytest.mark.slow  # warp's LLVM kernel compile on a cold CPU
def test_raps_door_on_warp_matches_mjx_jax():
    """The RAPS door replica on `impl="warp"` (MuJoCo Warp, warp's CPU device) under
    jit+vmap: its data made in the traced reset with one contact buffer for the batch, the
    same reset and the same primitive step as MJX-jax (same keys, same hybrid action)."""
    import envs_mjx

    b = 2
    keys = jax.random.split(jax.random.PRNGKey(1), b)
    out = {}
    for impl in ("jax", "warp"):
        env = envs_mjx.make("raps_door", impl=impl, naconmax=48 * b)
        s = jax.jit(jax.vmap(env.reset))(keys)
        act = jnp.tile(jnp.linspace(-0.5, 0.5, env.action_size), (b, 1))
        out[impl] = (s, jax.jit(jax.vmap(env.step))(s, act))
    (j0, j1), (w0, w1) = out["jax"], out["warp"]
    assert [x.shape for x in jax.tree.leaves(w0.data) if x.ndim and x.shape[0] != b]
    np.testing.assert_allclose(w0.obs, j0.obs, atol=1e-5)
    assert float(jnp.abs(w1.data.qpos - w0.data.qpos).max()) > 1e-3  # the primitive moved it
    np.testing.assert_allclose(w1.data.qpos, j1.data.qpos, atol=1e-4)
    np.testing.assert_allclose(w1.obs, j1.obs, atol=1e-4)
    np.testing.assert_allclose(w1.reward, j1.reward, atol=1e-4)
