"""Network building blocks (Flax linen modules)."""

from genjax.nets.mlp import MLP, activation_fn

__all__ = ["MLP", "activation_fn"]
