"""Acting: on-device rollouts for training and deterministic evaluation episodes.

Both run a *batched* env (the output of `envs_mjx.wrap_for_training`) entirely under
`lax.scan` / `lax.while_loop`, so a whole unroll or evaluation is one device program.
`policy` is always a `PolicyFn` from `PPONetworks.make_inference_fn`:
`(obs [B, D], key) -> (action [B, A], extras)`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.core.env import Env, State
from genjax.rl.ppo.networks import PolicyFn


def _episode_tallies(state: State) -> dict[str, jax.Array]:
    """Sums over the batch of finished episodes' metrics at this step (for logging)."""
    done = state.info["episode_done"]
    ep = state.info["episode_metrics"]
    out = {"count": jnp.sum(done)}
    for k, v in ep.items():
        out[k] = jnp.sum(v * done)
    if "success" in ep:
        out["success_count"] = jnp.sum((ep["success"] > 0) * done)
    return out


def generate_unroll(
    env: Env,
    env_state: State,
    policy: PolicyFn,
    key: jax.Array,
    row_ids: jax.Array,
    unroll_length: int,
) -> tuple[State, dict[str, jax.Array], dict[str, jax.Array]]:
    """Steps the batched env `unroll_length` times under the stochastic `policy`.

    `row_ids` (int32 [B]) are the worlds' *global* indices: each world's action noise comes
    from `fold_in(step_key, row_id)`, so the data does not depend on how worlds are split
    across devices. Returns (final env state, transitions time-major [T, B, ...] with
    `obs, raw_action, log_prob, mean, reward, done, truncation, final_obs`, episode tallies
    summed over the unroll).
    """

    def step(carry, step_key):
        state = carry
        keys = jax.vmap(lambda i: jax.random.fold_in(step_key, i))(row_ids)
        action, extras = policy(state.obs, keys)
        nstate = env.step(state, action)
        trans = {
            "obs": state.obs,
            "raw_action": extras["raw_action"],
            "log_prob": extras["log_prob"],
            "mean": extras["mean"],
            "reward": nstate.reward,
            "done": nstate.done,
            "truncation": nstate.info["truncation"],
            "final_obs": nstate.info["final_obs"],
        }
        return nstate, (trans, _episode_tallies(nstate))

    keys = jax.random.split(key, unroll_length)
    env_state, (transitions, tallies) = jax.lax.scan(step, env_state, keys)
    return env_state, transitions, jax.tree.map(lambda x: jnp.sum(x, axis=0), tallies)


def run_episodes(
    env: Env, policy: PolicyFn, key: jax.Array, num_episodes: int, max_steps: int
) -> dict[str, jax.Array]:
    """Runs `num_episodes` worlds until each has finished one episode (or `max_steps`).

    Returns each world's first-episode `episode_metrics` (float32 [N] per entry) plus
    `finished` (float32 [N]).
    """
    reset_key, act_key = jax.random.split(key)
    state = env.reset(jax.random.split(reset_key, num_episodes))
    captured = jax.tree.map(jnp.zeros_like, state.info["episode_metrics"])
    finished = jnp.zeros((num_episodes,), bool)

    def cond(carry):
        _, finished, _, t, _ = carry
        return jnp.logical_and(t < max_steps, jnp.logical_not(jnp.all(finished)))

    def body(carry):
        state, finished, captured, t, k = carry
        k, sub = jax.random.split(k)
        action, _ = policy(state.obs, sub)
        state = env.step(state, action)
        new = jnp.logical_and(jnp.logical_not(finished), state.info["episode_done"] > 0)
        captured = jax.tree.map(
            lambda c, v: jnp.where(new, v, c), captured, state.info["episode_metrics"]
        )
        return state, jnp.logical_or(finished, new), captured, t + 1, k

    carry = (state, finished, captured, jnp.zeros((), jnp.int32), act_key)
    _, finished, captured, _, _ = jax.lax.while_loop(cond, body, carry)
    return {**captured, "finished": finished.astype(jnp.float32)}


def summarize_episodes(per_episode: dict[str, Any], prefix: str = "eval/") -> dict[str, float]:
    """Means over finished episodes: `episode_reward`, `episode_length`, `success_rate`
    (fraction with `success` summed > 0, when the env reports `success`), every other
    metric's per-episode sum, and `num_episodes`."""
    ep = {k: np.asarray(v, np.float64) for k, v in per_episode.items()}
    fin = ep.pop("finished") > 0
    n = int(fin.sum())
    out: dict[str, float] = {prefix + "num_episodes": float(n)}
    if n == 0:
        return out
    for k, v in ep.items():
        name = {"sum_reward": "episode_reward", "length": "episode_length"}.get(k, k)
        out[prefix + name] = float(v[fin].mean())
    if "success" in ep:
        out[prefix + "success_rate"] = float((ep["success"][fin] > 0).mean())
    return out


def _max_steps(env: Env, max_steps: int | None) -> int:
    if max_steps is not None:
        return int(max_steps)
    length = env.episode_length
    if length is None:
        raise ValueError("max_steps: the env has no episode_length; pass max_steps")
    return int(length)


def evaluate(
    env: Env,
    policy_fn: PolicyFn | Callable[[jax.Array], jax.Array],
    num_episodes: int,
    key: jax.Array,
    max_steps: int | None = None,
) -> dict[str, float]:
    """Runs `num_episodes` deterministic episodes of batched `env` to completion.

    `env` is a batched, auto-resetting env (`wrap_for_training` output); `policy_fn` is a
    `PolicyFn` (`make_inference_fn(params, deterministic=True)`) or a plain
    `obs -> action` callable (e.g. `genjax.export.load_policy`). Episodes end at
    termination or at `env.episode_length` (override with `max_steps`, in policy steps).
    Returns `eval/episode_reward` (mean return), `eval/success_rate` (when the env reports a
    `success` metric), `eval/episode_length`, the other episode metrics, and
    `eval/num_episodes` (episodes that finished).
    """

    def policy(obs, k):
        out = policy_fn(obs, k) if _takes_key(policy_fn) else policy_fn(obs)
        return out if isinstance(out, tuple) else (out, {})

    steps = _max_steps(env, max_steps)
    run = jax.jit(lambda k: run_episodes(env, policy, k, num_episodes, steps))
    return summarize_episodes(jax.device_get(run(key)))


def make_evaluator(
    env: Env,
    make_policy: Callable[[Any], PolicyFn],
    num_episodes: int,
    max_steps: int | None = None,
) -> Callable[[Any, jax.Array], dict[str, float]]:
    """`evaluate` compiled once with the policy parameters as an argument (for training)."""
    steps = _max_steps(env, max_steps)
    run = jax.jit(lambda p, k: run_episodes(env, make_policy(p), k, num_episodes, steps))
    return lambda params, key: summarize_episodes(jax.device_get(run(params, key)))


def _takes_key(fn: Callable) -> bool:
    import inspect

    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return True
    params = [
        p
        for p in sig.parameters.values()
        if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is p.empty
    ]
    return len(params) >= 2 or any(p.kind == p.VAR_POSITIONAL for p in sig.parameters.values())
