"""Gaussian-mixture action heads (robomimic GMM style): K diagonal Gaussians over actions.

`GMMHead` maps a feature vector to mixture logits, means and standard deviations
(softplus + `min_std`, robomimic's default); `gmm_log_prob` is the exact mixture
log-density (log-sum-exp over modes), `gmm_sample` draws from it, `gmm_mode_mean` returns
the mean of the most probable mode (the deterministic action). Used by Neural MP (5 modes
over delta joint angles) and OPTIMUS.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp


class GMMParams(NamedTuple):
    """Mixture parameters: logits [..., K], means [..., K, D], stds [..., K, D] (> 0)."""

    logits: jax.Array
    means: jax.Array
    stds: jax.Array


class GMMHead(nn.Module):
    """float32 [..., F] -> `GMMParams` with `num_modes` modes over `action_dim` dims."""

    num_modes: int = 5
    action_dim: int = 7
    min_std: float = 1e-4

    @nn.compact
    def __call__(self, x: jax.Array) -> GMMParams:
        k, d = self.num_modes, self.action_dim
        lead = x.shape[:-1]
        means = nn.Dense(k * d, name="means")(x).reshape(lead + (k, d))
        stds = nn.softplus(nn.Dense(k * d, name="stds")(x)).reshape(lead + (k, d)) + self.min_std
        logits = nn.Dense(k, name="logits")(x)
        return GMMParams(logits, means, stds)


def gmm_log_prob(params: GMMParams, x: jax.Array) -> jax.Array:
    """log p(x) [...] of actions `x` [..., D] under the mixture."""
    z = (x[..., None, :] - params.means) / params.stds
    comp = -0.5 * jnp.sum(z * z, -1) - jnp.sum(jnp.log(params.stds), -1)
    comp = comp - 0.5 * params.means.shape[-1] * math.log(2.0 * math.pi)
    log_w = jax.nn.log_softmax(params.logits, axis=-1)
    return jax.nn.logsumexp(log_w + comp, axis=-1)


def gmm_sample(params: GMMParams, key: jax.Array) -> jax.Array:
    """One sample [..., D] per leading index."""
    k_mode, k_noise = jax.random.split(key)
    mode = jax.random.categorical(k_mode, params.logits, axis=-1)  # [...]
    pick = lambda a: jnp.take_along_axis(a, mode[..., None, None], axis=-2)[..., 0, :]
    mean, std = pick(params.means), pick(params.stds)
    return mean + std * jax.random.normal(k_noise, mean.shape, mean.dtype)


def _mean_of(params: GMMParams, mode: jax.Array) -> jax.Array:
    """Mean [..., D] of mode index `mode` [...]."""
    return jnp.take_along_axis(params.means, mode[..., None, None], axis=-2)[..., 0, :]


def gmm_sampled_mode_mean(params: GMMParams, key: jax.Array) -> jax.Array:
    """Mean [..., D] of a mode drawn from the mixture weights: robomimic's low-noise
    evaluation (`low_noise_eval`: every std set to 1e-4, then a sample), without the noise."""
    return _mean_of(params, jax.random.categorical(key, params.logits, axis=-1))


def gmm_mode_mean(params: GMMParams) -> jax.Array:
    """Mean [..., D] of the highest-weight mode (deterministic action)."""
    return _mean_of(params, jnp.argmax(params.logits, axis=-1))


__all__ = [
    "GMMHead",
    "GMMParams",
    "gmm_log_prob",
    "gmm_mode_mean",
    "gmm_sample",
    "gmm_sampled_mode_mean",
]
