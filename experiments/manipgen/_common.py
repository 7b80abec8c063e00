"""PPO-expert presets shared by the ManipGen local skills; a skill file states only its env.

`full`: the thesis/released configuration (8192 envs, 32-step unrolls, 5 epochs, minibatch
16384, adaptive KL, 500 updates max, early stop once `patience` updates pass without a better
held-out evaluation: 200 for pick/place, 100 for the others, as in the thesis) for one GPU.
`quick`: a small but real run that fits a 2-core CPU in minutes (same algorithm and env, 64
worlds, 40 updates).
"""

from __future__ import annotations

from typing import Any

FULL_PPO: dict[str, Any] = {
    "num_envs": 8192,
    "unroll_length": 32,
    "num_epochs": 5,
    "minibatch_size": 16384,
    "num_updates": 500,
    "updates_per_call": 5,
    "checkpoint_every": 25,
    "num_eval_episodes": 1024,
    "eval_every": 50,
}
QUICK_PPO: dict[str, Any] = {
    "num_envs": 64,
    "unroll_length": 32,
    "num_epochs": 5,
    "minibatch_size": 1024,
    "num_updates": 40,
    "updates_per_call": 4,
    "checkpoint_every": 8,
    "num_eval_episodes": 32,
    "eval_every": 0,
}


def ppo_presets(
    full_env: dict[str, Any], quick_env: dict[str, Any], patience: int = 100
) -> dict[str, dict[str, dict[str, Any]]]:
    """{preset: {"env": env overrides, "ppo": PPOConfig overrides}}, fresh dicts per call;
    `patience` = the full preset's `early_stop_patience` (updates)."""
    return {
        "full": {"env": dict(full_env), "ppo": {**FULL_PPO, "early_stop_patience": patience}},
        "quick": {"env": dict(quick_env), "ppo": dict(QUICK_PPO)},
    }
