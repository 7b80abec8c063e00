"""PPO expert for the ManipGen place skill.

`full`: the thesis/released configuration (8192 envs, 32-step unrolls, 5 epochs, minibatch
16384, adaptive KL, 500 updates max; 1,024 grasped start states) for one GPU. `quick`: a
small but real run that fits a 2-core CPU in minutes (same algorithm and env, fewer worlds,
updates and start states, no clutter or obstacles so the compile and step stay cheap, no
simulated grasp check of the pre-grasps: the start states' own hold test filters them).
"""

from __future__ import annotations

from typing import Any

ENV = "place"


def presets() -> dict[str, dict[str, dict[str, Any]]]:
    """{preset: {"env": env overrides, "ppo": PPOConfig overrides}}."""
    return {
        "full": {
            "env": {"num_start_states": 1024},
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
            "env": {
                "num_clutter": 0,
                "num_obstacles": 0,
                "num_start_states": 64,
                "grasp_check": False,
                "grasp_candidates": 64,
            },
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
