"""On-device, data-parallel PPO (rl_games flavour, ManipGen hyper-parameters).

One *update* = an unroll of `unroll_length` steps in every env, GAE, then `num_epochs`
passes of minibatch SGD. `updates_per_call` updates run as one jitted `lax.scan` so the
host only wakes up between calls (logging, evaluation, checkpoints). Everything inside a
call runs under `jax.shard_map` over a 1-D mesh `('dp',)` of local devices: envs and
minibatches are split across devices, gradients, KL and normaliser statistics are averaged
with collectives, and parameters stay replicated. One device is the same code path.

Learning-rate schedule: rl_games' adaptive KL rule, applied after every minibatch
(rl_games "legacy") or after every epoch ("standard"): lr /= 1.5 if kl > 2 kl_threshold,
lr *= 1.5 if kl < kl_threshold / 2, clamped to [min_lr, max_lr].
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from envs_mjx.core.config import ConfigError, field, to_dict, validate
from envs_mjx.core.env import Env, State
from envs_mjx.core.wrappers import RandomizationFn, wrap_for_training
from genjax.atomic import write_json
from genjax.normalize import RunningStats, denormalize, init_stats, normalize, update_stats
from genjax.rl.ppo import acting, losses
from genjax.rl.ppo.networks import NetworkConfig, PolicyFn, PPONetworks, make_ppo_networks

_AXIS = "dp"
ProgressFn = Callable[[int, dict[str, float]], None]


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters. Defaults are the ManipGen table + rl_games code values."""

    # Data collection.
    num_envs: int = field(8192, doc="parallel envs (all devices together)", low=1)
    unroll_length: int = field(32, doc="env steps per env per update (rollout horizon)", low=1)
    episode_length: int = field(
        0, doc="episode time limit in env steps; 0 = the task's own (ManipGen: 120)", low=0
    )
    action_repeat: int = field(1, doc="env steps per policy step", low=1)
    num_updates: int = field(500, doc="PPO updates (rl_games 'epochs'); ManipGen: 500 max", low=1)
    total_env_steps: int = field(
        0,
        doc="if > 0, overrides num_updates with ceil(total / (num_envs*unroll_length*action_repeat))",
        low=0,
    )
    # Optimisation.
    num_epochs: int = field(5, doc="SGD passes over each rollout (rl_games mini_epochs)", low=1)
    minibatch_size: int = field(
        16384,
        doc="transitions per minibatch (all devices together); must divide num_envs*unroll_length",
        low=1,
    )
    gamma: float = field(0.99, doc="discount factor", low=0.0, high=1.0)
    gae_lambda: float = field(0.95, doc="GAE lambda", low=0.0, high=1.0)
    clip_eps: float = field(
        0.2, doc="PPO ratio clip (also the value clip, rl_games e_clip)", low=0.0
    )
    clip_value: bool = field(True, doc="use the clipped value loss")
    learning_rate: float = field(5e-4, doc="initial Adam learning rate", low=0.0)
    lr_schedule: str = field(
        "adaptive", doc="'adaptive' (rl_games KL rule) or 'fixed'", choices=("adaptive", "fixed")
    )
    kl_threshold: float = field(
        0.008,
        doc="adaptive-lr KL target (rl_games code: 0.008; the thesis table says 0.16)",
        low=0.0,
    )
    kl_schedule_every: str = field(
        "minibatch",
        doc="apply the KL rule after every 'minibatch' (rl_games legacy) or 'epoch' (standard)",
        choices=("minibatch", "epoch"),
    )
    min_lr: float = field(1e-6, doc="lower clamp of the adaptive learning rate", low=0.0)
    max_lr: float = field(1e-2, doc="upper clamp of the adaptive learning rate", low=0.0)
    value_loss_coef: float = field(
        4.0, doc="critic coefficient c in L = L_pi + 0.5*c*L_v (rl_games critic_coef)", low=0.0
    )
    entropy_coef: float = field(0.0, doc="entropy bonus coefficient", low=0.0)
    head_entropy_coef: float = field(
        0.0,
        doc="entropy bonus on the network's head dims alone (network.head_size, e.g. RAPS's "
        "one-hot primitive choice), on top of entropy_coef",
        low=0.0,
    )
    bounds_loss_coef: float = field(
        1e-4, doc="penalty on action means outside [-1.1, 1.1]", low=0.0
    )
    max_grad_norm: float = field(1.0, doc="global gradient-norm clip", low=0.0)
    normalize_observations: bool = field(
        True, doc="running mean/std observation normalisation (clip +-5)"
    )
    loss_obs_stats: str = field(
        "rollout",
        doc="observation statistics the SGD epochs normalise with: 'rollout' = the ones the "
        "behaviour policy acted with (the KL and the ratio then measure the parameter change "
        "only; the rollout's data updates the statistics after the epochs), 'updated' = "
        "already merged with the rollout's data (Brax, rl_games; their drift alone gave "
        "KL 0.13 and 25 % clipped samples at a zero learning rate on pick)",
        choices=("rollout", "updated"),
    )
    normalize_value: bool = field(
        True, doc="value net predicts normalised returns (rl_games normalize_value)"
    )
    normalize_advantage: bool = field(True, doc="standardise advantages over each rollout")
    network: NetworkConfig = field(default_factory=NetworkConfig, doc="policy/value network sizes")
    # Execution.
    seed: int = field(0, doc="PRNG seed (params, env resets, action noise, shuffles)")
    num_devices: int = field(0, doc="local devices to shard over; 0 = all", low=0)
    updates_per_call: int = field(
        5, doc="updates per jitted call (host logs/checkpoints between calls)", low=1
    )
    eval_every: int = field(
        0, doc="evaluate every N updates (at call boundaries); 0 = only at the end", low=0
    )
    num_eval_episodes: int = field(
        0, doc="deterministic evaluation episodes; 0 = no evaluation", low=0
    )
    checkpoint_every: int = field(
        50,
        doc="checkpoint every N updates (at call boundaries) when a checkpoint dir is given",
        low=1,
    )
    checkpoint_env_state: bool = field(
        True,
        doc="store the env state in checkpoints (needed for a bit-exact resume; "
        "off: resumed runs start fresh episodes)",
    )
    keep_checkpoints: int = field(3, doc="how many recent checkpoints to keep", low=1)
    keep_best: bool = field(
        True,
        doc="return (and so export) the policy of the best held-out evaluation of this run "
        "(success rate, then return), not the last one (the thesis' save-best)",
    )
    early_stop_patience: int = field(
        0,
        doc="stop once this many updates have passed since the best held-out evaluation "
        "(success rate, then return) without a better one; 0 = never (thesis: 200 for "
        "pick/place, 100 for the others)",
        low=0,
    )
    max_seconds: float = field(
        0.0,
        doc="wall-clock budget: stop after the jitted call that reaches this many seconds "
        "since train() began (compile included), then run the final evaluation and "
        "checkpoint as at the last update; 0 = no limit",
        low=0.0,
    )

    def updates_total(self) -> int:
        """The number of updates this config trains for."""
        if self.total_env_steps > 0:
            per = self.num_envs * self.unroll_length * self.action_repeat
            return int(math.ceil(self.total_env_steps / per))
        return self.num_updates


