"""PPO expert for the ManipGen open skill (door or drawer handle, `asset.kind`).

`full`: the thesis/released configuration (8192 envs, 32-step unrolls, 5 epochs, minibatch
16384, adaptive KL, 500 updates max; early stop after 100 without improvement in the thesis)
for one GPU, with per-world door/drawer randomisation. `quick`: a small but real run that
fits a 2-core CPU in minutes (same algorithm and env, fewer worlds/updates/grasp data).
"""

from __future__ import annotations

from typing import Any

from experiments.manipgen._common import ppo_presets

ENV = "open"


def presets() -> dict[str, dict[str, dict[str, Any]]]:
    """{preset: {"env": env overrides, "ppo": PPOConfig overrides}}."""
    return ppo_presets(
        full_env={
            "grasp_candidates": 2500,
            "num_grasps": 128,
            "start_candidates": 4096,
            "num_start_states": 2048,
        },
        quick_env={
            "grasp_candidates": 64,
            "num_grasps": 32,
            "start_candidates": 64,
            "num_start_states": 32,
        },
    )
