"""Running mean/variance statistics for observation and value normalisation.

Pure functions over a frozen `RunningStats` pytree. A batch is merged into the running
statistics with the parallel (Chan et al.) form of Welford's update, so the result does not
depend on how the data was split: under `shard_map`, pass `axis_name` and every device
merges the same *global* batch moments (psum of counts, sums and centred squares).

Used two ways by PPO (rl_games style): observations are normalised and clipped to +-5
before both networks; the value net predicts *normalised* returns, de-normalised with the
value statistics before GAE and targets are normalised with them for the loss.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class RunningStats:
    """Running moments of a stream of vectors.

    Attributes:
      mean: float32 [*shape] running mean.
      var: float32 [*shape] running (population) variance; 1 before any data.
      count: float32 [] number of samples merged so far.
    """

    mean: jax.Array
    var: jax.Array
    count: jax.Array


def init_stats(shape: tuple[int, ...] | int = ()) -> RunningStats:
    """Empty statistics (mean 0, var 1, count 0) for vectors of `shape`."""
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    return RunningStats(
        mean=jnp.zeros(shape, jnp.float32),
        var=jnp.ones(shape, jnp.float32),
        count=jnp.zeros((), jnp.float32),
    )


def _psum(x: jax.Array, axis_name: str | None) -> jax.Array:
    return x if axis_name is None else jax.lax.psum(x, axis_name)


def update_stats(
    stats: RunningStats,
    x: jax.Array,
    mask: jax.Array | None = None,
    axis_name: str | None = None,
) -> RunningStats:
    """Merges batch `x` (float32 [..., *shape]) into `stats`.

    All leading axes of `x` beyond `stats.mean.ndim` are batch axes. `mask` (float32 of the
    batch shape) weights samples (0 drops one). With `axis_name` the batch is the union of
    every device's `x` (same result on any number of devices, up to float rounding).
    """
    feat_ndim = stats.mean.ndim
    x = jnp.asarray(x, jnp.float32)
    x = x.reshape((-1,) + x.shape[x.ndim - feat_ndim :])
    w = jnp.ones(x.shape[:1], jnp.float32) if mask is None else jnp.reshape(mask, (-1,))
    w = w.astype(jnp.float32).reshape((-1,) + (1,) * feat_ndim)
    n_b = _psum(jnp.sum(w), axis_name)
    safe_n = jnp.maximum(n_b, 1.0)
    mean_b = _psum(jnp.sum(w * x, axis=0), axis_name) / safe_n
    # Two-pass centred second moment: stable where E[x^2] - E[x]^2 would cancel.
    m2_b = _psum(jnp.sum(w * jnp.square(x - mean_b), axis=0), axis_name)
    n_a = stats.count
    n = n_a + n_b
    safe_total = jnp.maximum(n, 1.0)
    delta = mean_b - stats.mean
    mean = stats.mean + delta * (n_b / safe_total)
    m2 = stats.var * n_a + m2_b + jnp.square(delta) * (n_a * n_b / safe_total)
    var = m2 / safe_total
    keep = n_b <= 0  # an empty batch leaves the statistics untouched
    return RunningStats(
        mean=jnp.where(keep, stats.mean, mean),
        var=jnp.where(keep, stats.var, var),
        count=n,
    )


def normalize(
    stats: RunningStats, x: jax.Array, clip: float | None = 5.0, eps: float = 1e-8
) -> jax.Array:
    """(x - mean) / sqrt(var + eps), clipped to [-clip, clip] unless `clip` is None."""
    y = (x - stats.mean) / jnp.sqrt(stats.var + eps)
    return y if clip is None else jnp.clip(y, -clip, clip)


def denormalize(stats: RunningStats, y: jax.Array, eps: float = 1e-8) -> jax.Array:
    """Inverse of `normalize` without clipping: y * sqrt(var + eps) + mean."""
    return y * jnp.sqrt(stats.var + eps) + stats.mean
