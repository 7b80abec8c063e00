"""PPO actor and critic (rl_games style) and the policy function shared by every consumer.

The actor is an MLP producing the mean of a diagonal Gaussian whose log-std is a single
learned, state-independent parameter vector (rl_games `fixed_sigma`). The critic is a
separate MLP predicting the *normalised* return (see `genjax.normalize`). Both read the
observation normalised by running statistics and clipped to +-`obs_clip`.

`PPONetworks.make_inference_fn(params, deterministic)` builds the one policy function used by
training rollouts, evaluation, export and the CPU adapter; actions are clipped to [-1, 1]
only there (the loss sees unclipped Gaussian samples).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from envs_mjx.core.config import ConfigError, field
from genjax.nets.mlp import MLP
from genjax.normalize import RunningStats, normalize

Params = Any
#: `policy(obs float32 [B, obs_dim], key) -> (action float32 [B, act_dim] in [-1, 1], extras)`
PolicyFn = Callable[[jax.Array, jax.Array], tuple[jax.Array, dict]]

_LOG_2PI_E = math.log(2.0 * math.pi * math.e)
_LOG_2PI = math.log(2.0 * math.pi)


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Sizes and activation of the PPO networks (ManipGen code: [256, 128, 64], ELU)."""

    policy_hidden: tuple[int, ...] = field(
        (256, 128, 64), doc="hidden layer widths of the policy MLP", low=1
    )
    value_hidden: tuple[int, ...] = field(
        (256, 128, 64), doc="hidden layer widths of the value MLP", low=1
    )
    activation: str = field("elu", doc="hidden activation", choices=("elu", "relu", "tanh", "silu"))
    init_log_std: float = field(
        0.0,
        doc="initial value of the state-independent log-std (rl_games sigma_init 0)",
        low=-5.0,
        high=2.0,
    )
    obs_clip: float = field(5.0, doc="normalised observations are clipped to +-obs_clip", low=0.1)
    head_size: int = field(
        0,
        doc="the first head_size action dims (e.g. RAPS's one-hot primitive logits) form a "
        "head with its own initial log-std (head_init_log_std) and entropy bonus (PPO's "
        "head_entropy_coef); 0: none",
        low=0,
    )
    head_init_log_std: float | None = field(
        None, doc="initial log-std of the head dims (None: init_log_std)", low=-5.0, high=2.0
    )


class GaussianPolicy(nn.Module):
    """obs (normalised) float32 [..., D] -> (mean float32 [..., A], log_std float32 [A])."""

    hidden: Sequence[int]
    action_size: int
    activation: str = "elu"
    init_log_std: float = 0.0
    head_size: int = 0  # the first head_size dims start at head_init_log_std
    head_init_log_std: float = 0.0

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        mean = MLP(tuple(self.hidden) + (self.action_size,), self.activation, name="mlp")(obs)

        def init(key, shape, dtype=jnp.float32):
            head = jnp.arange(shape[0]) < self.head_size
            return jnp.where(head, self.head_init_log_std, self.init_log_std).astype(dtype)

        log_std = self.param("log_std", init, (self.action_size,))
        return mean, log_std


class ValueNet(nn.Module):
    """obs (normalised) float32 [..., D] -> normalised value float32 [...]."""

    hidden: Sequence[int]
    activation: str = "elu"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return MLP(tuple(self.hidden) + (1,), self.activation, name="mlp")(obs)[..., 0]


