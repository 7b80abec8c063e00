"""PPO expert for the ManipGen grasp_handle skill (door or drawer handle, `asset.kind`).

`full`: the thesis/released configuration (8192 envs, 32-step unrolls, 5 epochs, minibatch
16384, adaptive KL, 500 updates max; early stop after 100 without improvement in the thesis)
for one GPU, with per-world door/drawer randomisation. `quick`: a small but real run that
fits a 2-core CPU in minutes (same algorithm and env, fewer worlds/updates/grasp data).
"""

from __future__ import annotations

from typing import Any

ENV = "grasp_handle"


def presets() -> dict[str, dict[str, dict[str, Any]]]:
    """{preset: {"env": env overrides, "ppo": PPOConfig overrides}}."""
    return {
        "full": {
            "env": {"grasp_candidates": 2500, "num_grasps": 128},
            "ppo": {
                "num_envs": 8192,
                "unroll_length": 32,
                "num_epochs": 5,
                "minibatch_size": 16384,
                "num_updates": 500,
                "updates_per_call": 5,
                "checkpoint_every": 25,
                "num_eval_episodes": 1024,
                "eval_every": 50,
            },
        },
        "quick": {
            "env": {"grasp_candidates": 64, "num_grasps": 32},
            "ppo": {
                "num_envs": 64,
                "unroll_length": 32,
                "num_epochs": 5,
                "minibatch_size": 1024,
                "num_updates": 40,
                "updates_per_call": 4,
                "checkpoint_every": 8,
                "num_eval_episodes": 32,
                "eval_every": 0,
            },
        },
    }
