"""Multitask DAgger: distil PPO experts into one visuomotor student (ManipGen, thesis app.).

The student (`genjax.nets.VisuomotorPolicy`) acts in every world; the expert of that world's
object group labels each visited state from the privileged observation `state.obs` (pure
DAgger: the expert never drives). One *iteration* = collect one episode in every world of every
group (fresh resets, horizon T) into the device FIFO `TrajectoryBuffer` (the last K x B
trajectories), then one epoch of MSE regression over the buffer with on-device augmentation
(`genjax.augment`). Collection, insertion and the epoch are one jitted program per iteration;
the host loop only logs, evaluates and checkpoints.

Groups: each `TeacherGroup` is (unbatched env wrapped by `envs_mjx.sensors.StudentObsWrapper`
or any env exposing `info['student']` = {depth, depth0, seg0, proprio}, its expert). Groups may
differ in topology (other objects, other skills with the same action space); each gets its own
batched env, all share the student and the buffer. `load_teacher` reads a `genjax train` run
directory or a `genjax export` directory.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from envs_mjx.core.config import ConfigError, field, validate
from envs_mjx.core.env import Env
from envs_mjx.core.wrappers import EpisodeWrapper, VmapWrapper
from envs_mjx.sensors.camera import CameraConfig
from envs_mjx.sensors.student import student_image
from genjax.atomic import read_verified, write_bytes, write_hashed
from genjax.augment import AugmentConfig, augment_batch, center_crop
from genjax.imitation import buffer as rb
from genjax.nets.resnet import ResNetConfig, VisuomotorPolicy

TeacherFn = Callable[[jax.Array], jax.Array]


@dataclasses.dataclass(frozen=True)
class DaggerConfig:
    """Multitask DAgger hyper-parameters (defaults: thesis app. table / ManipGen code)."""

    envs_per_group: int = field(
        128, doc="parallel worlds per object group (one compiled batch each)", low=1
    )
    trajectories_per_object: int = field(
        32,
        doc="B: the buffer's unit in trajectories (buffer = K x B). Each iteration collects "
        "envs_per_group trajectories per object group, so K counts kept collections only when "
        "B = envs_per_group x groups (benchmarks/dagger_k_ablation.sh)",
        low=1,
    )
    buffer_k: int = field(100, doc="K: the buffer holds the last K x B trajectories (FIFO)", low=1)
    episode_length: int = field(
        0, doc="steps per trajectory (0 = the skill's own horizon, 120)", low=0
    )
    iterations: int = field(100, doc="collect + epoch iterations", low=1)
    epochs_per_iteration: int = field(1, doc="passes over the buffer after each collection", low=1)
    max_sgd_steps: int = field(
        0, doc="cap on minibatch updates per iteration (0 = full epochs)", low=0
    )
    batch_size: int = field(2048, doc="minibatch size (transitions)", low=1)
    learning_rate: float = field(1e-4, doc="Adam learning rate", low=0.0)
    max_grad_norm: float = field(1.0, doc="global gradient-norm clip (0 = off)", low=0.0)
    storage_dtype: str = field(
        "float16", doc="dtype of stored depth images", choices=("float16", "bfloat16", "float32")
    )
    eval_every: int = field(
        10, doc="evaluate student vs teacher every N iterations (0 = only at the end)", low=0
    )
    eval_envs: int = field(0, doc="worlds per group in evaluation (0 = envs_per_group)", low=0)
    checkpoint_every: int = field(
        10, doc="checkpoint every N iterations (0 = only at the end)", low=0
    )
    checkpoint_buffer: bool = field(
        False, doc="also checkpoint the replay buffer (GBs at full size)"
    )
    resume_refill: int = field(
        -1,
        doc="on resume from a checkpoint without its buffer: collections (the student acts, "
        "the teachers label, no training) that refill the buffer before training goes on "
        "(-1 = as many as the buffer held when the checkpoint was written, 0 = none). "
        "Training on one fresh collection instead lost "
        "18 points of pick success in one iteration (benchmarks/results/"
        "2026-12-25_dagger_pick_place_multi_h100.json)",
        low=-1,
    )
    max_seconds: float = field(
        0.0,
        doc="wall-clock budget: stop after the iteration that reaches this many seconds since "
        "train() began (compile included), or that the next one, at the last one's duration, "
        "would take past it; then evaluate and checkpoint (0 = no budget)",
        low=0.0,
    )
    seed: int = field(0, doc="PRNG seed", low=0)
    network: ResNetConfig = field(default_factory=ResNetConfig, doc="student network")
    augment: AugmentConfig = field(default_factory=AugmentConfig, doc="on-device augmentation")
    camera: CameraConfig = field(default_factory=CameraConfig, doc="wrist camera")

    def capacity(self) -> int:
        """Buffer capacity in trajectories (K x B)."""
        return self.buffer_k * self.trajectories_per_object


@dataclasses.dataclass(frozen=True)
class TeacherGroup:
    """One object group: its unbatched env (exposing `info['student']`) and its expert
    `teacher(obs float32 [N, D]) -> action float32 [N, A]` (deterministic, traceable)."""

    name: str
    env: Env
    teacher: TeacherFn


@struct.dataclass
class DaggerState:
    params: Any
    opt_state: Any
    rng: jax.Array
    iteration: jax.Array  # int32 []


class DaggerResult(struct.PyTreeNode):
    params: Any
    metrics: dict = struct.field(pytree_node=False)
    history: list = struct.field(pytree_node=False)


# ------------------------------------------------------------------------- student


@dataclasses.dataclass(frozen=True)
class Student:
    """The student network with its input geometry: images [B, H, W, 3] (uncropped) and
    proprioception [B, P] in, actions [B, A] out."""

    net: VisuomotorPolicy
    image_shape: tuple[int, int, int]
    proprio_size: int
    action_size: int
    crop: int

    def init(self, key: jax.Array) -> Any:
        h, w, c = self.image_shape
        s = self.crop if self.crop > 0 else h
        s_w = self.crop if self.crop > 0 else w
        return self.net.init(key, jnp.zeros((1, s, s_w, c)), jnp.zeros((1, self.proprio_size)))

    def apply(self, params: Any, cropped: jax.Array, proprio: jax.Array) -> jax.Array:
        """Raw (unclipped) actions from already cropped images."""
        return self.net.apply(params, cropped, proprio)

    def make_inference_fn(self, params: Any) -> Callable[[jax.Array, jax.Array], jax.Array]:
        """`policy(image [B, H, W, 3], proprio [B, P]) -> action [B, A]` in [-1, 1]: the centre
        crop, the network, the clip. Used by collection, evaluation and export alike."""

        def policy(image: jax.Array, proprio: jax.Array) -> jax.Array:
            x = center_crop(image.astype(jnp.float32), self.crop)
            return jnp.clip(self.apply(params, x, proprio), -1.0, 1.0)

        return policy


def make_student(env: Env, action_size: int, config: DaggerConfig) -> Student:
    """The student for `env`'s `info['student']` shapes (read with `jax.eval_shape`)."""
    st = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    if "student" not in st.info:
        raise ConfigError(
            "env: has no info['student']; wrap it in envs_mjx.sensors.StudentObsWrapper"
        )
    s = st.info["student"]
    h, w = s["depth"].shape
    if config.augment.crop > min(h, w):
        raise ConfigError(f"augment.crop: {config.augment.crop} exceeds the {h}x{w} image")
    return Student(
        net=VisuomotorPolicy(config.network, int(action_size)),
        image_shape=(int(h), int(w), 3),
        proprio_size=int(s["proprio"].shape[0]),
        action_size=int(action_size),
        crop=int(config.augment.crop),
    )


