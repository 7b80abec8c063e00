"""PointNet++ set abstraction in pure JAX: farthest point sampling, ball query, grouping.

Replaces the `pointnet2_ops` CUDA extension the original Neural MP / M-piNets code needs
(the build users most often fail at) with jit/vmap-able JAX, keeping its semantics:
* `farthest_point_sampling` starts at point 0 and repeatedly takes the point farthest from
  the chosen set (squared Euclidean distance, first index on ties);
* `ball_query` returns, per centre, the first `num_samples` point indices (in index order)
  strictly inside `radius`, padding with the first one found (0 when none is);
* a set-abstraction layer groups `[xyz - centre, features]` of those neighbours, runs a
  shared MLP (Dense + ReLU, `pointnet2_ops` SharedMLP with bn=False as in M-piNets) and
  max-pools over the neighbours; the global layer does the same over all points with
  absolute xyz (`GroupAll(use_xyz=True)`).
`PointNet2Encoder` is the Neural MP / M-piNets encoder (thesis app. ch.5 table): SA(128,
r 0.05, 64, [64, 64, 64]) -> SA(64, r 0.3, 64, [128, 128, 256]) -> global SA [512, 512] ->
MLP 512 -> 2048 -> 1024 -> 1024 with GroupNorm(16) + LeakyReLU between layers.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


def farthest_point_sampling(points: jax.Array, num_samples: int) -> jax.Array:
    """Indices int32 [num_samples] of `num_samples` farthest-point-sampled rows of
    `points` float32 [N, 3] (unbatched; vmap for batches). Starts at index 0."""
    n = points.shape[0]

    def body(i, carry):
        idx, dist, last = carry
        d = jnp.sum(jnp.square(points - points[last]), axis=-1)
        dist = jnp.minimum(dist, d)
        nxt = jnp.argmax(dist).astype(jnp.int32)
        return idx.at[i].set(nxt), dist, nxt

    idx = jnp.zeros((num_samples,), jnp.int32)
    dist = jnp.full((n,), jnp.inf, points.dtype)
    idx, _, _ = jax.lax.fori_loop(1, num_samples, body, (idx, dist, jnp.int32(0)))
    return idx


def ball_query(points: jax.Array, centres: jax.Array, radius: float, num_samples: int) -> jax.Array:
    """Neighbour indices int32 [K, num_samples]: for each of `centres` [K, 3] the first
    `num_samples` rows of `points` [N, 3] with squared distance < radius^2, in index order,
    padded with the first such row (0 when there is none). Unbatched; vmap for batches.

    The k-th neighbour is found by binary search in the running count of in-ball points
    (`searchsorted` on a cumsum), which avoids sorting N points per centre.
    """
    n = points.shape[0]
    d2 = jnp.sum(jnp.square(centres[:, None, :] - points[None, :, :]), axis=-1)  # [K, N]
    inside = d2 < radius * radius
    count = jnp.cumsum(inside.astype(jnp.int32), axis=-1)  # [K, N], non-decreasing
    ranks = jnp.arange(1, num_samples + 1, dtype=jnp.int32)
    idx = jax.vmap(lambda c: jnp.searchsorted(c, ranks, side="left"))(count)  # [K, S]
    idx = idx.astype(jnp.int32)
    first = jnp.where(count[:, -1:] > 0, idx[:, :1], 0)
    return jnp.where(idx < n, idx, first)


def group(
    points: jax.Array, features: jax.Array | None, centres: jax.Array, idx: jax.Array
) -> jax.Array:
    """Grouped neighbourhoods [K, S, 3 + C]: `[points[idx] - centre, features[idx]]`."""
    rel = points[idx] - centres[:, None, :]
    if features is None:
        return rel
    return jnp.concatenate([rel, features[idx]], axis=-1)


def _flatten_batch(x: jax.Array, event_dims: int) -> tuple[jax.Array, tuple[int, ...]]:
    lead = x.shape[: x.ndim - event_dims]
    return x.reshape((-1,) + x.shape[x.ndim - event_dims :]), lead


class SharedMLP(nn.Module):
    """Dense + ReLU layers applied to the last axis (a 1x1 conv over points)."""

    features: Sequence[int]
    dtype: jnp.dtype | None = None  # computation dtype (e.g. bfloat16); params stay float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, f in enumerate(self.features):
            x = nn.relu(nn.Dense(f, dtype=self.dtype, name=f"dense_{i}")(x))
        return x


class SetAbstraction(nn.Module):
    """One PointNet++ SA layer.

    (xyz float32 [B, N, 3], features [B, N, C] | None) -> (centres [B, K, 3],
    features [B, K, mlp[-1]]), K = `num_centres`.
    """

    num_centres: int
    radius: float
    num_samples: int
    mlp: Sequence[int]
    dtype: jnp.dtype | None = None

    @nn.compact
    def __call__(self, xyz: jax.Array, features: jax.Array | None) -> tuple[jax.Array, jax.Array]:
        fps = jax.vmap(farthest_point_sampling, in_axes=(0, None))(xyz, self.num_centres)
        centres = jnp.take_along_axis(xyz, fps[..., None], axis=1)
        idx = jax.vmap(ball_query, in_axes=(0, 0, None, None))(
            xyz, centres, self.radius, self.num_samples
        )
        grouped = jax.vmap(group)(xyz, features, centres, idx)  # [B, K, S, 3 + C]
        h = SharedMLP(self.mlp, self.dtype, name="mlp")(grouped)
        return centres, jnp.max(h, axis=2)


class GlobalSetAbstraction(nn.Module):
    """Global SA: shared MLP over `[xyz, features]` of every point, max-pooled: [B, mlp[-1]]."""

    mlp: Sequence[int]
    dtype: jnp.dtype | None = None

    @nn.compact
    def __call__(self, xyz: jax.Array, features: jax.Array) -> jax.Array:
        h = SharedMLP(self.mlp, self.dtype, name="mlp")(jnp.concatenate([xyz, features], axis=-1))
        return jnp.max(h, axis=1)


class PointNet2Encoder(nn.Module):
    """Segmented point cloud -> embedding (Neural MP / M-piNets PointNet++).

    xyz float32 [..., N, 3] (metres, robot base frame), features float32 [..., N, C]
    (here the one-hot segment label) -> float32 [..., head[-1]]. Any leading dims.
    """

    sa1: tuple[int, float, int] = (128, 0.05, 64)  # centres, radius (m), samples
    sa1_mlp: Sequence[int] = (64, 64, 64)
    sa2: tuple[int, float, int] = (64, 0.3, 64)
    sa2_mlp: Sequence[int] = (128, 128, 256)
    global_mlp: Sequence[int] = (512, 512)
    head: Sequence[int] = (2048, 1024, 1024)
    groups: int = 16
    dtype: jnp.dtype | None = None  # shared-MLP computation dtype; FPS/ball query stay float32

    @nn.compact
    def __call__(self, xyz: jax.Array, features: jax.Array) -> jax.Array:
        xyz, lead = _flatten_batch(xyz, 2)
        features, _ = _flatten_batch(features, 2)
        c1, f1 = SetAbstraction(*self.sa1, self.sa1_mlp, self.dtype, name="sa1")(xyz, features)
        c2, f2 = SetAbstraction(*self.sa2, self.sa2_mlp, self.dtype, name="sa2")(c1, f1)
        h = GlobalSetAbstraction(self.global_mlp, self.dtype, name="sa_global")(c2, f2)
        h = h.astype(jnp.float32)
        for i, f in enumerate(self.head):
            h = nn.Dense(f, name=f"head_{i}")(h)
            if i < len(self.head) - 1:
                h = nn.GroupNorm(num_groups=self.groups, name=f"head_norm_{i}")(h)
                h = nn.leaky_relu(h)
        return h.reshape(lead + (h.shape[-1],))


__all__ = [
    "GlobalSetAbstraction",
    "PointNet2Encoder",
    "SetAbstraction",
    "SharedMLP",
    "ball_query",
    "farthest_point_sampling",
    "group",
]
