"""PPO expert for the ManipGen pick skill.

`full`: the thesis/released configuration (8192 envs, 32-step unrolls, 5 epochs, minibatch
16384, adaptive KL, 500 updates max) for one GPU. `quick`: a small but real run that fits a
2-core CPU in minutes (same algorithm and env, fewer worlds/updates, no clutter or
obstacles so the compile and step stay cheap).

`full` steps the physics on MuJoCo Warp (`impl="warp"`): on one H200 it reached 92.7%
held-out success 149 s after training began (26M env steps, 8192 worlds) and ran PPO at
~693K env-steps/s, against 64% at 26M steps on `impl="jax"` at 4096 worlds, whose compile
alone took 132 s (`benchmarks/results/2026-12-13_ppo_pick_warp_h200.json`). `--impl jax`
selects MJX's JAX pipeline instead.
"""

from __future__ import annotations

from typing import Any

from experiments.manipgen._common import ppo_presets

ENV = "pick"


def presets() -> dict[str, dict[str, dict[str, Any]]]:
    """{preset: {"env": env overrides, "ppo": PPOConfig overrides}}."""
    return ppo_presets(
        full_env={"impl": "warp"}, quick_env={"num_clutter": 0, "num_obstacles": 0}, patience=200
    )
