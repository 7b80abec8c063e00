"""Depth/mask augmentation statistics: edge-noise shift rate and std, hole probability and
fill, crop offsets, mask erase probability and area, mask shift."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from genjax.augment import (
    AugmentConfig,
    augment_batch,
    center_crop,
    edge_noise,
    erase_rectangle,
    hole_mask,
    random_crop,
    shift_mask,
)

CFG = AugmentConfig()
H = 84


def _keys(n, seed=0):
    return jax.random.split(jax.random.PRNGKey(seed), n)


def test_edge_noise_shift_rate_and_std():
    # On a horizontal ramp depth = c / 83 the resampled value reveals the column shift.
    ramp = jnp.tile(jnp.arange(H, dtype=jnp.float32)[None] / (H - 1), (H, 1))
    out = jax.jit(jax.vmap(lambda k: edge_noise(k, ramp, 0.8, 0.5)))(_keys(8))
    dx = (np.asarray(out) - np.asarray(ramp)[None]) * (H - 1)
    inner = dx[:, 4:-4, 4:-4]  # away from the clamped border
    moved = np.abs(inner) > 1e-4
    assert moved.mean() == pytest.approx(0.8, abs=0.02)
    assert inner[moved].std() == pytest.approx(0.5, abs=0.03)


def test_random_holes_probability_and_fill():
    masks = np.asarray(jax.jit(jax.vmap(lambda k: hole_mask(k, (H, H), CFG)))(_keys(400)))
    has = masks.any((1, 2))
    assert has.mean() == pytest.approx(0.5, abs=0.08)  # p = 0.5 per image
    frac = masks[has].mean((1, 2))
    # Threshold U(0.6, 0.9) on min-max normalised blurred noise: a minority of the pixels
    # (heavy blur + low threshold gives the largest holes, ~60% at most).
    assert 0.0 < frac.min() and frac.max() < 0.8 and 0.01 < np.median(frac) < 0.2
    img = jnp.full((H, H, 3), 0.3)
    out = np.asarray(
        augment_batch(
            jax.random.PRNGKey(1),
            jnp.tile(img[None], (64, 1, 1, 1)),
            AugmentConfig(edge_prob=0.0, crop=0),
        )
    )
    depth = out[..., 0]
    hole = np.isclose(depth, 1.0)
    assert np.all(np.isclose(depth, 0.3, atol=1e-6) | hole)  # holes are filled with 1.0 (far)
    assert 0.2 < hole.any((1, 2)).mean() < 0.8


def test_random_and_center_crop():
    img = jnp.arange(H * H, dtype=jnp.float32).reshape(H, H, 1) * jnp.ones((1, 1, 3))
    crops = np.asarray(jax.jit(jax.vmap(lambda k: random_crop(k, img, 76)))(_keys(300)))
    assert crops.shape == (300, 76, 76, 3)
    r0, c0 = crops[:, 0, 0, 0] // H, crops[:, 0, 0, 0] % H
    assert r0.min() == 0 and r0.max() == 8 and c0.min() == 0 and c0.max() == 8  # 9 offsets
    np.testing.assert_array_equal(crops[:, :, :, 1], crops[:, :, :, 0])  # same crop per channel
    cc = np.asarray(center_crop(img, 76))
    assert cc[0, 0, 0] == 4 * H + 4


def test_mask_erase_and_shift():
    mask = jnp.ones((H, H))
    er = np.asarray(jax.jit(jax.vmap(lambda k: erase_rectangle(k, mask, CFG)))(_keys(400)))
    erased = 1.0 - er.mean((1, 2))
    hit = erased > 0
    assert hit.mean() == pytest.approx(0.4, abs=0.07)
    assert erased[hit].min() > 0.05 and erased[hit].max() < 0.55  # area U(0.1, 0.5), rounded
    cfg = AugmentConfig(seg_shift_prob=1.0, seg_shift_max=3)
    dot = jnp.zeros((H, H)).at[40, 40].set(1.0)
    out = np.asarray(jax.jit(jax.vmap(lambda k: shift_mask(k, dot, cfg)))(_keys(200)))
    pos = np.argwhere(out > 0)[:, 1:]
    assert len(pos) == 200 and np.abs(pos - 40).max() == 3
    p_shift = np.asarray(jax.vmap(lambda k: shift_mask(k, dot, CFG))(_keys(400)))
    assert (p_shift[:, 40, 40] == 0).mean() == pytest.approx(0.1 * (1 - 1 / 17**2), abs=0.04)
