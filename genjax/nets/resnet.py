"""ResNet-18 + spatial softmax + MLP: the ManipGen visuomotor student (Flax linen).

Thesis ch.6 / ManipGen code: ResNet-18 trunk on the wrist depth stack, a spatial-softmax head
(32 key-points -> 64-D), concatenated with proprioception, into a 2-layer MLP of 4096 units
with a deterministic action output. GroupNorm replaces BatchNorm (no batch statistics to
carry through DAgger's jitted updates or the exported program; the usual choice in robot
policies). `ResNetConfig` sizes everything, so tests and CPU runs use narrow, shallow nets.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from envs_mjx.core.config import ConfigError, field
from genjax.nets.mlp import MLP, activation_fn


@dataclasses.dataclass(frozen=True)
class ResNetConfig:
    """Student network sizes (defaults: ResNet-18, 32 key-points, MLP 2 x 4096)."""

    widths: tuple[int, ...] = field((64, 128, 256, 512), doc="channels of each ResNet stage", low=1)
    blocks: tuple[int, ...] = field(
        (2, 2, 2, 2), doc="basic blocks per stage (ResNet-18: 2,2,2,2)", low=1
    )
    stem_width: int = field(64, doc="channels of the 7x7 stride-2 stem convolution", low=1)
    stem_pool: bool = field(True, doc="3x3 stride-2 max-pool after the stem (as in ResNet)")
    norm_groups: int = field(8, doc="GroupNorm groups (must divide every width)", low=1)
    keypoints: int = field(
        32, doc="spatial-softmax key-points (output 2 x keypoints features)", low=1
    )
    mlp_hidden: tuple[int, ...] = field((4096, 4096), doc="hidden sizes of the action MLP", low=1)
    activation: str = field("relu", doc="MLP activation", choices=("relu", "elu", "silu", "tanh"))
    dtype: str = field(
        "float32",
        doc="compute dtype of convolutions (bfloat16 on GPU is faster)",
        choices=("float32", "bfloat16"),
    )

    def __post_init__(self):
        if len(self.widths) != len(self.blocks):
            raise ConfigError(
                f"blocks: expected {len(self.widths)} values (one per width), got {self.blocks!r}"
            )
        for w in (*self.widths, self.stem_width):
            if w % self.norm_groups:
                raise ConfigError(f"norm_groups: {self.norm_groups} does not divide width {w}")


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with GroupNorm and a projected shortcut when the shape changes."""

    width: int
    stride: int
    groups: int
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        y = nn.Conv(
            self.width,
            (3, 3),
            (self.stride, self.stride),
            padding=1,
            use_bias=False,
            dtype=self.dtype,
            name="conv1",
        )(x)
        y = nn.relu(nn.GroupNorm(self.groups, name="norm1")(y))
        y = nn.Conv(self.width, (3, 3), padding=1, use_bias=False, dtype=self.dtype, name="conv2")(
            y
        )
        y = nn.GroupNorm(self.groups, scale_init=nn.initializers.zeros, name="norm2")(y)
        if x.shape[-1] != self.width or self.stride != 1:
            x = nn.Conv(
                self.width,
                (1, 1),
                (self.stride, self.stride),
                use_bias=False,
                dtype=self.dtype,
                name="proj",
            )(x)
            x = nn.GroupNorm(self.groups, name="proj_norm")(x)
        return nn.relu(x + y)


def spatial_softmax(features: jax.Array) -> jax.Array:
    """Expected image coordinates of each channel's softmax: [B, H, W, K] -> [B, 2K] in [-1, 1]
    (x then y per key-point)."""
    b, h, w, k = features.shape
    logits = features.reshape(b, h * w, k).astype(jnp.float32)
    attn = jax.nn.softmax(logits, axis=1)
    ys, xs = jnp.meshgrid(jnp.linspace(-1.0, 1.0, h), jnp.linspace(-1.0, 1.0, w), indexing="ij")
    ex = jnp.einsum("bpk,p->bk", attn, xs.reshape(-1))
    ey = jnp.einsum("bpk,p->bk", attn, ys.reshape(-1))
    return jnp.stack([ex, ey], -1).reshape(b, 2 * k)


class ResNetEncoder(nn.Module):
    """Image float32 [B, H, W, C] -> spatial-softmax key-points float32 [B, 2 * keypoints]."""

    config: ResNetConfig

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        cfg = self.config
        dt = jnp.bfloat16 if cfg.dtype == "bfloat16" else jnp.float32
        x = nn.Conv(
            cfg.stem_width, (7, 7), (2, 2), padding=3, use_bias=False, dtype=dt, name="stem"
        )(x)
        x = nn.relu(nn.GroupNorm(cfg.norm_groups, name="stem_norm")(x))
        if cfg.stem_pool:
            x = nn.max_pool(x, (3, 3), (2, 2), padding="SAME")
        for s, (width, n) in enumerate(zip(cfg.widths, cfg.blocks, strict=True)):
            for i in range(n):
                stride = 2 if (i == 0 and s > 0) else 1
                x = BasicBlock(width, stride, cfg.norm_groups, dt, name=f"stage{s}_block{i}")(x)
        x = nn.Conv(cfg.keypoints, (1, 1), dtype=dt, name="keypoint_conv")(x)
        return spatial_softmax(x)


class VisuomotorPolicy(nn.Module):
    """(image float32 [B, H, W, C], proprio float32 [B, P]) -> action float32 [B, A] (raw,
    unbounded; `make_inference_fn` clips it to [-1, 1])."""

    config: ResNetConfig
    action_size: int

    @nn.compact
    def __call__(self, image: jax.Array, proprio: jax.Array) -> jax.Array:
        cfg = self.config
        kp = ResNetEncoder(cfg, name="encoder")(image)
        x = jnp.concatenate([kp, proprio.astype(jnp.float32)], -1)
        x = MLP(tuple(cfg.mlp_hidden), cfg.activation, activate_final=True, name="mlp")(x)
        activation_fn(cfg.activation)  # validates the name early
        return nn.Dense(self.action_size, name="action")(x)