def check_config(config: PPOConfig, num_devices: int) -> PPOConfig:
    """Field validation plus the cross-field rules of a run on `num_devices` devices."""
    validate(config)
    if config.num_envs % num_devices:
        raise ConfigError(
            f"num_envs: {config.num_envs} is not divisible by the {num_devices} devices"
        )
    batch = config.num_envs * config.unroll_length
    if batch % config.minibatch_size:
        raise ConfigError(
            f"minibatch_size: {config.minibatch_size} must divide num_envs*unroll_length={batch}"
        )
    if config.minibatch_size % num_devices:
        raise ConfigError(
            f"minibatch_size: {config.minibatch_size} is not divisible by the {num_devices} devices"
        )
    if config.min_lr > config.max_lr:
        raise ConfigError(f"min_lr: {config.min_lr} exceeds max_lr={config.max_lr}")
    if config.head_entropy_coef > 0 and config.network.head_size == 0:
        raise ConfigError("head_entropy_coef: set network.head_size (the head's action dims)")
    return config


@struct.dataclass
class TrainState:
    """Everything a PPO run carries between updates (replicated over devices).

    Attributes:
      params: `{'policy': ..., 'value': ...}` Flax variables.
      opt_state: optax state of `make_optimizer`.
      obs_stats: running observation statistics.
      value_stats: running return statistics (value normalisation).
      lr: float32 [] current learning rate.
      key: uint32 [2] PRNG key of the next update.
      update_step: int32 [] updates done so far.
    """

    params: Any
    opt_state: Any
    obs_stats: RunningStats
    value_stats: RunningStats
    lr: jax.Array
    key: jax.Array
    update_step: jax.Array


