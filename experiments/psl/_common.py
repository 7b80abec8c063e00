"""Shared PSL-PPO presets: PPO (5 epochs, 4 minibatches, clip 0.2, value coefficient 4, grad
norm 1) over 2-stage episodes of at most 2 x 25 steps (thesis H_l = 25), one update per
25-step unroll (half an episode). Fixed learning rate 3e-4 (the RAPS presets' value): with
the rl_games adaptive-KL rule the first update's KL (0.56 measured on the quick preset)
drove the rate to its 1e-6 floor and learning stalled.

`full`: 4096 worlds for one GPU (thousands of worlds, as the issue asks), 300 updates, run
under `--ppo.max_seconds` by `benchmarks/psl_gpu.sh`. `quick`: 32 worlds, 12 updates, a small
but real run for a 2-core CPU.
"""

from __future__ import annotations

from typing import Any

from envs_mjx.core.stages import STAGE_TIMEOUT

UNROLL = STAGE_TIMEOUT


def ppo(num_envs: int, num_updates: int, updates_per_call: int, num_eval: int) -> dict[str, Any]:
    return {
        "num_envs": num_envs,
        "unroll_length": UNROLL,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "num_epochs": 5,
        "learning_rate": 3e-4,
        "lr_schedule": "fixed",
        "minibatch_size": max(num_envs * UNROLL // 4, 1),
        "num_updates": num_updates,
        "updates_per_call": updates_per_call,
        "num_eval_episodes": num_eval,
        "eval_every": 0,
        "checkpoint_every": max(num_updates // 4, 1),
    }


def presets(env: dict[str, Any] | None = None) -> dict[str, dict[str, dict[str, Any]]]:
    """{preset: {"env": env overrides, "ppo": PPOConfig overrides}}, fresh dicts per call."""
    env = dict(env or {})
    return {
        "full": {"env": dict(env), "ppo": ppo(4096, 300, 10, 1024)},
        "quick": {"env": dict(env), "ppo": ppo(32, 12, 4, 32)},
    }
