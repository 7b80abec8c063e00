"""Multitask DAgger distillation of ManipGen PPO experts into the wrist-depth student.

`full`: thesis app. table (128 worlds per object group, buffer of the last K x B = 100 x 32
trajectories, 120-step episodes, one epoch per collection, batch 2048, Adam 1e-4, ResNet-18 +
spatial softmax + 2 x 4096 MLP, 84x84 depth cropped to 76) for one GPU. `quick`: the same
algorithm and image pipeline with a narrow, shallow student, few worlds, short episodes and a
capped number of updates so it runs on a 2-core CPU in minutes.
"""

from __future__ import annotations

from typing import Any


def presets() -> dict[str, dict[str, Any]]:
    """{preset: DaggerConfig overrides (dotted names reach network/augment/camera)}."""
    return {
        "full": {
            "envs_per_group": 128,
            "trajectories_per_object": 32,
            "buffer_k": 100,
            "iterations": 100,
            "batch_size": 2048,
            "learning_rate": 1e-4,
            "eval_every": 10,
            "checkpoint_every": 10,
            "network.dtype": "bfloat16",
        },
        "quick": {
            "envs_per_group": 8,
            "trajectories_per_object": 8,
            "buffer_k": 4,
            "episode_length": 20,
            "iterations": 6,
            "batch_size": 64,
            "max_sgd_steps": 4,
            "learning_rate": 3e-4,
            "eval_every": 3,
            "checkpoint_every": 3,
            "eval_envs": 8,
            "network.widths": (16, 32),
            "network.blocks": (1, 1),
            "network.stem_width": 16,
            "network.keypoints": 16,
            "network.mlp_hidden": (128, 128),
        },
    }
