"""Golden values for GAE, the PPO loss terms, the adaptive learning rate and normalisers."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from genjax.normalize import denormalize, init_stats, normalize, update_stats
from genjax.rl.ppo import losses
from genjax.rl.ppo.networks import (
    NetworkConfig,
    gaussian_entropy,
    gaussian_kl,
    gaussian_log_prob,
    make_ppo_networks,
)

HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)  # 0.9189385


def _gae_loop(rewards, values, next_values, dones, terms, gamma, lam):
    """Reference: the textbook backward loop in plain Python."""
    T, B = rewards.shape
    adv = np.zeros((T, B))
    for b in range(B):
        a = 0.0
        for t in reversed(range(T)):
            delta = rewards[t, b] + gamma * (1 - terms[t, b]) * next_values[t, b] - values[t, b]
            a = delta + gamma * lam * (1 - dones[t, b]) * a
            adv[t, b] = a
    return adv, adv + values


def test_gae_golden_termination_and_truncation():
    # Column 0 terminates at t=1, column 1 truncates at t=1 (V(final_obs)=3.0 bootstraps).
    gamma, lam = 0.9, 0.5  # gamma*lam = 0.45
    rewards = np.array([[1, 1], [2, 2], [3, 3], [4, 4]], np.float32)
    values = np.array([[0.5, 0.5], [1.0, 1.0], [1.5, 1.5], [2.0, 2.0]], np.float32)
    # V(s'_t): t0 -> V(s1)=1.0; t1 -> ignored (9.0) when terminal / V(final_obs)=3.0 when
    # truncated; t2 -> V(s3)=2.0; t3 -> bootstrap V(s4)=2.5.
    next_values = np.array([[1.0, 1.0], [9.0, 3.0], [2.0, 2.0], [2.5, 2.5]], np.float32)
    dones = np.array([[0, 0], [1, 1], [0, 0], [0, 0]], np.float32)
    terms = np.array([[0, 0], [1, 0], [0, 0], [0, 0]], np.float32)
    adv, ret = jax.jit(losses.compute_gae, static_argnums=(5, 6))(
        rewards, values, next_values, dones, terms, gamma, lam
    )
    # deltas: t0 = 1 + .9*1 - .5 = 1.4; t2 = 3 + .9*2 - 1.5 = 3.3; t3 = 4 + .9*2.5 - 2 = 4.25
    #   t1 terminal = 2 + 0 - 1 = 1.0;  t1 truncated = 2 + .9*3 - 1 = 3.7
    # A3 = 4.25; A2 = 3.3 + .45*4.25 = 5.2125; A1 = delta1 (trace cut by done)
    # A0 = 1.4 + .45*A1 -> terminal 1.85, truncated 1.4 + .45*3.7 = 3.065
    expected_adv = np.array([[1.85, 3.065], [1.0, 3.7], [5.2125, 5.2125], [4.25, 4.25]])
    np.testing.assert_allclose(adv, expected_adv, rtol=1e-6)
    np.testing.assert_allclose(ret, expected_adv + values, rtol=1e-6)


def test_gae_scan_matches_python_loop():
    rng = np.random.default_rng(0)
    T, B = 17, 5
    rewards = rng.normal(size=(T, B)).astype(np.float32)
    values = rng.normal(size=(T, B)).astype(np.float32)
    next_values = rng.normal(size=(T, B)).astype(np.float32)
    dones = (rng.random((T, B)) < 0.2).astype(np.float32)
    terms = dones * (rng.random((T, B)) < 0.5)
    adv, ret = losses.compute_gae(rewards, values, next_values, dones, terms, 0.99, 0.95)
    ref_adv, ref_ret = _gae_loop(rewards, values, next_values, dones, terms, 0.99, 0.95)
    np.testing.assert_allclose(adv, ref_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, ref_ret, rtol=1e-5, atol=1e-5)


def test_surrogate_value_bounds_golden():
    # ratios r = [1.5, 0.5, 1.1], A = [1, -1, 2], eps = 0.2
    #   s0: max(-1.5, -1.2) = -1.2;  s1: max(0.5, 0.8) = 0.8;  s2: max(-2.2, -2.2) = -2.2
    #   mean = -2.6 / 3; clipped: s0, s1 -> 2/3
    logp_old = jnp.zeros(3)
    logp = jnp.log(jnp.array([1.5, 0.5, 1.1]))
    loss, frac = losses.clipped_surrogate_loss(logp, logp_old, jnp.array([1.0, -1.0, 2.0]), 0.2)
    np.testing.assert_allclose(loss, -2.6 / 3, rtol=1e-6)
    np.testing.assert_allclose(frac, 2 / 3, rtol=1e-6)
    # v = [1, 0], v_old = [.5, .1], R = [2, -1]:
    #   s0: max((1-2)^2, (.5+.2-2)^2) = max(1, 1.69) = 1.69;  s1: max(1, (.1-.1+1)^2) = 1
    v = losses.clipped_value_loss(
        jnp.array([1.0, 0.0]), jnp.array([0.5, 0.1]), jnp.array([2.0, -1.0]), 0.2
    )
    np.testing.assert_allclose(v, (1.69 + 1.0) / 2, rtol=1e-6)
    # means [[1.5, -.5], [0, -2.1]]: (1.5-1.1)^2 = .16 and (-2.1+1.1)^2 = 1 -> mean .58
    b = losses.bounds_loss(jnp.array([[1.5, -0.5], [0.0, -2.1]]))
    np.testing.assert_allclose(b, 0.58, rtol=1e-6)


def test_gaussian_helpers_golden():
    # log N(1; 0, 1) = -1/2 - log(2 pi)/2
    np.testing.assert_allclose(
        gaussian_log_prob(jnp.ones((1,)), jnp.zeros((1,)), jnp.zeros((1,))),
        -0.5 - HALF_LOG_2PI,
        rtol=1e-6,
    )
    # H = log(sigma) + log(2 pi e)/2 = 0.5 + log(2 pi)/2 per dim
    np.testing.assert_allclose(
        gaussian_entropy(jnp.zeros((2,))), 2 * (0.5 + HALF_LOG_2PI), rtol=1e-6
    )
    # KL(N(1,1) || N(0,2^2)) = log 2 + (1 + 1) / 8 - 1/2
    kl = gaussian_kl(
        jnp.ones((1,)), jnp.zeros((1,)), jnp.zeros((1,)), jnp.log(2.0) * jnp.ones((1,))
    )
    np.testing.assert_allclose(kl, math.log(2) + 0.25 - 0.5, rtol=1e-6)


def test_ppo_loss_golden():
    # Linear nets (no hidden layers): mean = 2*obs, log_std = 0, value = obs + 0.5.
    nets = make_ppo_networks(1, 1, NetworkConfig(policy_hidden=(), value_hidden=()))
    params = nets.init(jax.random.PRNGKey(0))
    params = {
        "policy": {
            "params": {
                "log_std": jnp.zeros(1),
                "mlp": {"hidden_0": {"kernel": jnp.full((1, 1), 2.0), "bias": jnp.zeros(1)}},
            }
        },
        "value": {
            "params": {"mlp": {"hidden_0": {"kernel": jnp.ones((1, 1)), "bias": jnp.full(1, 0.5)}}}
        },
    }
    assert jax.tree.structure(params) == jax.tree.structure(nets.init(jax.random.PRNGKey(0)))
    stats = init_stats((1,))  # mean 0, var 1: normalisation is the identity (to 5e-9)
    obs = jnp.array([[0.5], [-1.0]])  # -> mean [1, -2], value [1, -0.5]
    raw = jnp.array([[1.5], [-2.0]])
    # new log-probs: s0 z = .5 -> -.125 - c; s1 z = 0 -> -c  (c = log(2 pi)/2)
    new_logp = jnp.array([-0.125 - HALF_LOG_2PI, -HALF_LOG_2PI])
    batch = {
        "obs": obs,
        "raw_action": raw,
        "log_prob": new_logp - jnp.log(jnp.array([1.5, 0.5])),  # ratios 1.5, 0.5
        "mean": jnp.array([[0.5], [-2.0]]),
        "advantages": jnp.array([1.0, -1.0]),
        "returns": jnp.array([2.0, -1.0]),
        "values": jnp.array([0.5, 0.1]),
    }
    total, m = losses.ppo_loss(
        params,
        batch,
        jnp.zeros(1),
        stats,
        nets,
        clip_eps=0.2,
        value_loss_coef=4.0,
        entropy_coef=0.01,
        bounds_loss_coef=1e-4,
    )
    # policy: s0 max(-1.5, -1.2) = -1.2, s1 max(.5, .8) = .8 -> -0.2
    # value: s0 max(1, (.7-2)^2=1.69) = 1.69; s1 max(.25, (-.1+1)^2=.81) = .81 -> 1.25
    # entropy .5 + c = 1.4189385; bounds: s1 (-2+1.1)^2 = .81 -> .405
    # total = -0.2 + 0.5*4*1.25 - 0.01*1.4189385 + 1e-4*0.405 = 2.285851115
    # kl(new||old): s0 (1 + (1-.5)^2)/2 - .5 = .125, s1 0 -> .0625
    np.testing.assert_allclose(m["loss/policy"], -0.2, rtol=1e-5)
    np.testing.assert_allclose(m["loss/value"], 1.25, rtol=1e-5)
    np.testing.assert_allclose(m["loss/entropy"], 0.5 + HALF_LOG_2PI, rtol=1e-6)
    np.testing.assert_allclose(m["loss/bounds"], 0.405, rtol=1e-5)
    np.testing.assert_allclose(total, 2.285851115, rtol=1e-5)
    np.testing.assert_allclose(m["kl"], 0.0625, rtol=1e-5)


def test_adaptive_lr_rule():
    from genjax.rl.ppo.train import PPOConfig, adapt_learning_rate

    cfg = PPOConfig()  # kl_threshold .008: shrink above .016, grow below .004
    np.testing.assert_allclose(adapt_learning_rate(1e-3, 0.02, cfg), 1e-3 / 1.5, rtol=1e-6)
    np.testing.assert_allclose(adapt_learning_rate(1e-3, 0.003, cfg), 1.5e-3, rtol=1e-6)
    np.testing.assert_allclose(adapt_learning_rate(1e-3, 0.008, cfg), 1e-3, rtol=1e-6)
    np.testing.assert_allclose(adapt_learning_rate(1e-2, 0.0, cfg), 1e-2, rtol=1e-6)  # clamp
    np.testing.assert_allclose(adapt_learning_rate(1e-6, 1.0, cfg), 1e-6, rtol=1e-6)


def test_running_stats_merge_equals_full_batch():
    rng = np.random.default_rng(1)
    a = rng.normal(3.0, 2.0, size=(100, 4)).astype(np.float32)
    b = rng.normal(-1.0, 0.5, size=(7, 13, 4)).astype(np.float32)  # extra batch axis
    s = update_stats(update_stats(init_stats(4), a), b)
    full = np.concatenate([a, b.reshape(-1, 4)])
    np.testing.assert_allclose(s.mean, full.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(s.var, full.var(0), rtol=1e-4)
    assert float(s.count) == 191
    y = normalize(s, full)
    assert float(jnp.max(jnp.abs(y))) <= 5.0
    np.testing.assert_allclose(denormalize(s, normalize(s, full, clip=None)), full, atol=1e-4)
    # an all-masked batch leaves the statistics untouched
    s2 = update_stats(s, b, mask=jnp.zeros((7, 13)))
    np.testing.assert_array_equal(s2.mean, s.mean)


def test_head_log_std_init_and_head_entropy_bonus():
    """`head_size` dims (RAPS's one-hot primitive choice) start at their own log-std and
    get `head_entropy_coef` on top of the loss: golden init values and loss difference
    (coef x mean head entropy), and its gradient reaches the head's log-std alone."""
    import pytest

    from envs_mjx.core.config import ConfigError

    cfg = NetworkConfig(policy_hidden=(4,), value_hidden=(4,), init_log_std=-1.0, head_size=2,
                        head_init_log_std=0.5)  # fmt: skip
    nets = make_ppo_networks(3, 5, cfg)
    params = nets.init(jax.random.PRNGKey(0))
    np.testing.assert_allclose(params["policy"]["params"]["log_std"], [0.5, 0.5, -1, -1, -1])
    same = make_ppo_networks(3, 5, NetworkConfig(init_log_std=-1.0, head_size=2))
    np.testing.assert_allclose(same.init(jax.random.PRNGKey(0))["policy"]["params"]["log_std"],
                               [-1.0] * 5)  # fmt: skip
    with pytest.raises(ConfigError, match="^head_size"):
        make_ppo_networks(3, 1, cfg)
    from genjax.rl.ppo.train import PPOConfig, check_config

    with pytest.raises(ConfigError, match="^head_entropy_coef"):
        check_config(PPOConfig(head_entropy_coef=0.1), 1)
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    batch = {
        "obs": jax.random.normal(k[0], (6, 3)),
        "raw_action": jax.random.normal(k[1], (6, 5)),
        "log_prob": jnp.full(6, -7.0),
        "mean": jnp.zeros((6, 5)),
        "advantages": jax.random.normal(k[2], (6,)),
        "returns": jnp.ones(6),
        "values": jnp.zeros(6),
    }
    kw = dict(clip_eps=0.2, value_loss_coef=4.0, entropy_coef=0.0, bounds_loss_coef=1e-4)

    def loss(p, coef):
        return losses.ppo_loss(p, batch, params["policy"]["params"]["log_std"], init_stats((3,)),
                               nets, head_entropy_coef=coef, **kw)  # fmt: skip

    (l0, _), (l1, m1) = loss(params, 0.0), loss(params, 0.3)
    head_h = 2 * (0.5 + 0.5 * math.log(2 * math.pi * math.e))  # 2 dims at log-std 0.5
    np.testing.assert_allclose(m1["loss/head_entropy"], head_h, rtol=1e-6)
    np.testing.assert_allclose(l0 - l1, 0.3 * head_h, rtol=1e-5)
    g0, g1 = (jax.grad(lambda p, c=c: loss(p, c)[0])(params) for c in (0.0, 0.3))
    dg = np.asarray(g1["policy"]["params"]["log_std"] - g0["policy"]["params"]["log_std"])
    np.testing.assert_allclose(dg, [-0.3, -0.3, 0.0, 0.0, 0.0], atol=1e-6)
