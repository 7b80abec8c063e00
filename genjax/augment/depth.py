"""On-device depth / mask augmentations of the ManipGen student (thesis app. "Data Augmentation").

All functions are pure, act on ONE image and take a PRNG key, so they jit and vmap over a
minibatch (`augment_batch`); nothing leaves the device. Parameters live in `AugmentConfig`:

  * edge noise: each pixel, with probability `edge_prob` (0.8), samples its value at a
    position shifted by N(0, `edge_std`^2) px (0.5) in x and y, bilinearly interpolated;
  * random holes: with probability `hole_prob` (0.5) per image, U(0, 1) noise blurred by a
    Gaussian (odd kernel size U{3..27}, sigma U(1, 7)), min-max normalised to [0, 1], and pixels
    whose value exceeds a threshold U(0.6, 0.9) are set to `hole_fill` (1.0 = "far", as in the
    ManipGen code; the thesis text says zeroed);
  * random crop to `crop` x `crop` (76 of 84) with the same offset for every channel
    (evaluation and deployment use `center_crop`);
  * target mask: random erasing with probability 0.4 (area fraction U(0.1, 0.5), log-uniform
    aspect ratio in [0.3, 3.3]) and, with probability 0.1, an integer shift of up to
    `seg_shift_max` px.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from envs_mjx.core.config import ConfigError, field


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """Augmentation parameters (defaults: the thesis / ManipGen code values)."""

    enabled: bool = field(True, doc="apply augmentations during DAgger updates")
    edge_prob: float = field(
        0.8, doc="per-pixel probability of an edge-noise shift", low=0.0, high=1.0
    )
    edge_std: float = field(0.5, doc="edge-noise shift std (pixels)", low=0.0)
    hole_prob: float = field(0.5, doc="per-image probability of random holes", low=0.0, high=1.0)
    hole_kernel: tuple[int, ...] = field(
        (3, 27), doc="Gaussian blur kernel size range (odd, pixels)", low=1
    )
    hole_sigma: tuple[float, ...] = field(
        (1.0, 7.0), doc="Gaussian blur sigma range (pixels)", low=0.01
    )
    hole_threshold: tuple[float, ...] = field(
        (0.6, 0.9), doc="mask threshold range", low=0.0, high=1.0
    )
    hole_fill: float = field(
        1.0, doc="depth written into holes (1.0 = far, the ManipGen code; 0 = thesis)"
    )
    crop: int = field(76, doc="random-crop size (pixels; 0 = no crop)", low=0)
    seg_erase_prob: float = field(
        0.4, doc="per-image probability of erasing a mask rectangle", low=0.0, high=1.0
    )
    seg_erase_scale: tuple[float, ...] = field(
        (0.1, 0.5), doc="erased area fraction range", low=0.0, high=1.0
    )
    seg_erase_ratio: tuple[float, ...] = field(
        (0.3, 3.3), doc="erased rectangle aspect-ratio range", low=0.01
    )
    seg_shift_prob: float = field(
        0.1, doc="per-image probability of shifting the mask", low=0.0, high=1.0
    )
    seg_shift_max: int = field(8, doc="largest mask shift (pixels)", low=0)

    def __post_init__(self):
        for name in (
            "hole_kernel",
            "hole_sigma",
            "hole_threshold",
            "seg_erase_scale",
            "seg_erase_ratio",
        ):
            v = getattr(self, name)
            if len(v) != 2 or v[0] > v[1]:
                raise ConfigError(f"{name}: expected (low, high) with low <= high, got {v!r}")


def edge_noise(key: jax.Array, depth: jax.Array, prob: float, std: float) -> jax.Array:
    """float32 [H, W] -> [H, W]: per-pixel shifted bilinear resample (edge artefacts)."""
    h, w = depth.shape
    k1, k2 = jax.random.split(key)
    shift = std * jax.random.normal(k1, (2, h, w))
    shift = shift * jax.random.bernoulli(k2, prob, (1, h, w))
    r, c = jnp.meshgrid(
        jnp.arange(h, dtype=jnp.float32), jnp.arange(w, dtype=jnp.float32), indexing="ij"
    )
    coords = [jnp.clip(r + shift[0], 0, h - 1), jnp.clip(c + shift[1], 0, w - 1)]
    return jax.scipy.ndimage.map_coordinates(depth, coords, order=1, mode="nearest")


def _gaussian_kernel(size: jax.Array, sigma: jax.Array, max_size: int) -> jax.Array:
    """1-D Gaussian of traced odd `size` (<= max_size) embedded in a [max_size] array."""
    x = jnp.arange(max_size, dtype=jnp.float32) - (max_size - 1) / 2
    g = jnp.exp(-0.5 * jnp.square(x / sigma)) * (jnp.abs(x) <= (size - 1) / 2)
    return g / jnp.sum(g)


def _blur(img: jax.Array, kernel: jax.Array) -> jax.Array:
    """Separable blur of [H, W] with the 1-D `kernel` [K] (edge padding)."""
    k = kernel.shape[0]
    pad = k // 2
    x = jnp.pad(img, pad, mode="edge")[None, :, :, None]
    dn = ("NHWC", "HWIO", "NHWC")
    x = jax.lax.conv_general_dilated(
        x, kernel.reshape(1, k, 1, 1), (1, 1), "VALID", dimension_numbers=dn
    )
    x = jax.lax.conv_general_dilated(
        x, kernel.reshape(k, 1, 1, 1), (1, 1), "VALID", dimension_numbers=dn
    )
    return x[0, :, :, 0]


def hole_mask(key: jax.Array, shape: tuple[int, int], cfg: AugmentConfig) -> jax.Array:
    """bool [H, W]: where the random-holes augmentation writes `hole_fill` (all False with
    probability 1 - hole_prob)."""
    ks = jax.random.split(key, 5)
    lo, hi = cfg.hole_kernel
    lo_i, hi_i = (int(lo) - 1) // 2, (int(hi) - 1) // 2  # odd sizes 2i + 1
    size = 2 * jax.random.randint(ks[0], (), lo_i, hi_i + 1) + 1
    sigma = jax.random.uniform(ks[1], (), minval=cfg.hole_sigma[0], maxval=cfg.hole_sigma[1])
    noise = jax.random.uniform(ks[2], shape)
    blurred = _blur(noise, _gaussian_kernel(size, sigma, 2 * hi_i + 1))
    mn, mx = jnp.min(blurred), jnp.max(blurred)
    norm = (blurred - mn) / jnp.maximum(mx - mn, 1e-8)
    thr = jax.random.uniform(ks[3], (), minval=cfg.hole_threshold[0], maxval=cfg.hole_threshold[1])
    return (norm > thr) & jax.random.bernoulli(ks[4], cfg.hole_prob)


def random_holes(key: jax.Array, depth: jax.Array, cfg: AugmentConfig) -> jax.Array:
    """float32 [H, W] -> [H, W] with blurred-noise holes set to `cfg.hole_fill`."""
    return jnp.where(hole_mask(key, depth.shape, cfg), cfg.hole_fill, depth)


def random_crop(key: jax.Array, image: jax.Array, size: int) -> jax.Array:
    """[H, W, C] -> [size, size, C] at a uniformly random offset (same for all channels)."""
    h, w = image.shape[:2]
    k1, k2 = jax.random.split(key)
    r = jax.random.randint(k1, (), 0, h - size + 1)
    c = jax.random.randint(k2, (), 0, w - size + 1)
    return jax.lax.dynamic_slice(image, (r, c, 0), (size, size, image.shape[2]))


def center_crop(image: jax.Array, size: int) -> jax.Array:
    """[..., H, W, C] -> [..., size, size, C], the centred window (rounding down)."""
    if size <= 0:
        return image
    h, w = image.shape[-3], image.shape[-2]
    r, c = (h - size) // 2, (w - size) // 2
    return image[..., r : r + size, c : c + size, :]


def erase_rectangle(key: jax.Array, mask: jax.Array, cfg: AugmentConfig) -> jax.Array:
    """[H, W] -> [H, W] with, w.p. `seg_erase_prob`, one random rectangle zeroed."""
    h, w = mask.shape
    ks = jax.random.split(key, 5)
    area = (
        h
        * w
        * jax.random.uniform(
            ks[0], (), minval=cfg.seg_erase_scale[0], maxval=cfg.seg_erase_scale[1]
        )
    )
    log_r = jax.random.uniform(
        ks[1], (), minval=jnp.log(cfg.seg_erase_ratio[0]), maxval=jnp.log(cfg.seg_erase_ratio[1])
    )
    ratio = jnp.exp(log_r)
    eh = jnp.clip(jnp.round(jnp.sqrt(area * ratio)), 1, h).astype(jnp.int32)
    ew = jnp.clip(jnp.round(jnp.sqrt(area / ratio)), 1, w).astype(jnp.int32)
    r0 = jax.random.randint(ks[2], (), 0, h - eh + 1)
    c0 = jax.random.randint(ks[3], (), 0, w - ew + 1)
    rr, cc = jnp.arange(h)[:, None], jnp.arange(w)[None, :]
    rect = (rr >= r0) & (rr < r0 + eh) & (cc >= c0) & (cc < c0 + ew)
    return jnp.where(rect & jax.random.bernoulli(ks[4], cfg.seg_erase_prob), 0.0, mask)


def shift_mask(key: jax.Array, mask: jax.Array, cfg: AugmentConfig) -> jax.Array:
    """[H, W] -> [H, W] translated by integer (dy, dx) in [-max, max] w.p. `seg_shift_prob`
    (pixels shifted in from outside are 0)."""
    h, w = mask.shape
    k1, k2 = jax.random.split(key)
    d = jax.random.randint(k1, (2,), -cfg.seg_shift_max, cfg.seg_shift_max + 1)
    d = d * jax.random.bernoulli(k2, cfg.seg_shift_prob)
    rr = jnp.arange(h)[:, None] - d[0]
    cc = jnp.arange(w)[None, :] - d[1]
    inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    return jnp.where(inside, mask[jnp.clip(rr, 0, h - 1), jnp.clip(cc, 0, w - 1)], 0.0)


def augment_depth(key: jax.Array, depth: jax.Array, cfg: AugmentConfig) -> jax.Array:
    """Edge noise then random holes on one depth image [H, W]."""
    k1, k2 = jax.random.split(key)
    depth = edge_noise(k1, depth, cfg.edge_prob, cfg.edge_std)
    return random_holes(k2, depth, cfg)


def augment_mask(key: jax.Array, mask: jax.Array, cfg: AugmentConfig) -> jax.Array:
    """Random erase then random shift on one target mask [H, W]."""
    k1, k2 = jax.random.split(key)
    return shift_mask(k2, erase_rectangle(k1, mask, cfg), cfg)


def augment_student_image(key: jax.Array, image: jax.Array, cfg: AugmentConfig) -> jax.Array:
    """The student stack [H, W, 3] = (depth, depth0, seg0) -> augmented and cropped
    [crop, crop, 3] (or [H, W, 3] when `crop` is 0). Disabled: only the centre crop."""
    if not cfg.enabled:
        return center_crop(image, cfg.crop)
    ks = jax.random.split(key, 4)
    depth = augment_depth(ks[0], image[..., 0], cfg)
    depth0 = augment_depth(ks[1], image[..., 1], cfg)
    seg0 = augment_mask(ks[2], image[..., 2], cfg)
    out = jnp.stack([depth, depth0, seg0], -1)
    return random_crop(ks[3], out, cfg.crop) if cfg.crop > 0 else out


def augment_batch(key: jax.Array, images: jax.Array, cfg: AugmentConfig) -> jax.Array:
    """`augment_student_image` over a batch [B, H, W, 3] with independent keys."""
    keys = jax.random.split(key, images.shape[0])
    return jax.vmap(lambda k, x: augment_student_image(k, x, cfg))(keys, images)