# ------------------------------------------------------------------------- rollouts


def _batched(env: Env, horizon: int) -> Env:
    return VmapWrapper(EpisodeWrapper(env, horizon))


def _rollout(
    benv: Env, keys: jax.Array, horizon: int, act: Callable, teacher: TeacherFn, record: bool
):
    """One episode in every world: `act(student_obs, state) -> action` drives, `teacher`
    labels. Returns (steps {depth [N,T,H,W], proprio [N,T,P], action [N,T,A]} or None,
    traj {depth0, seg0} or None, success float32 [N], return float32 [N])."""
    state = benv.reset(keys)

    def body(carry, _):
        s, succ = carry
        stu = s.info["student"]
        out = None
        if record:
            out = {"depth": stu["depth"], "proprio": stu["proprio"], "action": teacher(s.obs)}
        ns = benv.step(s, act(stu, s))
        succ = jnp.maximum(succ, ns.metrics.get("success", jnp.zeros_like(ns.reward)))
        return (ns, succ), out

    n = keys.shape[0]
    (last, succ), out = jax.lax.scan(body, (state, jnp.zeros((n,))), (), horizon)
    ret = last.info["episode_metrics"]["sum_reward"]
    if not record:
        return None, None, succ, ret
    steps = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), out)
    traj = {"depth0": state.info["student"]["depth0"], "seg0": state.info["student"]["seg0"]}
    return steps, traj, succ, ret


