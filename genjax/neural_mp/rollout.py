"""Closed-loop Neural MP rollouts and test-time optimisation (TTO), one jitted batch.

A rollout repeats, for at most `max_steps` steps: sample robot points at q (fresh points
every step), build the cloud [robot, obstacles (fixed, from the initial scene), goal
robot], run the policy window (previous and current step), draw delta_q from the GMM
(`stochastic`, dropout on as in the thesis) or, dropout off, take the mean of a mode drawn
from the mixture weights (robomimic's low-noise evaluation) or of the top mode, and set
q <- clip(q + delta_q, joint limits). A rollout stops (q frozen) once ||q - g||_2 < 0.1
rad. All N rollouts run together (`lax.scan` over steps, batch N inside), each step also
counting obstacle points with robot SDF < epsilon (`spheres.RobotSDF`, plus the in-hand
cuboid). TTO keeps the rollouts that reached the goal and picks the one with the fewest
such points summed along its path (first on ties); when none reached the goal, the one
ending nearest to it. The base policy is the same code with N = 1, not stochastic.
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.core.config import field, validate
from genjax.nets.gmm import gmm_mode_mean, gmm_sample, gmm_sampled_mode_mean
from genjax.neural_mp.model import NeuralMP, PolicyConfig, assemble_cloud
from genjax.neural_mp.points import robot_points
from genjax.neural_mp.spheres import RobotSDF


@dataclasses.dataclass(frozen=True)
class TTOConfig:
    """Rollout and test-time-optimisation settings (thesis ch.5)."""

    num_rollouts: int = field(100, doc="sampled rollouts per problem (1 = base policy)", low=1)
    max_steps: int = field(100, doc="policy steps per rollout", low=1)
    goal_tolerance: float = field(
        0.1, doc="a rollout reached the goal when ||q - g||_2 < this (rad)", low=0.0
    )
    sdf_epsilon: float = field(
        0.01, doc="obstacle points with robot SDF below this count as collisions (m)", low=0.0
    )
    stochastic: bool = field(
        True, doc="sample the GMM with dropout on (TTO); false: see `deterministic_mode`"
    )
    deterministic_mode: str = field(
        "sample",
        doc="when not stochastic (dropout off): 'sample' takes the mean of a mode drawn from "
        "the mixture weights (robomimic's low-noise evaluation, as Neural MP's base policy), "
        "'top' the most likely mode's mean",
        choices=("sample", "top"),
    )
    clip_to_limits: bool = field(True, doc="clip every waypoint to the joint limits")
    snap_to_goal: bool = field(True, doc="append the goal itself to a path that reached the goal")


class Rollouts(NamedTuple):
    """N rollouts: qs [N, T+1, 7] (start first; frozen after stopping), steps [N] taken,
    reached [N], score [N] colliding points summed over the path, final_dist [N] (rad),
    best [] the TTO choice."""

    qs: jax.Array
    steps: jax.Array
    reached: jax.Array
    score: jax.Array
    final_dist: jax.Array
    best: jax.Array


def select_best(reached: jax.Array, score: jax.Array, final_dist: jax.Array) -> jax.Array:
    """TTO choice: fewest colliding points among rollouts that reached the goal (first on
    ties), else the rollout ending nearest the goal."""
    masked = jnp.where(reached, score, jnp.iinfo(jnp.int32).max)
    return jnp.where(jnp.any(reached), jnp.argmin(masked), jnp.argmin(final_dist))


def rollouts(
    params,
    start: jax.Array,
    goal: jax.Array,
    obstacles: jax.Array,
    in_hand: jax.Array,
    has_in_hand: jax.Array,
    box: tuple,
    key: jax.Array,
    *,
    model_cfg: PolicyConfig,
    cfg: TTOConfig,
    sampler,
    sdf: RobotSDF,
    lower: np.ndarray,
    upper: np.ndarray,
) -> Rollouts:
    """N = cfg.num_rollouts closed-loop rollouts from `start` to `goal` [7] (rad).

    obstacles [O, 3] obstacle points; in_hand [M, 3] in-hand points (hand frame) used where
    `has_in_hand`; box = (pos [3], quat [4], half [3], active) the in-hand cuboid.
    """
    model = NeuralMP(model_cfg)
    n = cfg.num_rollouts
    det = not cfg.stochastic
    k_goal, k_roll = jax.random.split(key)
    goal_pts = robot_points(sampler, goal, k_goal, in_hand, has_in_hand)
    sample_pts = jax.vmap(robot_points, in_axes=(None, 0, 0, None, None))
    count = jax.vmap(lambda q: sdf.count_inside(q, obstacles, cfg.sdf_epsilon, box))
    g = jnp.broadcast_to(goal, (n, 7))
    lo, hi = jnp.asarray(lower, jnp.float32), jnp.asarray(upper, jnp.float32)

    def step(carry, t):
        q, prev_emb, done, score, steps, k = carry
        k, k_pts, k_drop, k_act = jax.random.split(k, 4)
        pts = sample_pts(sampler, q, jax.random.split(k_pts, n), in_hand, has_in_hand)
        xyz = assemble_cloud(pts, obstacles[None], goal_pts[None])
        rngs = None if det else {"dropout": k_drop}
        emb = model.apply(params, xyz, q, g, det, method=NeuralMP.encode, rngs=rngs)
        first = jnp.full((n,), t == 0)
        gmm = model.apply(params, prev_emb, emb, first, det, method=NeuralMP.decode_step, rngs=rngs)
        if not det:
            dq = gmm_sample(gmm, k_act)
        elif cfg.deterministic_mode == "sample":
            dq = gmm_sampled_mode_mean(gmm, k_act)
        else:
            dq = gmm_mode_mean(gmm)
        q_new = q + dq * model_cfg.delta_scale
        if cfg.clip_to_limits:
            q_new = jnp.clip(q_new, lo, hi)
        q_next = jnp.where(done[:, None], q, q_new)
        score = score + jnp.where(done, 0, count(q_next))
        steps = jnp.where(done, steps, t + 1)
        done = done | (jnp.linalg.norm(q_next - g, axis=-1) < cfg.goal_tolerance)
        return (q_next, emb, done, score, steps, k), q_next

    q0 = jnp.broadcast_to(start, (n, 7)).astype(jnp.float32)
    emb_dim = model_cfg.pcd_head[-1] + 2 * model_cfg.joint_encoder[-1]
    carry = (
        q0,
        jnp.zeros((n, emb_dim), jnp.float32),
        jnp.zeros((n,), bool),
        jnp.zeros((n,), jnp.int32),
        jnp.zeros((n,), jnp.int32),
        k_roll,
    )
    (q, _, done, score, steps, _), path = jax.lax.scan(step, carry, jnp.arange(cfg.max_steps))
    qs = jnp.concatenate([q0[:, None], jnp.swapaxes(path, 0, 1)], axis=1)
    final_dist = jnp.linalg.norm(q - g, axis=-1)
    return Rollouts(qs, steps, done, score, final_dist, select_best(done, score, final_dist))


@dataclasses.dataclass
class PlanOutput:
    """A chosen path [T, 7] (rad, start first) and its statistics."""

    path: np.ndarray
    reached: bool
    score: int
    num_reached: int
    planning_time: float


class NeuralMPPlanner:
    """Host wrapper: `plan(start, goal, obstacle_points, ...)` -> `PlanOutput`, compiled once
    per (cloud size, config)."""

    def __init__(
        self,
        params,
        model_cfg: PolicyConfig,
        cfg: TTOConfig | None = None,
        sampler=None,
        sdf: RobotSDF | None = None,
        robot_points_kind: str = "mesh",
    ):
        from genjax.neural_mp.points import IN_HAND_POINTS, make_robot_sampler

        self.cfg = validate(cfg or TTOConfig())
        self.model_cfg = model_cfg
        self.params = params
        self.sdf = sdf or RobotSDF()
        self.sampler = sampler or make_robot_sampler(robot_points_kind, model_cfg.num_robot_points)
        self.in_hand_points = IN_HAND_POINTS
        kin = self.sdf.kin
        self.lower, self.upper = (
            np.asarray(kin.lower, np.float32),
            np.asarray(kin.upper, np.float32),
        )
        fn = lambda p, *a: rollouts(
            p,
            *a,
            model_cfg=model_cfg,
            cfg=self.cfg,
            sampler=self.sampler,
            sdf=self.sdf,
            lower=self.lower,
            upper=self.upper,
        )
        self._fn = jax.jit(fn)

    def run(
        self, start, goal, obstacle_points, in_hand_points=None, in_hand_box=None, seed: int = 0
    ) -> Rollouts:
        """All rollouts (device arrays, blocked on)."""
        m = self.in_hand_points
        ih = (
            np.zeros((m, 3), np.float32)
            if in_hand_points is None
            else np.asarray(in_hand_points, np.float32)
        )
        if in_hand_box is None:
            box = (
                np.zeros(3, np.float32),
                np.array([1, 0, 0, 0], np.float32),
                np.full(3, 1e-3, np.float32),
                False,
            )
        else:
            box = tuple(np.asarray(a, np.float32) for a in in_hand_box) + (True,)
        out = self._fn(
            self.params,
            jnp.asarray(start, jnp.float32),
            jnp.asarray(goal, jnp.float32),
            jnp.asarray(obstacle_points, jnp.float32),
            jnp.asarray(ih),
            jnp.asarray(in_hand_points is not None),
            box,
            jax.random.PRNGKey(seed),
        )
        return jax.block_until_ready(out)

    def plan(
        self, start, goal, obstacle_points, in_hand_points=None, in_hand_box=None, seed: int = 0
    ) -> PlanOutput:
        t0 = time.perf_counter()
        r = self.run(start, goal, obstacle_points, in_hand_points, in_hand_box, seed)
        b = int(r.best)
        path = np.asarray(r.qs[b, : int(r.steps[b]) + 1], np.float64)
        reached = bool(r.reached[b])
        if reached and self.cfg.snap_to_goal:
            path = np.concatenate([path, np.asarray(goal, np.float64)[None]])
        return PlanOutput(
            path, reached, int(r.score[b]), int(np.sum(r.reached)), time.perf_counter() - t0
        )


__all__ = ["NeuralMPPlanner", "PlanOutput", "Rollouts", "TTOConfig", "rollouts", "select_best"]