#: `fold_in` data of the evaluation key that re-scores the best policy (`keep_best`): past
#: any update count, so those episodes differ from every periodic evaluation's.
RESCORE_FOLD = 2**31 - 1

#: Sub-directory of `checkpoint_dir` holding the best evaluation's policy (`keep_best`).
BEST_DIR = "best"


class TrainResult(NamedTuple):
    """What `train` returns.

    `make_policy(params, deterministic)` -> `PolicyFn`; `params` = (obs_stats,
    policy_variables) for it: the best evaluation's with `keep_best`, else the last;
    `metrics` are the last logged metrics (plus `eval/*` of the final evaluation);
    `best_metrics` the logged metrics of the update whose policy `params` holds when that is
    not the last (else None), plus `rescored/eval/*`: that policy evaluated again on fresh
    held-out episodes (its selecting evaluation is optimistic); `networks` and `state` (the
    last) give everything else.
    """

    make_policy: Callable[..., PolicyFn]
    params: tuple[RunningStats, Any]
    metrics: dict[str, float]
    networks: PPONetworks
    state: TrainState
    best_metrics: dict[str, float] | None = None


def make_optimizer(config: PPOConfig) -> optax.GradientTransformation:
    """Global-norm clip then Adam, the learning rate an injected (traced) hyper-parameter."""

    def chain(learning_rate):
        return optax.chain(
            optax.clip_by_global_norm(config.max_grad_norm), optax.adam(learning_rate)
        )

    return optax.inject_hyperparams(chain)(learning_rate=config.learning_rate)


def adapt_learning_rate(lr: jax.Array, kl: jax.Array, config: PPOConfig) -> jax.Array:
    """rl_games AdaptiveScheduler: shrink by 1.5 above 2*threshold, grow below threshold/2."""
    lr = jnp.where(kl > 2.0 * config.kl_threshold, jnp.maximum(lr / 1.5, config.min_lr), lr)
    lr = jnp.where(kl < 0.5 * config.kl_threshold, jnp.minimum(lr * 1.5, config.max_lr), lr)
    return lr


def _set_lr(opt_state: Any, lr: jax.Array) -> Any:
    return opt_state._replace(hyperparams={**opt_state.hyperparams, "learning_rate": lr})


def _global_mean(x: jax.Array) -> jax.Array:
    return jax.lax.pmean(jnp.mean(x), _AXIS)


def _minibatch_step(carry, minibatch, *, networks, optimizer, config, old_log_std, obs_stats):
    params, opt_state, lr = carry
    grad_fn = jax.value_and_grad(losses.ppo_loss, has_aux=True)
    (_, metrics), grads = grad_fn(
        params,
        minibatch,
        old_log_std,
        obs_stats,
        networks,
        clip_eps=config.clip_eps,
        value_loss_coef=config.value_loss_coef,
        entropy_coef=config.entropy_coef,
        bounds_loss_coef=config.bounds_loss_coef,
        clip_value=config.clip_value,
        head_entropy_coef=config.head_entropy_coef,
    )
    # Equal-size shards: the mean of per-device means is the global mean.
    grads = jax.lax.pmean(grads, _AXIS)
    metrics = jax.lax.pmean(metrics, _AXIS)
    metrics["grad_norm"] = optax.tree.norm(grads)
    updates, opt_state = optimizer.update(grads, _set_lr(opt_state, lr), params)
    params = optax.apply_updates(params, updates)
    if config.lr_schedule == "adaptive" and config.kl_schedule_every == "minibatch":
        lr = adapt_learning_rate(lr, metrics["kl"], config)
    return (params, opt_state, lr), metrics


