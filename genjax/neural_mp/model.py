"""The Neural MP policy: PointNet++ + joint MLPs -> 2-layer LSTM over a 2-step history ->
5-mode GMM over delta joint angles (thesis ch.5, app. table "Hyper-parameters for the model").

Observation per step: the segmented point cloud (robot at q: `num_robot_points`, obstacles:
`num_obstacle_points`, goal robot at g: `num_robot_points`, in that order, each point with
its one-hot label robot 0 / obstacle 1 / goal 2 as features), q and g (rad). The embedding
`[PointNet++(cloud), MLP(q), MLP(g)]` feeds an LSTM run over a window of `history` steps
from the zero state (robomimic `seq_length`, as trained); the GMM is over
`delta_q / delta_scale`. At rollout time `decode_step` reproduces that window exactly: the
state after the previous step's embedding (zero state at t = 0), then the current one.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.core.config import field
from genjax.nets.gmm import GMMHead, GMMParams, gmm_log_prob
from genjax.nets.lstm import StackedLSTM
from genjax.nets.mlp import MLP
from genjax.nets.pointnet2 import PointNet2Encoder

ROBOT, OBSTACLE, GOAL = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Network sizes (defaults: the thesis model, ~22M parameters)."""

    num_robot_points: int = field(
        2048, doc="points on the robot at q (and on the goal robot at g)", low=16
    )
    num_obstacle_points: int = field(4096, doc="obstacle points", low=16)
    sa1_centres: int = field(128, doc="SA1 farthest-point centres", low=1)
    sa1_radius: float = field(0.05, doc="SA1 ball radius (m)", low=1e-4)
    sa1_samples: int = field(64, doc="SA1 neighbours per centre", low=1)
    sa1_mlp: tuple[int, ...] = field((64, 64, 64), doc="SA1 shared MLP widths", low=1)
    sa2_centres: int = field(64, doc="SA2 farthest-point centres", low=1)
    sa2_radius: float = field(0.3, doc="SA2 ball radius (m)", low=1e-4)
    sa2_samples: int = field(64, doc="SA2 neighbours per centre", low=1)
    sa2_mlp: tuple[int, ...] = field((128, 128, 256), doc="SA2 shared MLP widths", low=1)
    global_mlp: tuple[int, ...] = field((512, 512), doc="global SA shared MLP widths", low=1)
    pcd_head: tuple[int, ...] = field(
        (2048, 1024, 1024),
        doc="point-cloud MLP after the global SA (GroupNorm+LeakyReLU between)",
        low=1,
    )
    group_norm_groups: int = field(16, doc="GroupNorm groups in the point-cloud MLP", low=1)
    joint_encoder: tuple[int, ...] = field(
        (64, 64), doc="MLP widths encoding q and g (each its own MLP)", low=1
    )
    lstm_features: int = field(1024, doc="LSTM hidden units", low=1)
    lstm_layers: int = field(2, doc="LSTM layers", low=1)
    history: int = field(2, doc="steps per LSTM window (training sequence length)", low=1)
    num_modes: int = field(5, doc="GMM modes", low=1)
    min_std: float = field(1e-4, doc="GMM std floor (scaled units)", low=0.0)
    dropout_rate: float = field(
        0.1,
        doc="dropout on the embedding and between LSTM layers (on while sampling TTO rollouts)",
        low=0.0,
        high=0.9,
    )
    pointnet_dtype: str = field(
        "float32",
        doc="PointNet++ shared-MLP compute dtype (bfloat16: faster on GPUs; params stay float32)",
        choices=("float32", "bfloat16"),
    )
    fps_impl: str = field(
        "auto",
        doc="farthest point sampling: 'jax' (vmapped loop), 'pallas' (one on-chip kernel per "
        "cloud, Triton on GPUs; same indices), 'pallas_load' (that kernel reading the last "
        "chosen point by index; same indices) or 'auto' (pallas_load with 8 Triton warps on a "
        "GPU, else jax)",
        choices=("jax", "pallas", "pallas_load", "auto"),
    )
    delta_scale: float = field(
        0.1, doc="the GMM models delta_q / delta_scale (rad); 0.1 = the data's max step", low=1e-4
    )

    @property
    def num_points(self) -> int:
        return 2 * self.num_robot_points + self.num_obstacle_points


def small_config(**kw) -> PolicyConfig:
    """A tiny policy for CPU tests and smoke runs (same structure, small widths)."""
    base = dict(
        num_robot_points=128,
        num_obstacle_points=256,
        sa1_centres=32,
        sa1_samples=16,
        sa1_mlp=(16, 16),
        sa2_centres=16,
        sa2_samples=16,
        sa2_mlp=(32, 32),
        global_mlp=(64,),
        pcd_head=(64, 64),
        group_norm_groups=8,
        joint_encoder=(32,),
        lstm_features=64,
        lstm_layers=2,
    )
    base.update(kw)
    return PolicyConfig(**base)


def segment_features(cfg: PolicyConfig) -> np.ndarray:
    """One-hot labels float32 [num_points, 3] in cloud order: robot, obstacles, goal."""
    labels = np.concatenate(
        [
            np.full(cfg.num_robot_points, ROBOT),
            np.full(cfg.num_obstacle_points, OBSTACLE),
            np.full(cfg.num_robot_points, GOAL),
        ]
    )
    return np.eye(3, dtype=np.float32)[labels]


