"""Multitask DAgger distillation of ManipGen PPO experts into the wrist-depth student.

`full`: thesis app. table (128 worlds per object group, buffer of the last K x B = 100 x 32
trajectories, 120-step episodes, one epoch per collection, batch 2048, Adam 1e-4, ResNet-18 +
spatial softmax + 2 x 4096 MLP, 84x84 depth cropped to 76) for one GPU. `quick`: the same
algorithm and image pipeline with a narrow, shallow student, few worlds, short episodes and a
capped number of updates so it runs on a 2-core CPU in minutes.
"""

from __future__ import annotations

from typing import Any


def env_defaults() -> dict[str, dict[str, Any]]:
    """{skill: env config overrides of distillation}, applied over each teacher's own config
    and under the user's `--env.FIELD` flags. place: the target straight below the held
    object's start (ManipGen's DAgger setting, `target_xy_noise` 0; its PPO teachers learn
    from an offset target they observe). A wrist-camera student cannot see a target elsewhere:
    with the picking pose as the target (up to 0.1 m off in x and y) a place student stayed at
    10-14 % (benchmarks/results/2026-12-25_dagger_pick_place_multi_h100.json), about the 12.6 %
    share of starts that begin within the 4 cm success radius."""
    return {"place": {"target_xy_noise": 0.0}}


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
