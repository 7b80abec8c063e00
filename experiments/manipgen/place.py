"""PPO expert for the ManipGen place skill (shared PPO schedule: `experiments.manipgen._common`).

`full` adds 1,024 grasped start states. `quick` uses fewer start states, no clutter or
obstacles so the compile and step stay cheap, and no simulated grasp check of the
pre-grasps: the start states' own hold test filters them.
"""

from __future__ import annotations

from typing import Any

from experiments.manipgen._common import ppo_presets

ENV = "place"


def presets() -> dict[str, dict[str, dict[str, Any]]]:
    """{preset: {"env": env overrides, "ppo": PPOConfig overrides}}."""
    return ppo_presets(
        full_env={"num_start_states": 1024},
        quick_env={
            "num_clutter": 0,
            "num_obstacles": 0,
            "num_start_states": 64,
            "grasp_check": False,
            "grasp_candidates": 64,
        },
        patience=200,
    )
