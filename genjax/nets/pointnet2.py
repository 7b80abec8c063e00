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
`farthest_point_sampling_batched(points, k, impl)` runs FPS over a batch either as the vmapped
JAX loop above (`impl="jax"`: per iteration a few small kernels, so on a GPU the 127 + 63
sequential iterations of the two SA layers are launch-bound) or as one Pallas kernel per
batch element that keeps the cloud on chip for all iterations (`impl="pallas"`, Triton on
GPUs, the interpreter elsewhere; the same indices).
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


def _fps_kernel(x_ref, y_ref, z_ref, idx_ref, *, num_samples: int, n: int, by_index: bool):
    """One batch element: all FPS iterations on chip. Refs x/y/z [1, P] (P = next power of
    two >= n; padded points start at -inf distance so they are never chosen), idx [1, S].
    The last chosen point's coordinates come from three masked block sums, or (`by_index`)
    from scalar loads at its index: the same values, so the same indices, with one min and
    one argmax over the block per iteration instead of five reductions."""
    x, y, z = x_ref[0, :], y_ref[0, :], z_ref[0, :]
    lanes = jax.lax.broadcasted_iota(jnp.int32, x.shape, 0)
    slots = jax.lax.broadcasted_iota(jnp.int32, (idx_ref.shape[1],), 0)
    dist = jnp.where(lanes < n, jnp.inf, -jnp.inf).astype(x.dtype)

    def body(i, carry):
        dist, last, idx = carry
        if by_index:
            px, py, pz = x_ref[0, last], y_ref[0, last], z_ref[0, last]
        else:
            hit = lanes == last
            px = jnp.sum(jnp.where(hit, x, 0.0))
            py = jnp.sum(jnp.where(hit, y, 0.0))
            pz = jnp.sum(jnp.where(hit, z, 0.0))
        d = jnp.square(x - px) + jnp.square(y - py) + jnp.square(z - pz)
        dist = jnp.minimum(dist, d)
        nxt = jnp.argmax(dist).astype(jnp.int32)
        return dist, nxt, jnp.where(slots == i, nxt, idx)

    idx0 = jnp.zeros(slots.shape, jnp.int32)
    _, _, idx = jax.lax.fori_loop(1, num_samples, body, (dist, jnp.int32(0), idx0))
    idx_ref[0, :] = idx


#: Pallas FPS implementations -> `_fps_kernel`'s `by_index`.
_FPS_KERNELS = {"pallas": False, "pallas_load": True}
#: Triton warps per FPS kernel under impl "auto" on a GPU (8 and 16 measured alike on an H200).
AUTO_FPS_WARPS = 8


def _next_pow2(n: int) -> int:
    return 1 << max(0, (n - 1).bit_length())


def resolve_fps_impl(impl: str, num_warps: int | None, backend: str) -> tuple[str, int | None]:
    """(impl, num_warps) that `farthest_point_sampling_batched` runs for `impl` on `backend`:
    "auto" is "pallas_load" with `AUTO_FPS_WARPS` warps (unless given) on "gpu", else "jax"."""
    if impl != "auto":
        return impl, num_warps
    if backend != "gpu":
        return "jax", num_warps
    return "pallas_load", AUTO_FPS_WARPS if num_warps is None else num_warps


def farthest_point_sampling_batched(
    points: jax.Array, num_samples: int, impl: str = "jax", num_warps: int | None = None
) -> jax.Array:
    """`farthest_point_sampling` over a batch: points float32 [B, N, 3] -> int32 [B, S].

    impl "jax": the vmapped loop; "pallas": one Pallas kernel per batch element (Triton on a
    GPU, the Pallas interpreter on other backends), identical indices; "pallas_load": the same
    kernel reading the last chosen point by index (no masked reductions), identical indices;
    `num_warps` (GPU only) overrides Triton's warps per kernel; "auto": "pallas_load" with
    `AUTO_FPS_WARPS` warps on a GPU, else "jax". On an H200 the SA1 sampling of a TTO plan
    (100 clouds x 8192 points -> 128 centres, 100 calls) took 46.7 ms as "pallas", 29.7 ms as
    "pallas_load" and 13.9 ms as "pallas_load" with 8 warps, and a whole TTO plan 0.318 s with
    "pallas" vs 0.304 s with "pallas_load" (0.424 s with "jax" on 2026-12-13;
    `benchmarks/results/2026-12-22_neural_mp_tto_fps_h200.json`)."""
    impl, num_warps = resolve_fps_impl(impl, num_warps, jax.default_backend())
    if impl == "jax":
        return jax.vmap(farthest_point_sampling, in_axes=(0, None))(points, num_samples)
    if impl not in _FPS_KERNELS:
        raise ValueError(
            f"fps_impl: must be 'jax', 'pallas', 'pallas_load' or 'auto', got {impl!r}"
        )
    import functools

    from jax.experimental import pallas as pl

    b, n, _ = points.shape
    p, s = _next_pow2(n), _next_pow2(num_samples)
    xyz = jnp.moveaxis(points.astype(jnp.float32), -1, 0)  # [3, B, N]
    xyz = jnp.pad(xyz, ((0, 0), (0, 0), (0, p - n)))
    row = pl.BlockSpec((1, p), lambda i: (i, 0))
    gpu = jax.default_backend() == "gpu"
    params = {}
    if gpu and num_warps is not None:
        from jax.experimental.pallas import triton as pltriton

        params["compiler_params"] = pltriton.CompilerParams(num_warps=num_warps)
    idx = pl.pallas_call(
        functools.partial(_fps_kernel, num_samples=num_samples, n=n, by_index=_FPS_KERNELS[impl]),
        out_shape=jax.ShapeDtypeStruct((b, s), jnp.int32),
        grid=(b,),
        in_specs=[row, row, row],
        out_specs=pl.BlockSpec((1, s), lambda i: (i, 0)),
        interpret=not gpu,
        **params,
    )(xyz[0], xyz[1], xyz[2])
    return idx[:, :num_samples]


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
    fps_impl: str = "jax"  # `farthest_point_sampling_batched` impl

    @nn.compact
    def __call__(self, xyz: jax.Array, features: jax.Array | None) -> tuple[jax.Array, jax.Array]:
        fps = farthest_point_sampling_batched(xyz, self.num_centres, self.fps_impl)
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
    fps_impl: str = "jax"  # farthest point sampling: "jax" loop or "pallas" kernel

    @nn.compact
    def __call__(self, xyz: jax.Array, features: jax.Array) -> jax.Array:
        xyz, lead = _flatten_batch(xyz, 2)
        features, _ = _flatten_batch(features, 2)
        sa = dict(dtype=self.dtype, fps_impl=self.fps_impl)
        c1, f1 = SetAbstraction(*self.sa1, self.sa1_mlp, **sa, name="sa1")(xyz, features)
        c2, f2 = SetAbstraction(*self.sa2, self.sa2_mlp, **sa, name="sa2")(c1, f1)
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
    "farthest_point_sampling_batched",
    "group",
]
