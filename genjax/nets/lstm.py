"""Stacked LSTM over short observation windows (robomimic RNN-policy style).

`StackedLSTM` is `num_layers` `OptimizedLSTMCell`s with dropout between layers. Neural MP
trains on windows of `history` consecutive steps starting from a zero state (robomimic
`seq_length`), so `window(x [B, T, F])` runs a whole window from zero and returns every
step's output; `step(carry, x)` advances one step for callers that manage the state.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp


class StackedLSTM(nn.Module):
    """`num_layers` LSTM layers of `features` units; carry = tuple of per-layer (c, h)."""

    features: int = 1024
    num_layers: int = 2
    dropout_rate: float = 0.0

    def setup(self):
        self.cells = [
            nn.OptimizedLSTMCell(self.features, name=f"layer_{i}") for i in range(self.num_layers)
        ]
        self.drop = nn.Dropout(self.dropout_rate)

    def zero_carry(self, batch_shape: tuple[int, ...]) -> tuple:
        z = jnp.zeros(tuple(batch_shape) + (self.features,), jnp.float32)
        return tuple((z, z) for _ in range(self.num_layers))

    def step(
        self, carry: tuple, x: jax.Array, deterministic: bool = True
    ) -> tuple[tuple, jax.Array]:
        """One step: (carry, x [..., F_in]) -> (carry, output [..., features])."""
        new = []
        for i, cell in enumerate(self.cells):
            c, x = cell(carry[i], x)
            new.append(c)
            if i < self.num_layers - 1:
                x = self.drop(x, deterministic=deterministic)
        return tuple(new), x

    def window(self, x: jax.Array, deterministic: bool = True) -> jax.Array:
        """Outputs [B, T, features] of a window x [B, T, F_in] run from the zero state."""
        carry = self.zero_carry(x.shape[:1])
        outs = []
        for t in range(x.shape[1]):  # T is the (short, static) history length
            carry, y = self.step(carry, x[:, t], deterministic)
            outs.append(y)
        return jnp.stack(outs, axis=1)

    def __call__(self, x: jax.Array, deterministic: bool = True) -> jax.Array:
        return self.window(x, deterministic)


__all__ = ["StackedLSTM"]
