"""Network building blocks (Flax linen modules)."""

from genjax.nets.gmm import GMMHead, GMMParams, gmm_log_prob, gmm_mode_mean, gmm_sample
from genjax.nets.lstm import StackedLSTM
from genjax.nets.mlp import MLP, activation_fn
from genjax.nets.pointnet2 import (
    PointNet2Encoder,
    SetAbstraction,
    ball_query,
    farthest_point_sampling,
    farthest_point_sampling_batched,
)
from genjax.nets.resnet import ResNetConfig, ResNetEncoder, VisuomotorPolicy, spatial_softmax

__all__ = [
    "GMMHead",
    "GMMParams",
    "MLP",
    "PointNet2Encoder",
    "ResNetConfig",
    "ResNetEncoder",
    "SetAbstraction",
    "StackedLSTM",
    "VisuomotorPolicy",
    "activation_fn",
    "ball_query",
    "farthest_point_sampling",
    "farthest_point_sampling_batched",
    "gmm_log_prob",
    "gmm_mode_mean",
    "gmm_sample",
    "spatial_softmax",
]
