"""Shared RAPS-PPO settings: robosuite primitive subset, 5 primitives per episode, discount
1 - 1/H = 0.8 (thesis), PPO hyper-parameters of the thesis' PPO table (lr 3e-4, clip 0.2,
GAE 0.95, grad norm 0.5, 10 minibatches).

Exploration is split between the two parts of the hybrid action: the one-hot primitive
logits are the network's head (`benchmarks/raps_mjx.py` sets `head_size` to the number of
primitives) with initial log-std 0 and the thesis' entropy bonus 0.01, while the primitive
arguments start at log-std -1 with no entropy bonus. Measured (H200, 2048 worlds,
`benchmarks/results/2026-12-24_raps_head_lift_door_h200.json`): lift 99.9 % and door 100 %
in the final evaluation after 1.33M / 1.13M primitive steps. With one shared log-std and
entropy bonus, lift's choice of primitive stopped exploring before it found `lift`
(0 % in evaluation, `2026-12-24_raps_lift_2048_h100.json`)."""

from __future__ import annotations

from typing import Any

from envs_mjx.raps import SUITES

HORIZON = 5
#: Low-level steps (25 Hz) per primitive where the default 20 is too short: the impedance
#: controller needs ~25 steps for a 20 cm go-to (at 20 steps it stops 3 cm short, which
#: misses the door handle). Thesis table: go to pose 40-300 steps vs. grasp 150-200.
STEPS: dict[str, int] = {"goto_pose": 30}
RAPS: dict[str, Any] = {
    "primitives": SUITES["robosuite"],
    "horizon": HORIZON,
    "steps": tuple(STEPS.get(p, 20) for p in SUITES["robosuite"]),
    "default_steps": 20,
    "pos_scale": 0.25,
    "workspace_low": (0.25, -0.35, 0.005),
    "workspace_high": (0.8, 0.35, 0.5),
}


def ppo(num_envs: int, num_updates: int, updates_per_call: int, num_eval: int) -> dict[str, Any]:
    return {
        "num_envs": num_envs,
        "unroll_length": HORIZON,
        "episode_length": HORIZON,
        "gamma": 1.0 - 1.0 / HORIZON,
        "gae_lambda": 0.95,
        "num_epochs": 5,
        "minibatch_size": num_envs * HORIZON // 10,
        "learning_rate": 3e-4,
        "lr_schedule": "fixed",
        "clip_eps": 0.2,
        "entropy_coef": 0.0,
        "head_entropy_coef": 0.01,
        "network.init_log_std": -1.0,
        "network.head_init_log_std": 0.0,
        "max_grad_norm": 0.5,
        "num_updates": num_updates,
        "updates_per_call": updates_per_call,
        "num_eval_episodes": num_eval,
        "eval_every": 0,
        "checkpoint_every": 10**6,
    }


def presets() -> dict[str, dict[str, dict[str, Any]]]:
    return {
        "full": {"env": {}, "raps": dict(RAPS), "ppo": ppo(2048, 200, 10, 1024)},
        "small": {"env": {}, "raps": dict(RAPS), "ppo": ppo(64, 24, 4, 64)},
    }
