"""CPU adapter: RAPS primitive golden behaviour on the real Panda stepped by C MuJoCo,
success latching through a scripted lift, replay of an exported policy, CLI errors; MJX vs
CPU parity (slow: two MJX compiles)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from envs_mjx.raps import SUITES, RapsConfig, RapsWrapper
from genjax.deploy.adapter import CpuEnv
from genjax.deploy.cli import replay_main
from genjax.deploy.replay import replay

RAPS = RapsConfig(primitives=SUITES["robosuite"], default_steps=25, pos_scale=1.0)


def _action(cfg: RapsConfig, name: str, *args) -> np.ndarray:
    a = np.zeros(cfg.action_size, np.float32)
    a[cfg.primitives.index(name)] = 1.0
    a[cfg.arg_slices()[name]] = args
    return a


@pytest.fixture(scope="module")
def lift():
    env = envs_mjx.make("raps_lift", tcp_noise=0.0, object_noise=0.0)
    return env, CpuEnv(RapsWrapper(env, RAPS))


def test_lift_primitive_raises_hand_10cm(lift):
    env, cpu = lift
    s0 = cpu.reset(jax.random.PRNGKey(0))
    p0 = np.asarray(env.ee_pose(s0)[0])
    n0 = cpu.physics_steps
    s1 = cpu.step(s0, _action(RAPS, "lift", 0.1))
    dp = np.asarray(env.ee_pose(s1)[0]) - p0
    assert 0.085 < dp[2] < 0.115, dp  # measured 0.102 m
    assert np.all(np.abs(dp[:2]) < 0.015), dp
    assert cpu.physics_steps - n0 == 25 * env.config.n_substeps  # C MuJoCo did the stepping
    assert float(s1.metrics["raps/primitive"]) == RAPS.primitives.index("lift")


def test_grasp_primitive_closes_fingers(lift):
    env, cpu = lift
    s0 = cpu.reset(jax.random.PRNGKey(0))
    assert np.allclose(np.asarray(s0.data.qpos[env._finger_qadr]), 0.04, atol=1e-3)
    s1 = cpu.step(s0, _action(RAPS, "grasp", 1.0))
    assert np.all(np.abs(np.asarray(s1.data.qpos[env._finger_qadr])) < 0.004)
    assert float(s1.info["raps_grip"]) == -1.0


def test_scripted_primitives_lift_the_cube(lift):
    env, cpu = lift
    s = cpu.reset(jax.random.PRNGKey(0))
    cube = np.asarray(s.data.qpos[env._cube_qadr : env._cube_qadr + 3])
    s = cpu.step(s, _action(RAPS, "goto_pose", *(cube - np.asarray(env.ee_pose(s)[0]))))
    s = cpu.step(s, _action(RAPS, "grasp", 1.0))
    assert float(s.metrics["success"]) == 0.0
    s = cpu.step(s, _action(RAPS, "lift", 0.15))
    assert float(s.metrics["success"]) == 1.0  # cube > 4 cm up during the primitive
    assert float(s.data.qpos[env._cube_qadr + 2]) > 0.1
    assert float(s.reward) > 0.0


def test_replay_exported_policy(lift, tmp_path):
    from genjax.export import export_policy, load_policy
    from genjax.normalize import init_stats
    from genjax.rl.ppo.networks import NetworkConfig, make_ppo_networks

    env, cpu = lift
    obs, act = env.observation_size, RAPS.action_size
    config = NetworkConfig(policy_hidden=(16,), value_hidden=(8,))
    params = make_ppo_networks(obs, act, config).init(jax.random.PRNGKey(1))
    export_policy(
        tmp_path,
        params["policy"],
        init_stats(obs),
        config,
        obs,
        act,
        metadata={"env": "raps_lift"},
        platforms=("cpu",),
    )
    policy = load_policy(tmp_path)
    res = replay("raps_lift", 2, policy, policy.config, cpu_env=cpu, max_steps=3)
    assert res.episodes == 2 and res.mean_length == 3.0
    assert 0.0 <= res.success_rate <= 1.0 and np.isfinite(res.mean_return)
    assert res.episodes_per_minute > 0
    rnd = replay("raps_lift", 1, raps_random=True, cpu_env=cpu, max_steps=2, seed=3)
    assert rnd.mean_length == 2.0


def test_replay_cli_errors(capsys):
    with pytest.raises(SystemExit):
        replay_main(["--task", "pick", "--episodes", "1"])  # no export dir, no --raps-random
    assert "EXPORT_DIR is required" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        replay_main(["x", "--task", "pick", "--episodes", "0"])


@pytest.mark.slow
def test_parity_mjx_vs_cpu_raps_lift():
    """Same env object, same seed and primitives: MJX vs C MuJoCo under the same task code."""
    env = envs_mjx.make("raps_lift", tcp_noise=0.0, object_noise=0.0)
    w = RapsWrapper(env, RAPS)
    cpu = CpuEnv(w)
    reset, step = jax.jit(w.reset), jax.jit(w.step)
    key = jax.random.PRNGKey(2)
    sm, sc = reset(key), cpu.reset(key)
    np.testing.assert_allclose(np.asarray(sm.obs), np.asarray(sc.obs), atol=1e-5)
    for a in (
        _action(RAPS, "lift", 0.1),
        _action(RAPS, "shift_right", 0.08),
        _action(RAPS, "grasp", 1.0),
    ):
        sm, sc = step(sm, jnp.asarray(a)), cpu.step(sc, a)
        # TCP pose, fingers, cube pose: MJX and C agree to a few mm after 100 physics steps
        np.testing.assert_allclose(np.asarray(sm.obs), np.asarray(sc.obs), atol=5e-3)
        assert abs(float(sm.reward) - float(sc.reward)) < 0.05


@pytest.mark.slow
def test_parity_mjx_vs_cpu_pick(pick_env):
    cpu = CpuEnv(pick_env)
    reset, step = jax.jit(pick_env.reset), jax.jit(pick_env.policy_step)
    key = jax.random.PRNGKey(3)
    sm, sc = reset(key), cpu.reset(key)
    np.testing.assert_allclose(np.asarray(sm.obs), np.asarray(sc.obs), atol=1e-5)
    acts = np.asarray(jax.random.uniform(jax.random.PRNGKey(4), (5, 6), minval=-1, maxval=1))
    for a in acts:
        sm, sc = step(sm, jnp.asarray(a)), cpu.step(sc, a)
        # TCP position (obs[0:3]) and object pose (obs[13:20]) within 5 mm
        np.testing.assert_allclose(np.asarray(sm.obs[:3]), np.asarray(sc.obs[:3]), atol=5e-3)
        np.testing.assert_allclose(np.asarray(sm.obs[13:16]), np.asarray(sc.obs[13:16]), atol=5e-3)


def test_replay_builds_a_skill_export_on_the_env_it_trained_on(monkeypatch):
    # A `genjax export` of a skill expert records its env config: replay rebuilds that env
    # (here a cylinder, trained before the teacher inputs existed: they stay off) on MJX-jax,
    # not the task's defaults, which would observe 114 numbers and a box.
    import dataclasses

    from envs_mjx.core.config import to_dict
    from genjax.deploy import adapter
    from genjax.deploy.replay import make_our_task

    rec = to_dict(dataclasses.replace(envs_mjx.default_config("pick"), object_family="cylinder",
                                      grasp_check=False, grasp_candidates=32, impl="warp"))  # fmt: skip
    for k in ("obs_grasp_target", "obs_arm_joints"):
        del rec[k]
    monkeypatch.setattr(adapter, "CpuEnv", lambda env: env)  # the env, not its compiled twin
    cfg = {"metadata": {"skill": "pick", "env_config": rec}, "action_size": 6}
    env, raps = make_our_task("pick", cfg, False, {"num_clutter": 0})
    assert raps is None and env.config.impl == "jax" and env.config.object_family == "cylinder"
    assert not env.config.obs_grasp_target and env.observation_size == 98 - 5 * 2  # no clutter
