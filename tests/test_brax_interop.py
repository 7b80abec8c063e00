"""Interop: Brax's training wrappers and PPO run a few iterations on our envs (`to_brax`).

The default suite drives a pure-JAX task through the adapter (seconds); the MJX pick env,
whose reset/step compile four times inside Brax (~8 min on a 2-core CPU), is in the slow
suite."""

from __future__ import annotations

import functools

import jax
import numpy as np
import pytest

import envs_mjx
from envs_mjx.interop import to_brax


def _brax_ppo(env, episode_length: int):
    if not hasattr(jax, "device_put_replicated"):  # removed in JAX 0.10, Brax 0.14.2 calls it
        from jax._src import api

        jax.device_put_replicated = api.device_put_replicated
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    progress = []
    make_policy, params, metrics = ppo.train(
        environment=env, num_timesteps=64, episode_length=episode_length, num_envs=4,
        batch_size=4, num_minibatches=1, unroll_length=4, num_updates_per_batch=1, num_evals=2,
        num_eval_envs=4, seed=0, normalize_observations=True,
        network_factory=functools.partial(ppo_networks.make_ppo_networks,
                                          policy_hidden_layer_sizes=(16,), value_hidden_layer_sizes=(16,)),
        progress_fn=lambda step, m: progress.append((step, m)),
    )  # fmt: skip
    assert len(progress) >= 1
    assert np.isfinite(float(metrics["eval/episode_reward"]))
    obs = jax.jit(env.reset)(jax.random.PRNGKey(0)).obs  # one compile: eager MJX was 2.3x slower
    act, _ = make_policy(params, deterministic=True)(obs[None], jax.random.PRNGKey(0))
    assert act.shape == (1, env.action_size) and np.all(np.isfinite(np.asarray(act)))
    return metrics


def test_brax_ppo_runs_on_an_adapted_task():
    from test_ppo_pointmass import PointMass

    ours = PointMass(episode_length=8)
    env = to_brax(ours)
    assert (env.observation_size, env.action_size) == (ours.observation_size, ours.action_size)
    # The adapter steps our task: the same state and reward as stepping it directly.
    s = ours.reset(jax.random.PRNGKey(1))
    a = jax.numpy.array([0.5, -0.25])
    want, got = ours.step(s, a), env.step(env.reset(jax.random.PRNGKey(1)), a)
    np.testing.assert_allclose(np.asarray(got.obs), np.asarray(want.obs))
    np.testing.assert_allclose(float(got.reward), float(want.reward))
    np.testing.assert_allclose(np.asarray(got.pipeline_state["pos"]), np.asarray(want.data["pos"]))
    metrics = _brax_ppo(env, episode_length=8)
    # 8-step episodes of a dense approach reward: the evaluation's return is a real number
    # of the task (|return| <= 8 steps x (10 x 0.1 x sqrt(2) + 1)), not Brax's zero default.
    assert 0 < abs(float(metrics["eval/episode_reward"])) <= 8 * (10 * 0.1 * 2**0.5 + 1)


@pytest.mark.slow
def test_brax_ppo_runs_on_pick():
    env = to_brax(envs_mjx.make("pick", grasp_check=False, num_clutter=0, num_obstacles=0,
                                grasp_candidates=64, close_steps=2, lift_steps=2))  # fmt: skip
    _brax_ppo(env, episode_length=8)
