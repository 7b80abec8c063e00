"""Adapters to other JAX RL stacks: Brax's `Env` interface (training wrappers, PPO/SAC).

`to_brax(env)` exposes an unbatched `envs_mjx` task as a `brax.envs.Env` whose
`pipeline_state` is our `State.data`. Brax's own wrappers then do batching and auto-reset
(Brax resets a finished world to its *first* state; ours draw a fresh one), and its vmapped
step runs a task's terminal phase as a `select`, i.e. every step: correct, but use
`envs_mjx.wrap_for_training` + `genjax.rl.ppo` for speed.
"""

from __future__ import annotations

import jax

from envs_mjx.core.env import Env, State


def to_brax(env: Env):
    """Wraps `env` (unbatched) as a `brax.envs.Env`."""
    from brax.envs.base import Env as BraxEnv
    from brax.envs.base import State as BraxState

    def to_ours(s: BraxState) -> State:
        return State(data=s.pipeline_state, obs=s.obs, reward=s.reward, done=s.done,
                     metrics=s.metrics, info=s.info)

    def to_theirs(s: State) -> BraxState:
        return BraxState(pipeline_state=s.data, obs=s.obs, reward=s.reward, done=s.done,
                         metrics=dict(s.metrics), info=dict(s.info))

    class BraxAdapter(BraxEnv):
        def __init__(self, inner: Env):
            self._inner = inner

        def reset(self, rng: jax.Array) -> BraxState:
            return to_theirs(self._inner.reset(rng))

        def step(self, state: BraxState, action: jax.Array) -> BraxState:
            out = to_theirs(self._inner.step(to_ours(state), action))
            # Brax's wrappers add metrics (e.g. EvalWrapper's 'reward'); keep their keys.
            return out.replace(metrics={**state.metrics, **out.metrics})

        @property
        def observation_size(self) -> int:
            return self._inner.observation_size

        @property
        def action_size(self) -> int:
            return self._inner.action_size

        @property
        def backend(self) -> str:
            return "mjx"

        @property
        def unwrapped(self):
            return self

    return BraxAdapter(env)
