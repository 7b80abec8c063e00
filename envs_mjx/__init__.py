"""envs_mjx: functional MuJoCo MJX environments for robot manipulation (simulation side).

`make(name, **overrides)` builds a registered task; tasks are unbatched pure functions over
a frozen `State` and are batched by the wrappers in `envs_mjx.core`.
"""

from envs_mjx.core import (
    AutoResetWrapper,
    Env,
    EpisodeWrapper,
    State,
    VmapWrapper,
    Wrapper,
    wrap_for_training,
)
from envs_mjx.core.config import ConfigError
from envs_mjx.registry import default_config, make, register, registered

__all__ = [
    "AutoResetWrapper",
    "ConfigError",
    "Env",
    "EpisodeWrapper",
    "State",
    "VmapWrapper",
    "Wrapper",
    "default_config",
    "make",
    "register",
    "registered",
    "wrap_for_training",
]