def _student_actor(student: Student, params: Any) -> Callable:
    policy = student.make_inference_fn(params)
    return lambda stu, s: policy(student_image(stu), stu["proprio"])


# ------------------------------------------------------------------------- learning


def make_optimizer(config: DaggerConfig) -> optax.GradientTransformation:
    parts = [optax.clip_by_global_norm(config.max_grad_norm)] if config.max_grad_norm > 0 else []
    return optax.chain(*parts, optax.adam(config.learning_rate))


def bc_loss(
    student: Student, params: Any, image: jax.Array, proprio: jax.Array, action: jax.Array
) -> jax.Array:
    """Mean squared error between the student's raw actions and the expert's (float32 [])."""
    pred = student.apply(params, image, proprio)
    return jnp.mean(jnp.sum(jnp.square(pred - action), -1))


def _minibatch(buf: rb.TrajectoryBuffer, idx: jax.Array):
    steps, traj = rb.gather(buf, idx)
    image = jnp.stack([steps["depth"], traj["depth0"], traj["seg0"]], -1).astype(jnp.float32)
    return image, steps["proprio"].astype(jnp.float32), steps["action"].astype(jnp.float32)


def _sgd_steps(buf_count_steps: jax.Array, config: DaggerConfig) -> jax.Array:
    n = jnp.maximum(buf_count_steps // config.batch_size, 1) * config.epochs_per_iteration
    if config.max_sgd_steps > 0:
        n = jnp.minimum(n, config.max_sgd_steps)
    return n


def train_epochs(
    ts: DaggerState,
    buf: rb.TrajectoryBuffer,
    key: jax.Array,
    *,
    student: Student,
    optimizer,
    config: DaggerConfig,
) -> tuple[DaggerState, dict]:
    """`epochs_per_iteration` shuffled passes over the valid buffer steps (minibatches of
    `batch_size`, augmented), capped at `max_sgd_steps`. Returns (state, {loss, sgd_steps})."""
    bs = config.batch_size
    valid = rb.num_valid_steps(buf)
    per_epoch = jnp.maximum(valid // bs, 1)
    n_steps = _sgd_steps(valid, config)
    k_perm, k_aug = jax.random.split(key)
    perms = jax.vmap(lambda k: rb.epoch_permutation(k, buf))(
        jax.random.split(k_perm, config.epochs_per_iteration)
    )
    aug_cfg = config.augment

    def body(i, carry):
        params, opt_state, loss_sum = carry
        epoch, j = i // per_epoch, i % per_epoch
        start = j * bs
        # A buffer smaller than one batch wraps around its valid prefix.
        idx = perms[epoch][(start + jnp.arange(bs)) % jnp.maximum(valid, 1)]
        image, proprio, action = _minibatch(buf, idx)
        image = augment_batch(jax.random.fold_in(k_aug, i), image, aug_cfg)
        loss, grads = jax.value_and_grad(lambda p: bc_loss(student, p, image, proprio, action))(
            params
        )
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss_sum + loss

    params, opt_state, loss_sum = jax.lax.fori_loop(
        0, n_steps, body, (ts.params, ts.opt_state, jnp.zeros(()))
    )
    ts = ts.replace(params=params, opt_state=opt_state)
    return ts, {"train/loss": loss_sum / n_steps, "train/sgd_steps": n_steps.astype(jnp.float32)}


# ------------------------------------------------------------------------- the trainer


class Dagger:
    """Builds the jitted iteration / evaluation programs for `groups` under `config`."""

    def __init__(self, groups: list[TeacherGroup], config: DaggerConfig):
        if not groups:
            raise ConfigError("teachers: at least one teacher group is needed")
        self.config = config = validate(config)
        self.groups = groups
        sizes = {int(g.env.action_size) for g in groups}
        if len(sizes) != 1:
            raise ConfigError(f"teachers: groups disagree on the action size ({sorted(sizes)})")
        self.action_size = sizes.pop()
        horizon = config.episode_length or groups[0].env.episode_length
        if not horizon:
            raise ConfigError("episode_length: the skill has no horizon; set dagger.episode_length")
        self.horizon = int(horizon)
        self.student = make_student(groups[0].env, self.action_size, config)
        for g in groups[1:]:
            other = make_student(g.env, self.action_size, config)
            if (other.image_shape, other.proprio_size) != (
                self.student.image_shape,
                self.student.proprio_size,
            ):
                raise ConfigError(f"teachers: group {g.name!r} has other student shapes")
        self.n_collect = config.envs_per_group * len(groups)
        if self.n_collect > config.capacity():
            raise ConfigError(
                f"buffer_k: K x B = {config.capacity()} trajectories cannot hold one "
                f"collection of {self.n_collect}"
            )
        self.benvs = [_batched(g.env, self.horizon) for g in groups]
        self.optimizer = make_optimizer(config)
        self._iterate_jit = jax.jit(self._iterate, donate_argnums=(0, 1))
        self.evaluate = jax.jit(self._evaluate)

    # -- state
    def init(self, key: jax.Array) -> tuple[DaggerState, rb.TrajectoryBuffer]:
        k_net, k_run = jax.random.split(key)
        params = self.student.init(k_net)
        ts = DaggerState(
            params=params,
            opt_state=self.optimizer.init(params),
            rng=k_run,
            iteration=jnp.zeros((), jnp.int32),
        )
        # Fresh copies: `iterate` donates the state, and no two leaves may share a buffer.
        ts = jax.tree.map(lambda x: jnp.array(x, copy=True), ts)
        return ts, self.init_buffer()

    def init_buffer(self) -> rb.TrajectoryBuffer:
        h, w, _ = self.student.image_shape
        dt = jnp.dtype(self.config.storage_dtype)
        sd = jax.ShapeDtypeStruct
        step_spec = {
            "depth": sd((h, w), dt),
            "proprio": sd((self.student.proprio_size,), jnp.float32),
            "action": sd((self.action_size,), jnp.float32),
        }
        traj_spec = {"depth0": sd((h, w), dt), "seg0": sd((h, w), jnp.uint8)}
        return rb.init_buffer(self.config.capacity(), self.horizon, step_spec, traj_spec)

    # -- programs
    def collect(self, params: Any, key: jax.Array):
        """Student-driven, teacher-labelled episodes of every group, concatenated."""
        act = _student_actor(self.student, params)
        outs = []
        for g, benv, k in zip(
            self.groups, self.benvs, jax.random.split(key, len(self.groups)), strict=True
        ):
            keys = jax.random.split(k, self.config.envs_per_group)
            outs.append(_rollout(benv, keys, self.horizon, act, g.teacher, record=True))
        cat = lambda *xs: jnp.concatenate(xs, 0)
        steps = jax.tree.map(cat, *[o[0] for o in outs])
        traj = jax.tree.map(cat, *[o[1] for o in outs])
        return steps, traj, jnp.stack([o[2] for o in outs]), jnp.stack([o[3] for o in outs])

    def iterate(self, ts: DaggerState, buf: rb.TrajectoryBuffer, train: bool = True):
        """One collection into the buffer, then (`train`) the SGD epochs and the iteration
        count; `train=False` collects only (a resumed run's refill). Both are one compiled
        program (a traced flag): a separate collection-only program compiled cold on every
        resume (a resumed run's first iteration came 227-339 s after launch vs 85 s for a
        fresh one on the same machine, benchmarks/results/2026-12-25_dagger_k_ablation_pick_h200.json)."""
        return self._iterate_jit(ts, buf, jnp.asarray(train, bool))

    def _iterate(self, ts: DaggerState, buf: rb.TrajectoryBuffer, train: jax.Array):
        rng, k_col, k_train = jax.random.split(ts.rng, 3)
        steps, traj, succ, ret = self.collect(ts.params, k_col)
        buf = rb.insert(buf, steps, traj)
        fit = functools.partial(
            train_epochs,
            buf=buf,
            key=k_train,
            student=self.student,
            optimizer=self.optimizer,
            config=self.config,
        )

        def skip(t):
            shapes = jax.eval_shape(fit, t)[1]
            return t, jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)

        ts, metrics = jax.lax.cond(train, fit, skip, ts.replace(rng=rng))
        label = steps["action"]
        metrics = {
            **metrics,
            "collect/student_success": jnp.mean(succ),
            "collect/student_return": jnp.mean(ret),
            "buffer/trajectories": buf.count.astype(jnp.float32),
            "collect/action_abs": jnp.mean(jnp.abs(label)),
        }
        return ts.replace(iteration=ts.iteration + train.astype(jnp.int32)), buf, metrics

    def refill_collections(self, config: DaggerConfig, done: int) -> int:
        """Collections `config.resume_refill` asks for after `done` iterations (-1: as many as
        the buffer held then, one per iteration up to full, so a resumed run trains on as
        much data as an uninterrupted one)."""
        n = config.resume_refill
        return min(-(-config.capacity() // self.n_collect), done) if n < 0 else n

    def _evaluate(self, params: Any, key: jax.Array) -> dict:
        """Student vs teacher success on the same held-out reset keys, per group and overall."""
        act_s = _student_actor(self.student, params)
        n = self.config.eval_envs or self.config.envs_per_group
        out = {}
        s_all, t_all, gap = [], [], []
        for g, benv, k in zip(
            self.groups, self.benvs, jax.random.split(key, len(self.groups)), strict=True
        ):
            keys = jax.random.split(k, n)
            _, _, s_succ, s_ret = _rollout(benv, keys, self.horizon, act_s, g.teacher, record=False)
            act_t = lambda stu, s, teacher=g.teacher: teacher(s.obs)
            _, _, t_succ, t_ret = _rollout(benv, keys, self.horizon, act_t, g.teacher, record=False)
            out[f"eval/{g.name}/student_success"] = jnp.mean(s_succ)
            out[f"eval/{g.name}/teacher_success"] = jnp.mean(t_succ)
            s_all.append(s_succ)
            t_all.append(t_succ)
            gap.append(jnp.mean(t_ret - s_ret))
        out["eval/student_success"] = jnp.mean(jnp.concatenate(s_all))
        out["eval/teacher_success"] = jnp.mean(jnp.concatenate(t_all))
        out["eval/return_gap"] = jnp.mean(jnp.stack(gap))  # teacher - student return
        return out

    def action_mse(self, params: Any, key: jax.Array, n: int = 0) -> jax.Array:
        """Mean squared error (summed over action dims) between the student's actions and
        the teachers' labels on states the student visits (fresh episodes)."""
        policy = self.student.make_inference_fn(params)
        errs = []
        for g, benv, k in zip(
            self.groups, self.benvs, jax.random.split(key, len(self.groups)), strict=True
        ):
            keys = jax.random.split(k, n or self.config.envs_per_group)

            def act(stu, s, teacher=g.teacher):
                return policy(student_image(stu), stu["proprio"])

            steps, traj, _, _ = _rollout(benv, keys, self.horizon, act, g.teacher, record=True)
            t = steps["depth"].shape[1]
            image = jnp.stack(
                [
                    steps["depth"],
                    jnp.repeat(traj["depth0"][:, None], t, 1),
                    jnp.repeat(traj["seg0"][:, None], t, 1),
                ],
                -1,
            )
            pred = policy(
                image.reshape(-1, *image.shape[2:]),
                steps["proprio"].reshape(-1, steps["proprio"].shape[-1]),
            )
            label = jnp.clip(steps["action"].reshape(pred.shape), -1.0, 1.0)
            errs.append(jnp.mean(jnp.sum(jnp.square(pred - label), -1)))
        return jnp.mean(jnp.stack(errs))


def train(
    groups: list[TeacherGroup],
    config: DaggerConfig,
    progress_fn: Callable[[int, dict], None] | None = None,
    checkpoint_dir: str | None = None,
    resume: bool = False,
    dagger: Dagger | None = None,
) -> DaggerResult:
    """Runs multitask DAgger; returns the student parameters, last metrics and history.

    `progress_fn(env_steps, metrics)` is called after every iteration (and evaluation).
    With `checkpoint_dir`, Orbax checkpoints are written every `checkpoint_every` iterations
    and at the end; `resume` continues from the newest (without `checkpoint_buffer` the buffer
    restarts empty and `resume_refill` collections refill it before training goes on).
    `dagger`: a `Dagger` built earlier for the same groups and a config that differs at most
    in host-loop fields (iterations, eval/checkpoint cadence, seed, refill): its compiled
    programs are reused.
    """
    from genjax.checkpoint import Checkpointer

    config = validate(config)
    if dagger is None:
        d = Dagger(groups, config)
    else:
        d = dagger
        loop = (
            "iterations", "eval_every", "checkpoint_every", "checkpoint_buffer", "seed",
            "max_seconds", "resume_refill",
        )  # fmt: skip
        for f in dataclasses.fields(config):
            if f.name not in loop and getattr(config, f.name) != getattr(d.config, f.name):
                raise ConfigError(
                    f"{f.name}: differs from the config the given Dagger was built with"
                )
    key = jax.random.PRNGKey(config.seed)
    k_init, k_eval = jax.random.split(key)
    ts, buf = d.init(k_init)
    ckpt = Checkpointer(checkpoint_dir, keep=3) if checkpoint_dir else None
    start, refill = 0, 0
    if ckpt is not None and resume and ckpt.latest_step() is not None:
        step = ckpt.latest_step()
        has_buf = bool(ckpt.metadata(step).get("has_buffer", False))
        tree, _ = ckpt.restore(step, {"ts": ts, "buffer": buf} if has_buf else {"ts": ts})
        ts = tree["ts"]
        start = int(ts.iteration)
        if has_buf:
            buf = tree["buffer"]
        else:  # the buffer restarts empty: refilled below, before any SGD step
            refill = d.refill_collections(config, start) if start else 0

    def save(it: int):
        if ckpt is None:
            return
        tree = {"ts": ts, "buffer": buf} if config.checkpoint_buffer else {"ts": ts}
        ckpt.save(
            it,
            tree,
            {
                "iteration": it,
                "has_buffer": config.checkpoint_buffer,
                "config": dataclasses.asdict(config),
            },
        )

    steps_per_it = d.n_collect * d.horizon
    history: list[dict] = []
    metrics: dict = {}
    t0 = time.perf_counter()
    # the evaluation compiles now, inside the wall-clock budget (`max_seconds` counts
    # compile): compiled at its first use it can fall past the budget's end (the 2026-12-24
    # K ablation lost its only, final evaluation that way)
    k_held = jax.random.fold_in(k_eval, 0)  # the same held-out keys each time
    evaluate = d.evaluate.lower(ts.params, k_held).compile()
    refill_success = []  # inside the budget, like the iterations
    for _ in range(refill):
        ts, buf, m = d.iterate(ts, buf, train=False)
        refill_success.append(m["collect/student_success"])
    t_it = time.perf_counter()
    for it in range(start, config.iterations):
        ts, buf, m = d.iterate(ts, buf)
        metrics = {k: float(v) for k, v in jax.device_get(m).items()}
        metrics["env_steps"] = float((it + 1) * steps_per_it)  # steps run, resumed ones included
        metrics["time/wall_s"] = time.perf_counter() - t0
        metrics["time/env_steps_per_s"] = (
            steps_per_it * (it + 1 - start + refill) / metrics["time/wall_s"]
        )
        if refill and it == start:
            metrics["resume/refill_collections"] = float(refill)
            metrics["resume/refill_env_steps"] = float(refill * steps_per_it)
            metrics["resume/refill_student_success"] = float(jnp.mean(jnp.stack(refill_success)))
        # Out of time when the next iteration would end past the budget (an iteration can
        # take minutes on a shared GPU: a run stopping only once past it was killed by its
        # caller's timeout mid-iteration, without a checkpoint, in the 2026-12-25 K ablation).
        now = time.perf_counter()
        it_s, t_it = now - t_it, now
        out_of_time = bool(config.max_seconds) and (
            metrics["time/wall_s"] + (it_s if it > start else 0.0) >= config.max_seconds
        )
        last = it + 1 == config.iterations or out_of_time
        if (config.eval_every and (it + 1) % config.eval_every == 0) or last:
            ev = evaluate(ts.params, k_held)
            metrics.update({k: float(v) for k, v in jax.device_get(ev).items()})
        history.append({"iteration": it + 1, **metrics})
        if progress_fn is not None:
            progress_fn((it + 1) * steps_per_it, metrics)
        if ckpt is not None and (
            (config.checkpoint_every and (it + 1) % config.checkpoint_every == 0) or last
        ):
            save(it + 1)
        if last:
            break
    if ckpt is not None:
        ckpt.close()
    return DaggerResult(params=ts.params, metrics=metrics, history=history)


# ------------------------------------------------------------------------- teachers


def load_teacher(path: str) -> tuple[str, dict, TeacherFn]:
    """(skill, env config dict, teacher fn) from a `genjax export` directory (policy.json) or
    a `genjax train` run directory (config.json + checkpoints/). The env config is the one
    the expert was trained on, so each group's env is rebuilt exactly."""
    path = os.fspath(path)
    if os.path.exists(os.path.join(path, "policy.json")):
        from genjax.export import load_policy

        pol = load_policy(path)
        meta = pol.config.get("metadata", {})
        if "skill" not in meta:
            raise ConfigError(f"teachers: {path}/policy.json has no metadata.skill")
        n_obs = int(pol.config["obs_size"])

        def teacher(obs):  # the size is static: checked once, when the caller traces
            if obs.shape[-1] != n_obs:
                raise ConfigError(
                    f"teachers: {path} was exported for {n_obs} observations but its env "
                    f"config builds {obs.shape[-1]} (an env field added since, whose default "
                    "changes the observation? set it with --env.FIELD)"
                )
            return pol(obs)

        import envs_mjx
        from genjax.runs import with_predated

        cfg_type = type(envs_mjx.default_config(meta["skill"]))
        return meta["skill"], with_predated(dict(meta.get("env_config", {})), cfg_type), teacher
    cfg_path = os.path.join(path, "config.json")
    if os.path.exists(cfg_path):
        import envs_mjx
        from envs_mjx.core.config import from_dict
        from genjax.rl.ppo import PPOConfig
        from genjax.rl.ppo.train import restore_policy

        with open(cfg_path) as f:
            record = json.load(f)
        from genjax.runs import env_record_with_grasps, with_predated, with_run_grasps

        cfg_type = type(envs_mjx.default_config(record["skill"]))
        record["env"] = with_predated(record["env"], cfg_type)
        env_cfg = from_dict(cfg_type, record["env"])
        env_cfg = with_run_grasps(path, env_cfg)  # the pre-grasps the teacher trained on
        env = envs_mjx.make(record["skill"], config=env_cfg)
        res = restore_policy(
            os.path.join(os.path.abspath(path), "checkpoints"),
            env,
            from_dict(PPOConfig, record["ppo"]),
        )
        policy = res.make_policy(res.params, True)
        return (
            record["skill"],
            env_record_with_grasps(record["env"], env),
            lambda obs: policy(obs, jnp.zeros((2,), jnp.uint32))[0],
        )
    raise ConfigError(
        f"teachers: {path} is neither an export (policy.json) nor a run directory (config.json)"
    )


def teacher_dirs(root: str) -> list[str]:
    """`root` itself when it is one teacher, else its sub-directories that are (sorted)."""

    def is_teacher(p):
        return os.path.exists(os.path.join(p, "policy.json")) or os.path.exists(
            os.path.join(p, "config.json")
        )

    if is_teacher(root):
        return [root]
    subs = sorted(
        os.path.join(root, d) for d in os.listdir(root) if os.path.isdir(os.path.join(root, d))
    )
    found = [s for s in subs if is_teacher(s)]
    if not found:
        raise ConfigError(f"teachers: no export or run directory in {root}")
    return found


# ------------------------------------------------------------------------- export

STUDENT_EXPORT = "student.jaxexport"
STUDENT_WEIGHTS = "student.safetensors"
STUDENT_CONFIG = "student.json"


def _flat_params(params: Any) -> dict[str, np.ndarray]:
    flat = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        name = ".".join(str(getattr(k, "key", k)) for k in path)
        flat[name] = np.asarray(leaf, np.float32)
    return flat


def export_student(
    out_dir: str,
    student: Student,
    params: Any,
    network: ResNetConfig,
    metadata: dict | None = None,
    platforms: tuple[str, ...] = ("cpu", "cuda"),
) -> str:
    """Writes the deterministic student: `student.jaxexport` (`(image float32 [B, H, W, 3],
    proprio float32 [B, P]) -> action float32 [B, A]` in [-1, 1], symbolic B), its weights as
    safetensors and `student.json` (shapes, network config, metadata). Returns `out_dir`."""
    from safetensors.numpy import save

    os.makedirs(out_dir, exist_ok=True)
    fn = jax.jit(student.make_inference_fn(params))
    (b,) = jax.export.symbolic_shape("batch")
    h, w, c = student.image_shape
    specs = (
        jax.ShapeDtypeStruct((b, h, w, c), jnp.float32),
        jax.ShapeDtypeStruct((b, student.proprio_size), jnp.float32),
    )
    exported, used = None, ()
    for plats in (tuple(platforms), ("cpu",)):
        try:
            exported, used = jax.export.export(fn, platforms=plats)(*specs), plats
            break
        except Exception:  # noqa: BLE001 - no CUDA lowering in this jaxlib
            continue
    files = {STUDENT_EXPORT: bytes(exported.serialize())} if exported is not None else {}
    files[STUDENT_WEIGHTS] = save(_flat_params(params))
    sha256 = write_hashed(out_dir, files)  # student.json, with their hashes, goes last
    record = {
        "kind": "dagger_student_resnet",
        "image_shape": list(student.image_shape),
        "proprio_size": student.proprio_size,
        "action_size": student.action_size,
        "crop": student.crop,
        "network": dataclasses.asdict(network),
        "exported_file": STUDENT_EXPORT if exported is not None else None,
        "platforms": list(used),
        "metadata": metadata or {},
        "sha256": sha256,
    }
    write_bytes(os.path.join(out_dir, STUDENT_CONFIG), json.dumps(record, indent=2).encode())
    return out_dir


def load_student(directory: str, prefer: str = "exported") -> Callable[[Any, Any], jax.Array]:
    """`policy(image [B, H, W, 3], proprio [B, P]) -> action [B, A]` from `export_student`:
    the `jax.export` program, or (fallback / `prefer="weights"`) the Flax net rebuilt from the
    safetensors weights."""
    with open(os.path.join(directory, STUDENT_CONFIG)) as f:
        record = json.load(f)
    if prefer == "exported" and record.get("exported_file"):
        try:
            blob = read_verified(directory, record["exported_file"], record, STUDENT_CONFIG)
            exp = jax.export.deserialize(bytearray(blob))
            call = jax.jit(exp.call)
            return lambda image, proprio: call(
                jnp.asarray(image, jnp.float32), jnp.asarray(proprio, jnp.float32)
            )
        except Exception:  # noqa: BLE001 - other platform / jax version: use the weights
            pass
    from safetensors.numpy import load

    from envs_mjx.core.config import from_dict

    flat = load(read_verified(directory, STUDENT_WEIGHTS, record, STUDENT_CONFIG))
    net_cfg = from_dict(ResNetConfig, record["network"])
    student = Student(
        VisuomotorPolicy(net_cfg, record["action_size"]),
        tuple(record["image_shape"]),
        record["proprio_size"],
        record["action_size"],
        record["crop"],
    )
    template = student.init(jax.random.PRNGKey(0))
    names = list(_flat_params(template))
    leaves = [jnp.asarray(flat[n]) for n in names]
    params = jax.tree.unflatten(jax.tree.structure(template), leaves)
    return jax.jit(student.make_inference_fn(params))
