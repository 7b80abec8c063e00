"""Env contract (`State`, `Env`, `Wrapper`) and the standard wrappers."""

from envs_mjx.core.env import Env, State, Wrapper, tree_where
from envs_mjx.core.wrappers import (
    AutoResetWrapper,
    EpisodeWrapper,
    VmapWrapper,
    wrap_for_training,
)

__all__ = [
    "AutoResetWrapper",
    "Env",
    "EpisodeWrapper",
    "State",
    "VmapWrapper",
    "Wrapper",
    "tree_where",
    "wrap_for_training",
]
