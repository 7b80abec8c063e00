"""PPO expert for the ManipGen grasp_handle skill (door or drawer handle, `asset.kind`).

Shared PPO schedule (`experiments.manipgen._common`), with per-world door/drawer
randomisation; `quick` samples fewer grasp candidates and keeps fewer grasps.
"""

from __future__ import annotations

from typing import Any

from experiments.manipgen._common import ppo_presets

ENV = "grasp_handle"


def presets() -> dict[str, dict[str, dict[str, Any]]]:
    """{preset: {"env": env overrides, "ppo": PPOConfig overrides}}."""
    return ppo_presets(
        full_env={"grasp_candidates": 2500, "num_grasps": 128},
        quick_env={"grasp_candidates": 64, "num_grasps": 32},
    )