def gaussian_log_prob(x: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """log N(x; mean, exp(log_std)^2) summed over the last axis: float32 [...]."""
    z = (x - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * jnp.square(z) - log_std - 0.5 * _LOG_2PI, axis=-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
    """Entropy of a diagonal Gaussian, summed over the last axis (nats)."""
    return jnp.sum(log_std + 0.5 * _LOG_2PI_E, axis=-1)


def gaussian_kl(
    mean_p: jax.Array, log_std_p: jax.Array, mean_q: jax.Array, log_std_q: jax.Array
) -> jax.Array:
    """KL(p || q) of diagonal Gaussians, summed over the last axis: float32 [...]."""
    var_p = jnp.exp(2.0 * log_std_p)
    var_q = jnp.exp(2.0 * log_std_q)
    kl = log_std_q - log_std_p + (var_p + jnp.square(mean_p - mean_q)) / (2.0 * var_q) - 0.5
    return jnp.sum(kl, axis=-1)


def _gaussian_noise(key: jax.Array, like: jax.Array) -> jax.Array:
    """Standard normal noise shaped like `like`; per-row when `key` has one key per row."""
    if key.ndim == like.ndim:  # raw keys [B, 2] for a batch [B, A]
        return jax.vmap(lambda k: jax.random.normal(k, like.shape[1:], like.dtype))(key)
    return jax.random.normal(key, like.shape, like.dtype)


@dataclasses.dataclass(frozen=True)
class PPONetworks:
    """The actor/critic pair for one (obs_size, action_size).

    Parameters are a dict `{'policy': flax variables, 'value': flax variables}`; inference
    parameters are the pair `(obs_stats: RunningStats, policy_variables)`.
    """

    obs_size: int
    action_size: int
    config: NetworkConfig
    policy: GaussianPolicy
    value: ValueNet

    def init(self, key: jax.Array) -> dict:
        """Fresh parameters `{'policy': ..., 'value': ...}`."""
        kp, kv = jax.random.split(key)
        dummy = jnp.zeros((1, self.obs_size), jnp.float32)
        return {"policy": self.policy.init(kp, dummy), "value": self.value.init(kv, dummy)}

    def policy_apply(
        self, policy_params: Params, obs_stats: RunningStats, obs: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        """Raw obs float32 [..., D] -> (mean float32 [..., A], log_std float32 [A])."""
        x = normalize(obs_stats, obs, self.config.obs_clip)
        return self.policy.apply(policy_params, x)

    def value_apply(
        self, value_params: Params, obs_stats: RunningStats, obs: jax.Array
    ) -> jax.Array:
        """Raw obs float32 [..., D] -> *normalised* value float32 [...]."""
        x = normalize(obs_stats, obs, self.config.obs_clip)
        return self.value.apply(value_params, x)

    def make_inference_fn(
        self, params: tuple[RunningStats, Params], deterministic: bool = False
    ) -> PolicyFn:
        """The policy `(obs [B, D], key) -> (action [B, A] clipped to [-1, 1], extras)`.

        `key` is one PRNG key, or one per row (uint32 [B, 2]: the sample then does not depend
        on how the batch is split across devices). Deterministic: the clipped mean, extras `{}`. Stochastic: a Gaussian sample, extras
        `{'raw_action': unclipped sample, 'log_prob': float32 [B], 'mean': float32 [B, A]}`
        (what PPO stores; the env only ever sees the clipped action).
        """
        obs_stats, policy_params = params

        def policy(obs: jax.Array, key: jax.Array) -> tuple[jax.Array, dict]:
            mean, log_std = self.policy_apply(policy_params, obs_stats, obs)
            if deterministic:
                return jnp.clip(mean, -1.0, 1.0), {}
            raw = mean + jnp.exp(log_std) * _gaussian_noise(key, mean)
            extras = {
                "raw_action": raw,
                "log_prob": gaussian_log_prob(raw, mean, log_std),
                "mean": mean,
            }
            return jnp.clip(raw, -1.0, 1.0), extras

        return policy


def make_ppo_networks(
    obs_size: int, action_size: int, config: NetworkConfig | None = None
) -> PPONetworks:
    """Builds the PPO actor/critic for `obs_size`-D observations and `action_size`-D actions."""
    config = NetworkConfig() if config is None else config
    if config.head_size > action_size:
        raise ConfigError(
            f"head_size: {config.head_size} is more than the action size ({action_size})"
        )
    head_std = config.init_log_std if config.head_init_log_std is None else config.head_init_log_std
    return PPONetworks(
        obs_size=int(obs_size),
        action_size=int(action_size),
        config=config,
        policy=GaussianPolicy(
            tuple(config.policy_hidden),
            int(action_size),
            config.activation,
            config.init_log_std,
            int(config.head_size),
            float(head_std),
        ),
        value=ValueNet(tuple(config.value_hidden), config.activation),
    )
