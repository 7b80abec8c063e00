"""Neural MP (thesis ch.5): the PointNet++ + LSTM + GMM motion-planning policy, its
training on the data engine's shards, batched rollouts with test-time optimisation, and the
motion-planning evaluator (`genjax train-mp`, `genjax mp-eval`)."""

from genjax.neural_mp.model import NeuralMP, PolicyConfig, init_params, nll_loss, small_config
from genjax.neural_mp.rollout import (
    NeuralMPPlanner,
    PlanOutput,
    Rollouts,
    TTOConfig,
    rollouts,
    select_best,
)
from genjax.neural_mp.spheres import RobotSDF, SpherePointSampler
from genjax.neural_mp.train import ShardSource, TrainConfig, train

__all__ = [
    "NeuralMP",
    "NeuralMPPlanner",
    "PlanOutput",
    "PolicyConfig",
    "RobotSDF",
    "Rollouts",
    "ShardSource",
    "SpherePointSampler",
    "TTOConfig",
    "TrainConfig",
    "init_params",
    "nll_loss",
    "rollouts",
    "select_best",
    "small_config",
    "train",
]
