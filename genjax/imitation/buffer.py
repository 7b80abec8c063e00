"""A device-resident FIFO replay buffer of whole trajectories (multitask DAgger).

The buffer holds `capacity` trajectories of a fixed horizon T as two dicts of arrays:
`steps` (per-step fields, [capacity, T, ...]: current depth, proprioception, teacher action)
and `traj` (per-trajectory fields, [capacity, ...]: first-frame depth and mask, stored once
instead of T times). `insert` writes a batch of N trajectories at the ring pointer, so the
newest `capacity` trajectories are kept and the oldest are overwritten first (FIFO), all under
`jit` with static shapes. `epoch_permutation` orders the valid steps at random for one pass.
Images are stored in a compact dtype (float16 by default: depth is in [0, 1]).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class TrajectoryBuffer:
    """steps: {name: [C, T, ...]}; traj: {name: [C, ...]}; ptr: int32 [] next slot;
    count: int32 [] valid trajectories (<= C); inserted: int32 [] total ever inserted."""

    steps: dict
    traj: dict
    ptr: jax.Array
    count: jax.Array
    inserted: jax.Array

    @property
    def capacity(self) -> int:
        return int(jax.tree.leaves(self.steps)[0].shape[0])

    @property
    def horizon(self) -> int:
        return int(jax.tree.leaves(self.steps)[0].shape[1])


def init_buffer(
    capacity: int, horizon: int, step_spec: dict[str, Any], traj_spec: dict[str, Any]
) -> TrajectoryBuffer:
    """Empty buffer. `step_spec` / `traj_spec`: {name: jax.ShapeDtypeStruct of ONE step /
    trajectory} (shape without the capacity and time axes)."""
    if capacity <= 0 or horizon <= 0:
        raise ValueError(
            f"capacity: buffer needs positive capacity and horizon, got {capacity}, {horizon}"
        )
    steps = {k: jnp.zeros((capacity, horizon, *s.shape), s.dtype) for k, s in step_spec.items()}
    traj = {k: jnp.zeros((capacity, *s.shape), s.dtype) for k, s in traj_spec.items()}
    z = lambda: jnp.zeros((), jnp.int32)  # distinct arrays: the buffer is donated under jit
    return TrajectoryBuffer(steps=steps, traj=traj, ptr=z(), count=z(), inserted=z())


def insert(buf: TrajectoryBuffer, steps: dict, traj: dict) -> TrajectoryBuffer:
    """Writes N trajectories (steps: {name: [N, T, ...]}, traj: {name: [N, ...]}) FIFO.

    N must not exceed the capacity. Values are cast to the buffer's dtypes.
    """
    n = int(jax.tree.leaves(steps)[0].shape[0])
    cap = buf.capacity
    if n > cap:
        raise ValueError(f"capacity: inserting {n} trajectories into a buffer of {cap}")
    idx = (buf.ptr + jnp.arange(n, dtype=jnp.int32)) % cap
    new_steps = {
        k: buf.steps[k].at[idx].set(v.astype(buf.steps[k].dtype)) for k, v in steps.items()
    }
    new_traj = {k: buf.traj[k].at[idx].set(v.astype(buf.traj[k].dtype)) for k, v in traj.items()}
    return buf.replace(
        steps=new_steps,
        traj=new_traj,
        ptr=(buf.ptr + n) % cap,
        count=jnp.minimum(buf.count + n, cap),
        inserted=buf.inserted + n,
    )


def num_valid_steps(buf: TrajectoryBuffer) -> jax.Array:
    """int32 []: stored transitions (valid trajectories x horizon)."""
    return buf.count * buf.horizon


def epoch_permutation(key: jax.Array, buf: TrajectoryBuffer) -> jax.Array:
    """int32 [C * T]: flat step indices whose first `num_valid_steps` entries are a uniformly
    random permutation of the valid steps (slots fill from 0, so valid = slot < count)."""
    total = buf.capacity * buf.horizon
    flat = jnp.arange(total, dtype=jnp.int32)
    u = jax.random.uniform(key, (total,))
    u = jnp.where(flat < num_valid_steps(buf), u, 2.0)  # invalid steps sort last
    return jnp.argsort(u).astype(jnp.int32)


def gather(buf: TrajectoryBuffer, flat_idx: jax.Array) -> tuple[dict, dict]:
    """Per-step and per-trajectory fields of flat step indices [M] (slot * T + t):
    ({name: [M, ...]}, {name: [M, ...]})."""
    t_len = buf.horizon
    slot, t = flat_idx // t_len, flat_idx % t_len
    steps = {k: v[slot, t] for k, v in buf.steps.items()}
    traj = {k: v[slot] for k, v in buf.traj.items()}
    return steps, traj
