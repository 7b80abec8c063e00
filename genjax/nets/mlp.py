"""Plain multi-layer perceptron (Flax linen), the trunk of the PPO policy and value nets.

Layers are named `hidden_0 .. hidden_{n-1}` so exported weights have stable names
(`genjax.export` relies on that order to rebuild the MLP without Flax).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

_ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "elu": nn.elu,
    "relu": nn.relu,
    "tanh": jnp.tanh,
    "silu": nn.silu,
}


def activation_fn(name: str) -> Callable[[jax.Array], jax.Array]:
    """The activation called `name` (one of elu, relu, tanh, silu)."""
    if name not in _ACTIVATIONS:
        raise ValueError(f"activation: must be one of {sorted(_ACTIVATIONS)}, got {name!r}")
    return _ACTIVATIONS[name]


class MLP(nn.Module):
    """Dense layers `layer_sizes` with `activation` between them.

    Input float32 [..., D_in] -> float32 [..., layer_sizes[-1]]. The last layer is linear
    unless `activate_final`.
    """

    layer_sizes: Sequence[int]
    activation: str = "elu"
    activate_final: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = activation_fn(self.activation)
        n = len(self.layer_sizes)
        for i, size in enumerate(self.layer_sizes):
            x = nn.Dense(size, name=f"hidden_{i}")(x)
            if i < n - 1 or self.activate_final:
                x = act(x)
        return x