def _epoch(carry, key, *, data, num_minibatches, config, minibatch_step):
    n_local = jax.tree.leaves(data)[0].shape[0]
    perm = jax.random.permutation(jax.random.fold_in(key, jax.lax.axis_index(_AXIS)), n_local)
    shuffled = jax.tree.map(lambda x: x[perm].reshape((num_minibatches, -1) + x.shape[1:]), data)
    carry, metrics = jax.lax.scan(minibatch_step, carry, shuffled)
    if config.lr_schedule == "adaptive" and config.kl_schedule_every == "epoch":
        params, opt_state, lr = carry
        carry = (params, opt_state, adapt_learning_rate(lr, jnp.mean(metrics["kl"]), config))
    return carry, metrics


def _value_targets(ts: TrainState, tr: dict, networks: PPONetworks, config: PPOConfig):
    """Raw-scale V(s_t), V(s'_t) -> GAE advantages and returns, all float32 [T, B]."""
    values = networks.value_apply(ts.params["value"], ts.obs_stats, tr["obs"])
    next_values = networks.value_apply(ts.params["value"], ts.obs_stats, tr["final_obs"])
    if config.normalize_value:
        values = denormalize(ts.value_stats, values)
        next_values = denormalize(ts.value_stats, next_values)
    terminations = tr["done"] * (1.0 - tr["truncation"])
    advantages, returns = losses.compute_gae(
        tr["reward"],
        values,
        next_values,
        tr["done"],
        terminations,
        config.gamma,
        config.gae_lambda,
    )
    return values, advantages, returns


def _update(ts: TrainState, env_state: State, *, env, networks, optimizer, config, row_ids):
    """One PPO update on this device's shard of envs."""
    key, k_unroll, k_sgd = jax.random.split(ts.key, 3)
    policy = networks.make_inference_fn((ts.obs_stats, ts.params["policy"]), deterministic=False)
    env_state, tr, tallies = acting.generate_unroll(
        env, env_state, policy, k_unroll, row_ids, config.unroll_length
    )
    values, advantages, returns = _value_targets(ts, tr, networks, config)

    obs_stats, value_stats = ts.obs_stats, ts.value_stats
    if config.normalize_observations:
        obs_stats = update_stats(obs_stats, tr["obs"], axis_name=_AXIS)
    if config.normalize_value:
        # rl_games: old values and returns are expressed in the *updated* statistics.
        value_stats = update_stats(value_stats, returns, axis_name=_AXIS)
        returns = normalize(value_stats, returns, clip=None)
        values = normalize(value_stats, values, clip=None)
    if config.normalize_advantage:
        mean = _global_mean(advantages)
        std = jnp.sqrt(_global_mean(jnp.square(advantages - mean)))
        advantages = (advantages - mean) / (std + 1e-8)

    data = {
        "obs": tr["obs"],
        "raw_action": tr["raw_action"],
        "log_prob": tr["log_prob"],
        "mean": tr["mean"],
        "advantages": advantages,
        "returns": returns,
        "values": values,
    }
    data = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), data)
    num_minibatches = config.num_envs * config.unroll_length // config.minibatch_size
    minibatch_step = functools.partial(
        _minibatch_step,
        networks=networks,
        optimizer=optimizer,
        config=config,
        old_log_std=ts.params["policy"]["params"]["log_std"],
        obs_stats=ts.obs_stats if config.loss_obs_stats == "rollout" else obs_stats,
    )
    epoch = functools.partial(
        _epoch,
        data=data,
        num_minibatches=num_minibatches,
        config=config,
        minibatch_step=minibatch_step,
    )
    carry = (ts.params, ts.opt_state, ts.lr)
    (params, opt_state, lr), sgd_metrics = jax.lax.scan(
        epoch, carry, jax.random.split(k_sgd, config.num_epochs)
    )
    metrics = jax.tree.map(jnp.mean, sgd_metrics)
    metrics["lr"] = lr
    metrics["rollout/reward"] = _global_mean(tr["reward"])
    metrics["rollout/done_fraction"] = _global_mean(tr["done"])
    metrics["value/return_mean"] = value_stats.mean if config.normalize_value else jnp.zeros(())
    metrics["value/return_std"] = (
        jnp.sqrt(value_stats.var) if config.normalize_value else jnp.ones(())
    )
    tallies = jax.lax.psum(tallies, _AXIS)
    ts = TrainState(
        params=params,
        opt_state=opt_state,
        obs_stats=obs_stats,
        value_stats=value_stats,
        lr=lr,
        key=key,
        update_step=ts.update_step + 1,
    )
    return ts, env_state, metrics, tallies


