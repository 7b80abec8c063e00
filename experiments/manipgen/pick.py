"""PPO expert for the ManipGen pick skill.

`full`: the thesis/released configuration (8192 envs, 32-step unrolls, 5 epochs, minibatch
16384, adaptive KL, 500 updates max) for one GPU. `quick`: a small but real run that fits a
2-core CPU in minutes (same algorithm and env, fewer worlds/updates, no clutter or
obstacles so the compile and step stay cheap).
"""

from __future__ import annotations

from typing import Any

from experiments.manipgen._common import ppo_presets

ENV = "pick"


def presets() -> dict[str, dict[str, dict[str, Any]]]:
    """{preset: {"env": env overrides, "ppo": PPOConfig overrides}}."""
    return ppo_presets(full_env={}, quick_env={"num_clutter": 0, "num_obstacles": 0})