def assemble_cloud(robot: jax.Array, obstacles: jax.Array, goal: jax.Array) -> jax.Array:
    """xyz [..., num_points, 3] from robot [..., R, 3], obstacles [..., O, 3], goal [..., R, 3]
    (leading dims broadcast)."""
    lead = jnp.broadcast_shapes(robot.shape[:-2], obstacles.shape[:-2], goal.shape[:-2])
    parts = [jnp.broadcast_to(a, lead + a.shape[-2:]) for a in (robot, obstacles, goal)]
    return jnp.concatenate(parts, axis=-2)


class NeuralMP(nn.Module):
    """The policy network. `__call__` is the training path; `encode` + `decode_step` the
    rollout path (same parameters)."""

    cfg: PolicyConfig

    def setup(self):
        c = self.cfg
        self.pointnet = PointNet2Encoder(
            sa1=(c.sa1_centres, c.sa1_radius, c.sa1_samples),
            sa1_mlp=c.sa1_mlp,
            sa2=(c.sa2_centres, c.sa2_radius, c.sa2_samples),
            sa2_mlp=c.sa2_mlp,
            global_mlp=c.global_mlp,
            head=c.pcd_head,
            groups=c.group_norm_groups,
            dtype=jnp.dtype(c.pointnet_dtype),
            fps_impl=c.fps_impl,
        )
        self.q_encoder = MLP(c.joint_encoder, activation="relu")
        self.g_encoder = MLP(c.joint_encoder, activation="relu")
        self.lstm = StackedLSTM(c.lstm_features, c.lstm_layers, c.dropout_rate)
        self.drop = nn.Dropout(c.dropout_rate)
        self.gmm = GMMHead(c.num_modes, 7, c.min_std)

    def encode(
        self, xyz: jax.Array, q: jax.Array, g: jax.Array, deterministic: bool = True
    ) -> jax.Array:
        """Step embedding [..., E] from cloud xyz [..., num_points, 3] (cloud order), q and
        g [..., 7] (rad)."""
        feats = jnp.broadcast_to(jnp.asarray(segment_features(self.cfg)), xyz.shape[:-1] + (3,))
        e = jnp.concatenate([self.pointnet(xyz, feats), self.q_encoder(q), self.g_encoder(g)], -1)
        return self.drop(e, deterministic=deterministic)

    def decode_window(self, emb: jax.Array, deterministic: bool = True) -> GMMParams:
        """GMM per step [B, T] of an embedding window [B, T, E] run from the zero state."""
        return self.gmm(self.lstm.window(emb, deterministic))

    def decode_step(
        self, prev_emb: jax.Array, emb: jax.Array, first: jax.Array, deterministic: bool = True
    ) -> GMMParams:
        """GMM [B] for the window (prev_emb, emb) [B, E], or (emb,) alone where `first` [B].
        Equals the last step of `decode_window` for history 2."""
        zero = self.lstm.zero_carry(emb.shape[:1])
        after_prev, _ = self.lstm.step(zero, prev_emb, deterministic)
        keep = jnp.logical_not(first)[:, None]
        carry = jax.tree.map(lambda z, a: jnp.where(keep, a, z), zero, after_prev)
        _, y = self.lstm.step(carry, emb, deterministic)
        return self.gmm(y)

    def __call__(
        self, xyz: jax.Array, q: jax.Array, g: jax.Array, deterministic: bool = True
    ) -> GMMParams:
        """Training path: xyz [B, T, num_points, 3], q [B, T, 7], g [B, 7] -> GMM [B, T]."""
        g_t = jnp.broadcast_to(g[:, None], q.shape)
        return self.decode_window(self.encode(xyz, q, g_t, deterministic), deterministic)


def init_params(cfg: PolicyConfig, key: jax.Array) -> dict:
    """Freshly initialised variables {"params": ...} (GroupNorm has no batch statistics)."""
    model = NeuralMP(cfg)
    t = cfg.history
    xyz = jnp.zeros((1, t, cfg.num_points, 3), jnp.float32)
    q = jnp.zeros((1, t, 7), jnp.float32)
    return model.init({"params": key}, xyz, q, q[:, 0])


def nll_loss(
    params: dict,
    cfg: PolicyConfig,
    xyz: jax.Array,
    q: jax.Array,
    g: jax.Array,
    dq: jax.Array,
    key: jax.Array | None = None,
    mask: jax.Array | None = None,
) -> jax.Array:
    """Mean negative log-likelihood of expert steps dq [B, T, 7] (rad, scaled by
    `delta_scale` inside). Dropout is on when `key` is given. mask [B, T] weights steps."""
    model = NeuralMP(cfg)
    det = key is None
    rngs = None if det else {"dropout": key}
    gmm = model.apply(params, xyz, q, g, deterministic=det, rngs=rngs)
    lp = gmm_log_prob(gmm, dq / cfg.delta_scale)
    if mask is None:
        return -jnp.mean(lp)
    return -jnp.sum(lp * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def count_params(params) -> int:
    return int(sum(np.prod(x.shape) for x in jax.tree.leaves(params)))


__all__ = [
    "GOAL",
    "OBSTACLE",
    "ROBOT",
    "NeuralMP",
    "PolicyConfig",
    "assemble_cloud",
    "count_params",
    "init_params",
    "nll_loss",
    "segment_features",
    "small_config",
]
