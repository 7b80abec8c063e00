"""PPO (rl_games flavour) for batched `envs_mjx` envs: `train`, `evaluate`, `PPOConfig`."""

from genjax.rl.ppo.acting import evaluate
from genjax.rl.ppo.networks import NetworkConfig, PPONetworks, make_ppo_networks
from genjax.rl.ppo.train import PPOConfig, TrainResult, TrainState, train

__all__ = [
    "NetworkConfig",
    "PPOConfig",
    "PPONetworks",
    "TrainResult",
    "TrainState",
    "evaluate",
    "make_ppo_networks",
    "train",
]
