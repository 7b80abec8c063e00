"""Interop: Brax's training wrappers and PPO run a few iterations on our pick env."""

from __future__ import annotations

import functools

import jax
import numpy as np

import envs_mjx
from envs_mjx.interop import to_brax


def test_brax_ppo_runs_on_pick():
    if not hasattr(jax, "device_put_replicated"):  # removed in JAX 0.10, Brax 0.14.2 calls it
        from jax._src import api

        jax.device_put_replicated = api.device_put_replicated
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    env = to_brax(envs_mjx.make("pick", grasp_check=False, num_clutter=0, num_obstacles=0,
                                grasp_candidates=64, close_steps=2, lift_steps=2))
    progress = []
    make_policy, params, metrics = ppo.train(
        environment=env, num_timesteps=64, episode_length=8, num_envs=4, batch_size=4,
        num_minibatches=1, unroll_length=4, num_updates_per_batch=1, num_evals=2,
        num_eval_envs=4, seed=0, normalize_observations=True,
        network_factory=functools.partial(ppo_networks.make_ppo_networks,
                                          policy_hidden_layer_sizes=(16,), value_hidden_layer_sizes=(16,)),
        progress_fn=lambda step, m: progress.append((step, m)),
    )
    assert len(progress) >= 1
    assert np.isfinite(float(metrics["eval/episode_reward"]))
    obs = jax.jit(env.reset)(jax.random.PRNGKey(0)).obs  # one compile: eager MJX was 2.3x slower
    act, _ = make_policy(params, deterministic=True)(obs[None], jax.random.PRNGKey(0))
    assert act.shape == (1, env.action_size) and np.all(np.isfinite(np.asarray(act)))