def _updates(ts, env_state, *, num_updates, local_envs, **kw):
    """`num_updates` updates under `lax.scan` (runs inside `shard_map`)."""
    row_ids = jax.lax.axis_index(_AXIS) * local_envs + jnp.arange(local_envs, dtype=jnp.int32)

    def body(carry, _):
        ts, env_state = carry
        ts, env_state, metrics, tallies = _update(ts, env_state, row_ids=row_ids, **kw)
        return (ts, env_state), (metrics, tallies)

    (ts, env_state), (metrics, tallies) = jax.lax.scan(body, (ts, env_state), (), num_updates)
    metrics = jax.tree.map(jnp.mean, metrics)
    metrics["lr"] = ts.lr
    return ts, env_state, metrics, jax.tree.map(jnp.sum, tallies)


def _init_state(key: jax.Array, *, networks: PPONetworks, optimizer, config: PPOConfig):
    """(fresh TrainState, env reset keys [num_envs, 2], evaluation key)."""
    k_params, k_env, k_train, k_eval = jax.random.split(key, 4)
    params = networks.init(k_params)
    ts = TrainState(
        params=params,
        opt_state=optimizer.init(params),
        obs_stats=init_stats((networks.obs_size,)),
        value_stats=init_stats(()),
        lr=jnp.asarray(config.learning_rate, jnp.float32),
        key=k_train,
        update_step=jnp.zeros((), jnp.int32),
    )
    return ts, jax.random.split(k_env, config.num_envs), k_eval


def _mesh(config: PPOConfig) -> Mesh:
    devices = jax.local_devices()
    n = config.num_devices or len(devices)
    if n > len(devices):
        raise ConfigError(f"num_devices: {n} requested but only {len(devices)} local devices")
    return Mesh(np.array(devices[:n]), (_AXIS,))


def _episode_metrics(tallies: dict[str, np.ndarray]) -> dict[str, float]:
    count = float(tallies["count"])
    if count <= 0:
        return {}
    out = {"episode/count": count}
    for k, v in tallies.items():
        if k in ("count", "success_count"):
            continue
        name = {"sum_reward": "reward", "length": "length"}.get(k, k)
        out[f"episode/{name}"] = float(v) / count
    if "success_count" in tallies:
        out["episode/success_rate"] = float(tallies["success_count"]) / count
    return out


def _shape_signature(config: PPOConfig, obs_size: int, action_size: int) -> dict:
    """Config entries a checkpoint must agree with to be resumable (the device count may
    change: rollouts and updates do not depend on it beyond float rounding)."""
    signature = {
        "num_envs": config.num_envs,
        "unroll_length": config.unroll_length,
        "network": to_dict(config.network),
        "obs_size": obs_size,
        "action_size": action_size,
    }
    return json.loads(json.dumps(signature))  # tuples -> lists, as stored


