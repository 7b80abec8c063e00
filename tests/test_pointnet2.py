"""PointNet++ primitives against NumPy references (pointnet2_ops semantics) and the
thesis-size encoder's shapes and parameter count."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from genjax.nets.pointnet2 import (
    PointNet2Encoder,
    SetAbstraction,
    ball_query,
    farthest_point_sampling,
    farthest_point_sampling_batched,
    group,
)


def _fps_ref(points: np.ndarray, k: int) -> np.ndarray:
    """pointnet2_ops furthest_point_sampling: start at 0, then argmax of min sq. distance."""
    idx = [0]
    dist = np.full(len(points), np.inf)
    for _ in range(k - 1):
        dist = np.minimum(dist, np.sum((points - points[idx[-1]]) ** 2, axis=1))
        idx.append(int(np.argmax(dist)))
    return np.array(idx)


def _ball_ref(points: np.ndarray, centres: np.ndarray, r: float, s: int) -> np.ndarray:
    """pointnet2_ops ball_query: first s in-ball indices in order, padded with the first."""
    out = np.zeros((len(centres), s), np.int64)
    for i, c in enumerate(centres):
        hits = [j for j in range(len(points)) if np.sum((points[j] - c) ** 2) < r * r][:s]
        if hits:
            out[i, : len(hits)] = hits
            out[i, len(hits) :] = hits[0]
    return out


def test_fps_golden_line():
    # Points at x = 0, 1, 3, 10: from 0 the farthest is 10 (idx 3); then min distances are
    # 1 (x=1) and 3 (x=3) -> idx 2; then idx 1.
    pts = jnp.array([[0.0, 0, 0], [1, 0, 0], [3, 0, 0], [10, 0, 0]])
    np.testing.assert_array_equal(np.asarray(farthest_point_sampling(pts, 4)), [0, 3, 2, 1])


def test_fps_matches_numpy_batched():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (3, 500, 3)).astype(np.float32)
    got = np.asarray(
        jax.jit(jax.vmap(farthest_point_sampling, in_axes=(0, None)), static_argnums=1)(pts, 40)
    )
    for b in range(3):
        np.testing.assert_array_equal(got[b], _fps_ref(pts[b].astype(np.float64), 40))
    assert all(len(set(g)) == 40 for g in got)  # never repeats a point


@pytest.mark.parametrize("impl", ["pallas", "pallas_load"])
def test_fps_pallas_kernel_gives_the_same_indices(impl):
    # The Pallas kernels (interpreted on CPU; Triton on GPUs) against the NumPy reference on
    # a non-power-of-two cloud (padded lanes must never be chosen), the golden line, and a
    # cloud with duplicate points (ties: first index, as jnp.argmax).
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, (2, 300, 3)).astype(np.float32)
    pts[1, 150:] = pts[1, :150]  # duplicates
    got = np.asarray(farthest_point_sampling_batched(jnp.asarray(pts), 24, impl=impl))
    assert got.shape == (2, 24) and got.dtype == np.int32
    for b in range(2):
        np.testing.assert_array_equal(got[b], _fps_ref(pts[b].astype(np.float64), 24))
    assert got.max() < 300
    line = jnp.array([[[0.0, 0, 0], [1, 0, 0], [3, 0, 0], [10, 0, 0]]])
    np.testing.assert_array_equal(
        np.asarray(farthest_point_sampling_batched(line, 4, impl=impl))[0], [0, 3, 2, 1]
    )
    jax_impl = farthest_point_sampling_batched(jnp.asarray(pts), 24, impl="jax")
    np.testing.assert_array_equal(np.asarray(jax_impl), got)


def test_encoder_with_pallas_fps_matches_the_jax_loop():
    enc = dict(sa1=(16, 0.2, 8), sa1_mlp=(8,), sa2=(8, 0.4, 8), sa2_mlp=(8,), global_mlp=(16,),
               head=(16, 16), groups=4)  # fmt: skip
    rng = np.random.default_rng(2)
    xyz = jnp.asarray(rng.uniform(-0.5, 0.5, (2, 100, 3)), jnp.float32)
    feat = jax.nn.one_hot(jnp.asarray(rng.integers(0, 3, (2, 100))), 3)
    a = PointNet2Encoder(**enc)
    params = a.init(jax.random.key(0), xyz, feat)
    ya = a.apply(params, xyz, feat)
    yb = PointNet2Encoder(**enc, fps_impl="pallas").apply(params, xyz, feat)
    np.testing.assert_allclose(np.asarray(ya), np.asarray(yb), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="fps_impl"):
        farthest_point_sampling_batched(xyz, 4, impl="cuda")
    # "auto" (the Neural MP default) is the jax loop off a GPU, and the same indices either way
    np.testing.assert_array_equal(farthest_point_sampling_batched(xyz, 8, impl="auto"),
                                  farthest_point_sampling_batched(xyz, 8, impl="jax"))  # fmt: skip


def test_auto_fps_is_the_index_kernel_with_eight_warps_on_a_gpu():
    """`fps_impl="auto"`: the fastest kernel measured on an H200 ("pallas_load", 8 warps) on a
    GPU, the jax loop elsewhere; an explicit impl or warp count is kept."""
    from genjax.nets.pointnet2 import resolve_fps_impl

    assert resolve_fps_impl("auto", None, "gpu") == ("pallas_load", 8)
    assert resolve_fps_impl("auto", 16, "gpu") == ("pallas_load", 16)
    assert resolve_fps_impl("auto", None, "cpu") == ("jax", None)
    assert resolve_fps_impl("pallas", None, "gpu") == ("pallas", None)


def test_ball_query_golden_and_padding():
    # Centre 0 at the origin, r = 1.5: points 0 (d=0), 1 (d=1) inside, 2 (d=2) outside,
    # 3 (d=0.5) inside -> [0, 1, 3, 0] with 4 samples (padded with the first, 0).
    # Centre 1 far away: no neighbour -> all zeros.
    pts = jnp.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 0.5, 0], [0, -1.2, 0]])
    centres = jnp.array([[0.0, 0, 0], [50, 0, 0]])
    got = np.asarray(ball_query(pts, centres, 1.5, 4))
    np.testing.assert_array_equal(got, [[0, 1, 3, 4], [0, 0, 0, 0]])
    got2 = np.asarray(ball_query(pts, centres, 1.1, 4))
    np.testing.assert_array_equal(got2, [[0, 1, 3, 0], [0, 0, 0, 0]])


def test_ball_query_matches_numpy():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, (400, 3)).astype(np.float32)
    centres = pts[_fps_ref(pts.astype(np.float64), 24)]
    for r, s in ((0.2, 8), (0.5, 32), (3.5, 16)):
        got = np.asarray(ball_query(jnp.asarray(pts), jnp.asarray(centres), r, s))
        np.testing.assert_array_equal(got, _ball_ref(pts, centres, r, s))


def test_group_is_relative_xyz_then_features():
    pts = jnp.array([[1.0, 2, 3], [4, 5, 6]])
    feats = jnp.array([[10.0], [20.0]])
    out = np.asarray(group(pts, feats, pts[:1], jnp.array([[1, 0]])))
    np.testing.assert_allclose(out, [[[3, 3, 3, 20], [0, 0, 0, 10]]])


def test_set_abstraction_max_pools_shared_mlp():
    rng = np.random.default_rng(2)
    xyz = jnp.asarray(rng.uniform(-0.2, 0.2, (2, 64, 3)), jnp.float32)
    feats = jnp.asarray(rng.normal(size=(2, 64, 3)), jnp.float32)
    sa = SetAbstraction(8, 0.1, 16, (5,))
    params = sa.init(jax.random.PRNGKey(0), xyz, feats)
    centres, out = sa.apply(params, xyz, feats)
    assert centres.shape == (2, 8, 3) and out.shape == (2, 8, 5)
    # Reference for batch 0: FPS, ball query, group, Dense + ReLU, max over neighbours.
    k, b = (params["params"]["mlp"]["dense_0"][n] for n in ("kernel", "bias"))
    x0 = np.asarray(xyz[0], np.float64)
    idx = _fps_ref(x0, 8)
    nb = _ball_ref(np.asarray(xyz[0]), np.asarray(xyz[0])[idx], 0.1, 16)
    g = np.concatenate([x0[nb] - x0[idx][:, None], np.asarray(feats[0])[nb]], -1)
    ref = np.maximum(g @ np.asarray(k) + np.asarray(b), 0).max(1)
    np.testing.assert_allclose(np.asarray(out[0]), ref, rtol=1e-4, atol=1e-5)


def test_thesis_encoder_sizes():
    # SA(128, 0.05, 64, [64,64,64]) -> SA(64, 0.3, 64, [128,128,256]) -> global [512,512]
    # -> 512-2048-1024-1024: 4.67M parameters (thesis: "4M"), 1024-D output, any lead dims.
    enc = PointNet2Encoder()
    xyz = jax.ShapeDtypeStruct((2, 3, 8192, 3), jnp.float32)
    params = jax.eval_shape(enc.init, jax.random.PRNGKey(0), xyz, xyz)
    n = sum(int(np.prod(x.shape)) for x in jax.tree.leaves(params))
    assert 4.5e6 < n < 4.8e6, n
    out = jax.eval_shape(enc.apply, params, xyz, xyz)
    assert out.shape == (2, 3, 1024)
