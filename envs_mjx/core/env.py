"""The env contract: a frozen `State` pytree and unbatched pure `reset`/`step`.

Everything in `envs_mjx` is built on this module. A task implements `reset(key)` and
`policy_step(state, action)` for ONE world; batching, episode bookkeeping, auto-reset and
per-world randomisation are wrappers (`envs_mjx.core.wrappers`). Tasks whose episode ends
with a scripted motion (ManipGen's close+lift after pick) implement `terminal_phase`; the
unbatched `step` runs it under `lax.cond`, while `VmapWrapper` runs it once per batch when
any world needs it, so a vmapped `cond` never turns into an every-step `select`.
"""

from __future__ import annotations

import abc
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from mujoco import mjx


@struct.dataclass
class State:
    """One world's (or a batch's) simulation state.

    Attributes:
      data: `mjx.Data` of the world.
      obs: float32 [obs_dim] observation.
      reward: float32 [] reward of the last step.
      done: float32 [] 1.0 when the episode ended at this step (termination OR truncation).
      metrics: dict of float32 [] scalars logged per step (raw reward terms, success, ...).
      info: dict of auxiliary arrays. Always holds `rng` (the world's PRNG key) and
        `truncation` (float32 [], 1.0 when `done` came from a time limit, not a terminal
        state: learners bootstrap through truncation but not through termination).
    """

    data: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict = struct.field(default_factory=dict)
    info: dict = struct.field(default_factory=dict)


class Env(abc.ABC):
    """Unbatched, functional environment. Subclasses set `mjx_model` at construction."""

    #: Set by tasks with an end-of-episode scripted motion (see module docstring).
    has_terminal_phase: bool = False
    #: Set by tasks whose `policy_step` leaves a costly move for `sequence_phase` where
    #: `state.info['sequence_pending']` (PSL's stage-advance IK; `envs_mjx.psl_tasks`).
    has_sequence_phase: bool = False

    @abc.abstractmethod
    def reset(self, key: jax.Array) -> State:
        """Samples an initial state of one world from PRNG `key`."""

    @abc.abstractmethod
    def policy_step(self, state: State, action: jax.Array) -> State:
        """Advances one world by one control step under `action` (float32 [action_size])."""

    def terminal_phase(self, state: State) -> State:
        """Runs the scripted end-of-episode motion; only called where
        `state.info['terminal_pending']` is true. Identity by default."""
        return state

    def sequence_phase(self, state: State) -> State:
        """Runs the move `policy_step` deferred; only called where
        `state.info['sequence_pending']` is true. Identity by default."""
        return state

    def step(self, state: State, action: jax.Array) -> State:
        """`policy_step` followed, where due, by the sequence and terminal phases
        (unbatched; `VmapWrapper` runs each once per batch instead)."""
        state = self.policy_step(state, action)
        if self.has_sequence_phase:
            state = jax.lax.cond(
                state.info["sequence_pending"], self.sequence_phase, lambda s: s, state
            )
        if self.has_terminal_phase:
            state = jax.lax.cond(
                state.info["terminal_pending"], self.terminal_phase, lambda s: s, state
            )
        return state

    @property
    @abc.abstractmethod
    def action_size(self) -> int:
        """Length of the action vector."""

    @property
    def observation_size(self) -> int:
        """Length of the observation vector (from `jax.eval_shape`, no compute)."""
        st = jax.eval_shape(self.reset, jax.random.PRNGKey(0))
        return int(st.obs.shape[-1])

    @property
    def unwrapped(self) -> Env:
        return self

    @property
    def episode_length(self) -> int | None:
        """The task's own horizon when it has one (ManipGen skills: 120), else None."""
        return None


class Wrapper(Env):
    """Forwards everything to `env`; subclasses override what they change."""

    def __init__(self, env: Env):
        self.env = env

    def reset(self, key: jax.Array) -> State:
        return self.env.reset(key)

    def policy_step(self, state: State, action: jax.Array) -> State:
        return self.env.policy_step(state, action)

    def terminal_phase(self, state: State) -> State:
        return self.env.terminal_phase(state)

    def sequence_phase(self, state: State) -> State:
        return self.env.sequence_phase(state)

    @property
    def has_terminal_phase(self) -> bool:  # type: ignore[override]
        return self.env.has_terminal_phase

    @property
    def has_sequence_phase(self) -> bool:  # type: ignore[override]
        return self.env.has_sequence_phase

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def unwrapped(self) -> Env:
        return self.env.unwrapped

    @property
    def episode_length(self) -> int | None:
        return self.env.episode_length

    def __getattr__(self, name: str) -> Any:
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)


def tree_where(mask: jax.Array, x: Any, y: Any) -> Any:
    """Per-world select: `x` where `mask` else `y`, broadcasting over leaves. `mask` is bool
    [B] over batched trees or a scalar inside `vmap` (one world). MuJoCo Warp keeps its
    contact buffers and counters shared across worlds (no world axis): they are per-step
    scratch and keep `y`'s value (batched: a leading dim != B; inside `vmap`: the fields
    `mjx.Data.where` leaves alone, so no select broadcasts them into per-world copies)."""
    mask = jnp.asarray(mask)

    def sel(a, b):
        if a.ndim and mask.ndim and a.shape[0] != mask.shape[0]:
            return b
        m = jnp.reshape(mask, mask.shape + (1,) * (a.ndim - mask.ndim))
        return jnp.where(m, a, b)

    def node(a, b):
        if isinstance(a, mjx.Data) and mask.ndim == 0:
            return b.where(mask, a)
        return jax.tree.map(sel, a, b)

    return jax.tree.map(node, x, y, is_leaf=lambda n: isinstance(n, mjx.Data))
