"""Wrappers that turn an unbatched task into a batched, auto-resetting training env.

Composition (`wrap_for_training`): task -> `EpisodeWrapper` (unbatched step count, time-limit
truncation, episode sums) -> `VmapWrapper` (batch of worlds, optional per-world model
randomisation, batched terminal phase) -> `AutoResetWrapper` (fresh `reset` of finished
worlds, new randomness each episode). Worlds of fixed-horizon tasks finish together, so the
`lax.cond(any(done))` guards in the last two make resets and scripted terminal motions cost
once per episode rather than every step.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from envs_mjx.core.env import Env, State, Wrapper, tree_where

RandomizationFn = Callable[[Any, jax.Array], tuple[Any, Any]]


class EpisodeWrapper(Wrapper):
    """Counts steps, truncates at `episode_length`, accumulates `info['episode_metrics']`.

    Unbatched. `done` becomes 1 at the limit with `info['truncation']` = 1 unless the task
    itself terminated at that step.
    """

    def __init__(self, env: Env, episode_length: int, action_repeat: int = 1):
        super().__init__(env)
        if episode_length <= 0:
            raise ValueError(f"episode_length: must be positive, got {episode_length}")
        if action_repeat <= 0:
            raise ValueError(f"action_repeat: must be positive, got {action_repeat}")
        self._episode_length = int(episode_length)
        self.action_repeat = int(action_repeat)

    @property
    def episode_length(self) -> int:
        return self._episode_length

    @property
    def has_sequence_phase(self) -> bool:
        # With action_repeat > 1 each sub-step must start from the previous one's move, so
        # the phase runs inside the repeat loop and nothing is left pending for the batch.
        return self.env.has_sequence_phase and self.action_repeat == 1

    def reset(self, key: jax.Array) -> State:
        state = self.env.reset(key)
        info = dict(state.info)
        info["steps"] = jnp.zeros((), jnp.int32)
        info["truncation"] = jnp.zeros((), jnp.float32)
        info["episode_done"] = jnp.zeros((), jnp.float32)
        ep = {"sum_reward": jnp.zeros(()), "length": jnp.zeros(())}
        ep.update({k: jnp.zeros(()) for k in state.metrics})
        info["episode_metrics"] = ep
        return state.replace(info=info)

    def policy_step(self, state: State, action: jax.Array) -> State:
        info = dict(state.info)
        # A finished episode's sums are kept one step for loggers, then restarted.
        prev_done = info["episode_done"]
        steps = jnp.where(prev_done > 0, 0, info["steps"])

        inline = self.env.has_sequence_phase and self.action_repeat > 1

        def body(s, _):
            ns = self.env.policy_step(s, action)
            if inline:
                ns = jax.lax.cond(ns.info["sequence_pending"], self.env.sequence_phase,
                                  lambda x: x, ns)  # fmt: skip
            return ns, ns.reward

        nstate, rewards = jax.lax.scan(
            body, state.replace(info={**info, "steps": steps}), (), self.action_repeat
        )
        reward = jnp.sum(rewards, axis=0)
        steps = steps + self.action_repeat
        at_limit = steps >= self._episode_length
        done = jnp.where(at_limit, 1.0, nstate.done)
        truncation = jnp.where(at_limit, 1.0 - nstate.done, 0.0)
        ep = {k: v * (1.0 - prev_done) for k, v in info["episode_metrics"].items()}
        ep["sum_reward"] = ep["sum_reward"] + reward
        ep["length"] = ep["length"] + self.action_repeat
        for k, v in nstate.metrics.items():
            ep[k] = ep[k] + v
        ninfo = dict(nstate.info)
        ninfo.update(steps=steps, truncation=truncation, episode_done=done, episode_metrics=ep)
        return nstate.replace(reward=reward, done=done, info=ninfo)

    def sequence_phase(self, state: State) -> State:
        """The task's deferred move (action_repeat 1) with this step's bookkeeping redone:
        the move changes done/reward/metrics only where it made the world (un)diverge, so
        elsewhere the sums get exactly + 0."""
        new = self.env.sequence_phase(state)
        at_limit = state.info["steps"] >= self._episode_length
        done = jnp.where(at_limit, 1.0, new.done)
        ep = dict(new.info["episode_metrics"])
        ep["sum_reward"] = ep["sum_reward"] + (new.reward - state.reward)
        for k in new.metrics:
            ep[k] = ep[k] + (new.metrics[k] - state.metrics[k])
        info = {
            **new.info,
            "truncation": jnp.where(at_limit, 1.0 - new.done, 0.0),
            "episode_done": done,
            "episode_metrics": ep,
        }
        return new.replace(done=done, info=info)

    def terminal_phase(self, state: State) -> State:
        new = self.env.terminal_phase(state)
        ep = dict(new.info["episode_metrics"])
        ep["sum_reward"] = ep["sum_reward"] + new.reward - state.reward
        for k in new.metrics:
            ep[k] = ep[k] + new.metrics[k] - state.metrics[k]
        return new.replace(info={**new.info, "episode_metrics": ep})


class VmapWrapper(Wrapper):
    """Batches an unbatched env over worlds.

    With `randomization_fn(mjx_model, keys[B]) -> (batched_model, in_axes)` each world gets
    its own model (continuous parameters only: topology is fixed by the host-built model);
    the batch size is then fixed to `num_worlds`. The batched model is captured as a
    closure constant, never passed as a traced argument.
    """

    def __init__(
        self,
        env: Env,
        randomization_fn: RandomizationFn | None = None,
        num_worlds: int | None = None,
        randomization_key: jax.Array | None = None,
    ):
        super().__init__(env)
        self._model_v = None
        self._in_axes = None
        if randomization_fn is not None:
            if num_worlds is None:
                raise ValueError("num_worlds: required when randomization_fn is given")
            key = jax.random.PRNGKey(0) if randomization_key is None else randomization_key
            keys = jax.random.split(key, num_worlds)
            self._model_v, self._in_axes = randomization_fn(env.unwrapped.mjx_model, keys)
        self.num_worlds = num_worlds

    @contextlib.contextmanager
    def _swapped_model(self, model):
        inner = self.env.unwrapped
        old = inner.mjx_model
        inner.mjx_model = model
        try:
            yield
        finally:
            inner.mjx_model = old

    def _vmap(self, fn: Callable, n_args: int) -> Callable:
        if self._model_v is None:
            return jax.vmap(fn)

        def with_model(model, *args):
            with self._swapped_model(model):
                return fn(*args)

        vm = jax.vmap(with_model, in_axes=(self._in_axes,) + (0,) * n_args)
        return lambda *args: vm(self._model_v, *args)

    def reset(self, keys: jax.Array) -> State:
        """keys: PRNG keys [B, 2] (or typed [B])."""
        return self._vmap(self.env.reset, 1)(keys)

    def policy_step(self, state: State, action: jax.Array) -> State:
        return self._vmap(self.env.policy_step, 2)(state, action)

    def terminal_phase(self, state: State) -> State:
        pending = state.info["terminal_pending"]
        return tree_where(pending, self._vmap(self.env.terminal_phase, 1)(state), state)

    def sequence_phase(self, state: State) -> State:
        pending = state.info["sequence_pending"]
        return tree_where(pending, self._vmap(self.env.sequence_phase, 1)(state), state)

    def step(self, state: State, action: jax.Array) -> State:
        state = self.policy_step(state, action)
        if self.env.has_sequence_phase:
            state = jax.lax.cond(
                jnp.any(state.info["sequence_pending"]), self.sequence_phase, lambda s: s, state
            )
        if self.has_terminal_phase:
            state = jax.lax.cond(
                jnp.any(state.info["terminal_pending"]), self.terminal_phase, lambda s: s, state
            )
        return state


# Info entries that describe the finished episode and must survive the auto-reset.
_KEEP_ON_RESET = ("truncation", "episode_done", "episode_metrics")


class AutoResetWrapper(Wrapper):
    """Batched: worlds whose episode ended are replaced by a fresh `reset` (new key).

    The returned state keeps the finished step's `reward`, `done`, `metrics`, truncation
    flag and episode sums, carries the reset world's `data`/`obs`, and stores the
    pre-reset observation in `info['final_obs']` so learners can bootstrap truncations.
    """

    def reset(self, keys: jax.Array) -> State:
        state = self.env.reset(keys)
        return state.replace(info={**state.info, "final_obs": state.obs})

    def step(self, state: State, action: jax.Array) -> State:
        state = self.env.step(state, action)
        done = state.done > 0
        info = {**state.info, "final_obs": state.obs}
        state = state.replace(info=info)

        def do_reset(s: State) -> State:
            keys = jax.vmap(lambda k: jax.random.split(k)[0])(s.info["rng"])
            r = self.env.reset(keys)
            rinfo = {**r.info, "final_obs": s.obs}
            for k in _KEEP_ON_RESET:
                if k in s.info:
                    rinfo[k] = s.info[k]
            r = r.replace(info=rinfo, reward=s.reward, done=s.done, metrics=s.metrics)
            return tree_where(done, r, s)

        return jax.lax.cond(jnp.any(done), do_reset, lambda s: s, state)


def wrap_for_training(
    env: Env,
    episode_length: int | None = None,
    action_repeat: int = 1,
    randomization_fn: RandomizationFn | None = None,
    num_worlds: int | None = None,
    randomization_key: jax.Array | None = None,
) -> Env:
    """The standard composition: Episode -> Vmap (+randomisation) -> AutoReset.

    `episode_length` defaults to the task's own horizon.
    """
    length = episode_length or env.episode_length
    if length is None:
        raise ValueError("episode_length: the task has no horizon of its own; pass one")
    env = EpisodeWrapper(env, length, action_repeat)
    env = VmapWrapper(env, randomization_fn, num_worlds, randomization_key)
    return AutoResetWrapper(env)
