"""PPO objectives (rl_games flavour) and GAE, as pure module-level functions.

GAE runs as a reverse `lax.scan` over time and keeps termination and truncation apart:
a terminated step does not bootstrap; a truncated step bootstraps with the value of the
pre-reset observation (`info['final_obs']`); both stop the advantage trace at the episode
boundary. The total loss is rl_games':

    L = L_clip + 0.5 * value_loss_coef * L_value - entropy_coef * H + bounds_loss_coef * L_bounds
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from genjax.rl.ppo.networks import PPONetworks, gaussian_entropy, gaussian_kl, gaussian_log_prob

#: rl_games' soft bound on the action mean (actions are clipped to [-1, 1] when acting).
SOFT_BOUND = 1.1


def compute_gae(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    dones: jax.Array,
    terminations: jax.Array,
    gamma: float,
    gae_lambda: float,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimates over a time-major rollout.

    Args (all float32 [T, ...], time first):
      rewards: r_t.
      values: V(s_t).
      next_values: V(s'_t) of the successor *before* any auto-reset (the value of
        `info['final_obs']`): equals V(s_{t+1}) inside an episode, V(last obs) at a
        truncation, ignored at a termination.
      dones: 1 where the episode ended at t (termination or truncation).
      terminations: 1 where it ended in a terminal state (no bootstrap).
    Returns:
      (advantages, returns = advantages + values), float32 [T, ...].

    delta_t = r_t + gamma * (1 - term_t) * V(s'_t) - V(s_t)
    A_t     = delta_t + gamma * lambda * (1 - done_t) * A_{t+1}
    """
    deltas = rewards + gamma * (1.0 - terminations) * next_values - values

    def body(adv_next: jax.Array, x: tuple[jax.Array, jax.Array]):
        delta, done = x
        adv = delta + gamma * gae_lambda * (1.0 - done) * adv_next
        return adv, adv

    _, advantages = jax.lax.scan(body, jnp.zeros_like(values[0]), (deltas, dones), reverse=True)
    return advantages, advantages + values


def clipped_surrogate_loss(
    log_prob: jax.Array, old_log_prob: jax.Array, advantages: jax.Array, clip_eps: float
) -> tuple[jax.Array, jax.Array]:
    """PPO-clip: mean(max(-A r, -A clip(r, 1-eps, 1+eps))), r = exp(logp - logp_old).

    Returns (loss [], fraction of samples whose ratio was clipped []).
    """
    ratio = jnp.exp(log_prob - old_log_prob)
    surr1 = advantages * ratio
    surr2 = advantages * jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    loss = jnp.mean(jnp.maximum(-surr1, -surr2))
    clip_frac = jnp.mean((jnp.abs(ratio - 1.0) > clip_eps).astype(jnp.float32))
    return loss, clip_frac


def clipped_value_loss(
    values: jax.Array, old_values: jax.Array, returns: jax.Array, clip_eps: float
) -> jax.Array:
    """rl_games clipped value loss: mean(max((v - R)^2, (v_old + clip(v - v_old) - R)^2))."""
    v_clipped = old_values + jnp.clip(values - old_values, -clip_eps, clip_eps)
    return jnp.mean(jnp.maximum(jnp.square(values - returns), jnp.square(v_clipped - returns)))


def bounds_loss(mean: jax.Array, soft_bound: float = SOFT_BOUND) -> jax.Array:
    """rl_games bounds loss: mean over samples of sum_a relu(|mu_a| - bound)^2."""
    high = jnp.square(jnp.maximum(mean - soft_bound, 0.0))
    low = jnp.square(jnp.minimum(mean + soft_bound, 0.0))
    return jnp.mean(jnp.sum(high + low, axis=-1))


def ppo_loss(
    params: dict,
    batch: dict[str, jax.Array],
    old_log_std: jax.Array,
    obs_stats: Any,
    networks: PPONetworks,
    *,
    clip_eps: float,
    value_loss_coef: float,
    entropy_coef: float,
    bounds_loss_coef: float,
    clip_value: bool = True,
    head_entropy_coef: float = 0.0,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Total PPO loss on one minibatch.

    `batch` holds float32 arrays with leading dim N: `obs` [N, D] raw observations,
    `raw_action` [N, A] unclipped sampled actions, `log_prob` [N] and `mean` [N, A] of the
    behaviour policy, `advantages` [N] (already normalised if wanted), `returns` [N] and
    `values` [N] (both in the value net's *normalised* units). `old_log_std` [A] is the
    behaviour policy's log-std. `head_entropy_coef` adds an entropy bonus on the network's
    head dims alone (`NetworkConfig.head_size`, e.g. RAPS's primitive choice). Returns
    (loss [], metrics).
    """
    mean, log_std = networks.policy_apply(params["policy"], obs_stats, batch["obs"])
    log_prob = gaussian_log_prob(batch["raw_action"], mean, log_std)
    pg_loss, clip_frac = clipped_surrogate_loss(
        log_prob, batch["log_prob"], batch["advantages"], clip_eps
    )
    values = networks.value_apply(params["value"], obs_stats, batch["obs"])
    if clip_value:
        v_loss = clipped_value_loss(values, batch["values"], batch["returns"], clip_eps)
    else:
        v_loss = jnp.mean(jnp.square(values - batch["returns"]))
    entropy = jnp.mean(gaussian_entropy(jnp.broadcast_to(log_std, mean.shape)))
    b_loss = bounds_loss(mean)
    total = (
        pg_loss
        + 0.5 * value_loss_coef * v_loss
        - entropy_coef * entropy
        + bounds_loss_coef * b_loss
    )
    head = int(networks.config.head_size)
    if head:
        head_entropy = gaussian_entropy(jnp.broadcast_to(log_std, mean.shape)[..., :head])
        head_entropy = jnp.mean(head_entropy)
        total = total - head_entropy_coef * head_entropy
    # KL(new || old), rl_games' statistic for the adaptive learning rate; no gradient.
    kl = jnp.mean(
        gaussian_kl(
            jax.lax.stop_gradient(mean),
            jax.lax.stop_gradient(jnp.broadcast_to(log_std, mean.shape)),
            batch["mean"],
            jnp.broadcast_to(old_log_std, mean.shape),
        )
    )
    metrics = {
        "loss/total": total,
        "loss/policy": pg_loss,
        "loss/value": v_loss,
        "loss/entropy": entropy,
        "loss/bounds": b_loss,
        **({"loss/head_entropy": head_entropy} if head else {}),
        "clip_fraction": clip_frac,
        "kl": kl,
    }
    return total, metrics