def train(
    env: Env,
    config: PPOConfig | None = None,
    progress_fn: ProgressFn | None = None,
    checkpoint_dir: str | None = None,
    resume: bool = False,
    *,
    wrap_env: bool = True,
    randomization_fn: RandomizationFn | None = None,
    eval_env: Env | None = None,
    eval_base_env: Env | None = None,
) -> TrainResult:
    """Trains a PPO policy on `env`.

    Args:
      env: an *unbatched* task (`envs_mjx.make(...)`), wrapped here with
        `wrap_for_training(env, config.episode_length or env.episode_length,
        config.action_repeat, randomization_fn)`; with `wrap_env=False`, an already batched,
        auto-resetting env (`reset(keys[B, 2])`, `info['final_obs'|'truncation'|
        'episode_done'|'episode_metrics']`).
      config: hyper-parameters; default `PPOConfig()` (ManipGen).
      progress_fn: called as `progress_fn(env_steps, metrics)` after every jitted call
        (host floats: losses, kl, lr, `episode/*` of episodes finished in the call,
        `time/sps`, `eval/*` when an evaluation ran).
      checkpoint_dir: where to write checkpoints every `config.checkpoint_every` updates and
        at the end; None = no checkpoints.
      resume: continue from the newest checkpoint in `checkpoint_dir` (fresh start if
        there is none). Counters, RNG, optimiser, normalisers, learning rate and the env
        state are restored, so the continued run equals an uninterrupted one.
      randomization_fn: per-world model randomisation (see `VmapWrapper`). With several
        devices each device's shard reuses the same `num_envs / num_devices` models.
      eval_env: batched env for evaluation; default: `eval_base_env` wrapped for
        `config.num_eval_episodes` worlds.
      eval_base_env: the unbatched task the default evaluator wraps; default `env` (e.g.
        `envs_mjx.core.backend.with_warp_graph_mode(env, "none")`: the same task evaluated
        without CUDA graphs).
    Returns:
      `TrainResult(make_policy, params, metrics, networks, state)`.
    """
    t_train = time.perf_counter()
    config = validate(PPOConfig() if config is None else config)
    mesh = _mesh(config)
    n_dev = mesh.devices.size
    config = check_config(config, n_dev)
    local_envs = config.num_envs // n_dev
    num_updates = config.updates_total()

    length = config.episode_length or env.episode_length
    if wrap_env:
        if length is None:
            raise ConfigError("episode_length: the task has no horizon of its own; set one")
        train_env = wrap_for_training(
            env,
            length,
            config.action_repeat,
            randomization_fn,
            num_worlds=local_envs if randomization_fn is not None else None,
        )
    else:
        train_env = env
    obs_size, action_size = int(env.observation_size), int(env.action_size)
    net_config = config.network
    if not config.normalize_observations:
        net_config = dataclasses.replace(net_config, obs_clip=math.inf)
    networks = make_ppo_networks(obs_size, action_size, net_config)
    optimizer = make_optimizer(config)

    replicated = NamedSharding(mesh, P())
    sharded = NamedSharding(mesh, P(_AXIS))
    # One compiled program each for the initial state and reset (not dozens of eager ops).
    ts, env_keys, k_eval = jax.jit(
        functools.partial(_init_state, networks=networks, optimizer=optimizer, config=config),
        out_shardings=(replicated, sharded, replicated),
    )(jax.random.PRNGKey(config.seed))
    reset = jax.shard_map(
        train_env.reset, mesh=mesh, in_specs=P(_AXIS), out_specs=P(_AXIS), check_vma=False
    )
    env_state = jax.jit(reset)(env_keys)

    signature = _shape_signature(config, obs_size, action_size)
    ckpt = None
    if checkpoint_dir is not None:
        from genjax.checkpoint import Checkpointer

        ckpt = Checkpointer(checkpoint_dir, keep=config.keep_checkpoints)
        if resume and ckpt.latest_step() is not None:
            step = ckpt.latest_step()
            stored = ckpt.metadata(step).get("signature", {})
            diff = [k for k in signature if stored.get(k) != signature[k]]
            if diff:
                raise ConfigError(
                    f"{diff[0]}: differs from the checkpoint in {checkpoint_dir} "
                    f"({stored.get(diff[0])!r} there, {signature[diff[0]]!r} now)"
                )
            if ckpt.metadata(step).get("has_env_state", True):
                (ts, env_state), _ = ckpt.restore(step, (ts, env_state))
            else:  # fresh worlds, seeded by the update count (not bit-exact)
                (ts,), _ = ckpt.restore(step, (ts,))
                keys = jax.random.split(jax.random.fold_in(env_keys[0], step), config.num_envs)
                env_state = jax.jit(reset)(jax.device_put(keys, sharded))

    kw = dict(env=train_env, networks=networks, optimizer=optimizer, config=config)
    compiled: dict[int, Any] = {}
    donate = (0, 1) if jax.default_backend() != "cpu" else ()

    def get_call(k: int):
        if k not in compiled:
            fn = functools.partial(_updates, num_updates=k, local_envs=local_envs, **kw)
            smap = jax.shard_map(
                fn,
                mesh=mesh,
                in_specs=(P(), P(_AXIS)),
                out_specs=(P(), P(_AXIS), P(), P()),
                check_vma=False,
            )
            t0 = time.perf_counter()
            compiled[k] = jax.jit(smap, donate_argnums=donate).lower(ts, env_state).compile()
            compiled[k].compile_seconds = time.perf_counter() - t0
        return compiled[k]

    evaluator = None
    if config.num_eval_episodes > 0:
        if eval_env is None and wrap_env:
            eval_env = wrap_for_training(
                env if eval_base_env is None else eval_base_env,
                length,
                config.action_repeat,
                randomization_fn,
                num_worlds=config.num_eval_episodes if randomization_fn is not None else None,
                randomization_key=k_eval,
            )
        if eval_env is None:
            eval_env = train_env
        evaluator = acting.make_evaluator(
            eval_env,
            lambda p: networks.make_inference_fn(p, deterministic=True),
            config.num_eval_episodes,
        )

    steps_per_update = config.num_envs * config.unroll_length * config.action_repeat
    update = int(jax.device_get(ts.update_step))
    metrics: dict[str, float] = {}
    last_episode: dict[str, float] = {}
    best: tuple[tuple[float, float], Any, dict] | None = None  # (score, host params, metrics)
    # The best evaluation's (score, update) of the whole run, written beside the checkpoints
    # (`best_eval.json`) so early stopping counts across a resume.
    best_eval: tuple[tuple[float, float], int] | None = None
    best_path = None if checkpoint_dir is None else os.path.join(checkpoint_dir, "best_eval.json")
    if best_path is not None and resume and os.path.exists(best_path):
        with open(best_path) as f:
            stored_best = json.load(f)
        best_eval = (tuple(stored_best["score"]), int(stored_best["update"]))
    # `keep_best`: the best evaluation's policy is also checkpointed (`BEST_DIR`), so a run
    # cut before its final export, or resumed, keeps it (`genjax export --best`).
    best_ckpt = None
    if checkpoint_dir is not None and config.keep_best and evaluator is not None:
        from genjax.checkpoint import Checkpointer

        best_ckpt = Checkpointer(os.path.join(checkpoint_dir, BEST_DIR), keep=1)
        step_b = best_ckpt.latest_step() if resume else None
        if step_b is not None:
            template = jax.device_get((ts.obs_stats, ts.params["policy"]))
            tree, meta = best_ckpt.restore(step_b, template)
            best = (tuple(meta["score"]), jax.device_get(tree), dict(meta["metrics"]))

    def save(update: int):
        meta = {
            "update": update,
            "env_steps": update * steps_per_update,
            "signature": signature,
            "config": to_dict(config),
        }
        meta["has_env_state"] = config.checkpoint_env_state
        tree = (ts, env_state) if config.checkpoint_env_state else (ts,)
        ckpt.save(update, tree, meta)

    while update < num_updates:
        k = min(config.updates_per_call, num_updates - update)
        call = get_call(k)
        t0 = time.perf_counter()
        ts, env_state, m, tallies = call(ts, env_state)
        m, tallies = jax.device_get((m, tallies))
        dt = time.perf_counter() - t0
        prev, update = update, update + k
        # The wall-clock budget makes this call the last one: evaluate and checkpoint now.
        last = update == num_updates or bool(
            config.max_seconds and time.perf_counter() - t_train >= config.max_seconds
        )
        last_episode.update(_episode_metrics(tallies))
        metrics = {name: float(v) for name, v in m.items()}
        metrics.update(last_episode)
        metrics.update(
            {
                "update": float(update),
                "env_steps": float(update * steps_per_update),
                "time/sps": k * steps_per_update / max(dt, 1e-9),
                "time/call_s": dt,
                "time/compile_s": call.compile_seconds,
            }
        )
        # Checkpoint before evaluating: an evaluation that fails (a backend error, a kill
        # during the final one) then loses no training, and `--resume` starts here.
        if ckpt is not None and (
            last or update // config.checkpoint_every > prev // config.checkpoint_every
        ):
            save(update)
        stop = False
        if evaluator is not None and (
            last or (config.eval_every and update // config.eval_every > prev // config.eval_every)
        ):
            metrics.update(
                evaluator((ts.obs_stats, ts.params["policy"]), jax.random.fold_in(k_eval, update))
            )
            score = (metrics.get("eval/success_rate", 0.0), metrics.get("eval/episode_reward", 0.0))
            if config.keep_best and (best is None or score > best[0]):
                best = (score, jax.device_get((ts.obs_stats, ts.params["policy"])), dict(metrics))
                if best_ckpt is not None:
                    best_ckpt.save(update, best[1], {"score": list(score), "metrics": best[2]})
            if best_eval is None or score > best_eval[0]:
                best_eval = (score, update)
                if best_path is not None:
                    write_json(best_path, {"score": list(score), "update": update})
            patience = config.early_stop_patience
            stop = bool(patience) and not last and update - best_eval[1] >= patience
            if stop:
                metrics["early_stop/best_update"] = float(best_eval[1])
        if progress_fn is not None:
            progress_fn(update * steps_per_update, metrics)
        if last or stop:
            break

    if ckpt is not None:
        if ckpt.latest_step() != update:
            save(update)
        ckpt.close()
    if best_ckpt is not None:
        best_ckpt.close()
    params, best_metrics = (ts.obs_stats, ts.params["policy"]), None
    if best is not None and best[2]["update"] != metrics.get("update"):
        params = jax.tree.map(jnp.asarray, best[1])
        best_metrics = dict(best[2])
        # The evaluation that picked this policy is the best of several noisy ones (an
        # optimistic score): score it again on episodes no evaluation of the run has used.
        rescored = evaluator(params, jax.random.fold_in(k_eval, RESCORE_FOLD))
        best_metrics.update(
            {"rescored/" + k: float(v) for k, v in jax.device_get(rescored).items()}
        )
    return TrainResult(
        make_policy=networks.make_inference_fn,
        params=params,
        metrics=metrics,
        networks=networks,
        state=ts,
        best_metrics=best_metrics,
    )


def restore_policy(
    checkpoint_dir: str, env: Env, config: PPOConfig, best: bool = False
) -> TrainResult:
    """The policy of the newest checkpoint in `checkpoint_dir` of a run of `env`/`config`
    (for `genjax export`); `state` is the restored `TrainState`. `best`: the best held-out
    evaluation's policy instead (`keep_best` runs checkpoint it in `BEST_DIR`; `state` is
    then the newest checkpoint's, `best_metrics` that evaluation's metrics)."""
    from genjax.checkpoint import restore_latest

    got = restore_latest(checkpoint_dir)
    if got is None:
        raise FileNotFoundError(f"checkpoint_dir: no checkpoint in {checkpoint_dir}")
    step, flat, _ = got
    net_config = config.network
    if not config.normalize_observations:
        net_config = dataclasses.replace(net_config, obs_clip=math.inf)
    networks = make_ppo_networks(int(env.observation_size), int(env.action_size), net_config)
    ts, _, _ = _init_state(
        jax.random.PRNGKey(0),
        networks=networks,
        optimizer=make_optimizer(config),
        config=dataclasses.replace(config, num_envs=1),
    )
    leaves_with_path, treedef = jax.tree_util.tree_flatten_with_path((ts,))
    leaves = []
    for path, leaf in leaves_with_path:
        name = jax.tree_util.keystr(path)
        if name not in flat:
            raise ValueError(f"checkpoint: {checkpoint_dir} step {step} lacks {name}")
        arr = flat[name]
        if jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            leaves.append(jax.random.wrap_key_data(jnp.asarray(arr)))
        else:
            leaves.append(jnp.asarray(arr, leaf.dtype).reshape(leaf.shape))
    (ts,) = jax.tree_util.tree_unflatten(treedef, leaves)
    params, best_metrics = (ts.obs_stats, ts.params["policy"]), None
    if best:
        best_dir = os.path.join(checkpoint_dir, BEST_DIR)
        got_best = restore_latest(best_dir, jax.device_get(params))
        if got_best is None:
            raise FileNotFoundError(
                f"best: no best-policy checkpoint in {best_dir} (a keep_best run that "
                "evaluated writes one)"
            )
        _, params, meta = got_best
        params, best_metrics = jax.tree.map(jnp.asarray, params), dict(meta["metrics"])
    return TrainResult(
        make_policy=networks.make_inference_fn,
        params=params,
        metrics={"update": float(ts.update_step)},
        networks=networks,
        state=ts,
        best_metrics=best_metrics,
    )
