"""Neural MP behaviour cloning: GMM negative log-likelihood on expert trajectory windows.

Data: shards of smoothed expert trajectories (`genjax.datagen.shards`; one dict of numpy
arrays per shard: `trajectory` [N, 50, 7], `obstacle_points` [N, 4096, 3],
`in_hand_points` [N, 256, 3], `has_in_hand` [N], `scene_json`, ...). A training sample is
a window of `history` consecutive waypoints q_t.. of one trajectory with targets
delta_q = q_{t+1} - q_t, the goal g = the trajectory's last waypoint and that trajectory's
obstacle points; robot points at every q_t and goal-robot points at g are sampled on
device inside the jitted step (fresh points every step). Trajectories are split into
training and held-out sets by a hash of their scene, so no held-out scene (nor the
reversed copy of a held-out trajectory) is trained on.

Streaming: shards are visited in a seeded random order, `buffer_shards` at a time; every
block of `steps_per_block` steps draws its batches from one buffer. The batch of step s is a
pure function of (seed, s), so `--resume` continues exactly where a run stopped. Held-out
evaluation uses fixed batches of the held-out rows of the first buffer.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
import zlib
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from envs_mjx.core.config import ConfigError, field, to_dict, validate
from genjax.neural_mp.model import PolicyConfig, assemble_cloud, init_params, nll_loss
from genjax.neural_mp.points import SAMPLERS, make_robot_sampler, robot_points

ProgressFn = Callable[[int, dict[str, float]], None]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Neural MP training (thesis app. table: Adam 1e-4, batch 16, history 2)."""

    model: PolicyConfig = field(doc="network sizes", default_factory=PolicyConfig)
    batch_size: int = field(16, doc="trajectory windows per gradient step", low=1)
    learning_rate: float = field(1e-4, doc="Adam learning rate", low=0.0)
    max_grad_norm: float = field(0.0, doc="global gradient-norm clip; 0 = off", low=0.0)
    num_steps: int = field(100_000, doc="gradient steps in total", low=1)
    max_seconds: float = field(
        0.0,
        doc="wall-clock budget (s): stop after the step that reaches it, then evaluate, "
        "checkpoint and export as at the last step; resumable; 0 = off",
        low=0.0,
    )
    holdout_fraction: float = field(
        0.05, doc="share of scenes held out for evaluation", low=0.0, high=0.9
    )
    eval_batches: int = field(8, doc="held-out batches per evaluation", low=1)
    eval_every: int = field(1000, doc="steps between held-out evaluations", low=1)
    log_every: int = field(100, doc="steps between training-metric records", low=1)
    checkpoint_every: int = field(5000, doc="steps between checkpoints", low=1)
    keep_checkpoints: int = field(3, doc="checkpoints kept", low=1)
    buffer_shards: int = field(
        64,
        doc="shards held in memory at once (streaming buffer; about 50 KB per trajectory): "
        "the batches of a block mix only these shards' scenes; one that holds every shard "
        "is read once",
        low=1,
    )
    steps_per_block: int = field(2000, doc="gradient steps drawn from one shard buffer", low=1)
    robot_points: str = field(
        "mesh",
        doc="robot point sampler: mesh (data engine) or spheres (sphere model)",
        choices=SAMPLERS,
    )
    export_best: bool = field(
        True,
        doc="export the parameters of the evaluation with the lowest held-out NLL (kept in "
        "OUT/best/ as the run goes) instead of the last step's (then in OUT/export_last/)",
    )
    seed: int = field(0, doc="PRNG seed (data order, initialisation, point sampling)")


class TrainState(NamedTuple):
    params: Any
    opt_state: Any
    step: jax.Array


# ----------------------------------------------------------------------------- data


class ShardSource:
    """Random access to shards: `num_shards` and `load(i) -> dict of numpy arrays`."""

    def __init__(
        self,
        shards: list[dict] | None = None,
        loader: Callable[[int], dict] | None = None,
        num_shards: int | None = None,
    ):
        self._shards, self._loader = shards, loader
        self.num_shards = len(shards) if shards is not None else int(num_shards or 0)

    def load(self, i: int) -> dict:
        return self._shards[i] if self._shards is not None else self._loader(i)

    @classmethod
    def from_directory(cls, path: str) -> ShardSource:
        """Shards listed in the manifest of a `genjax datagen neural-mp` directory, in unit
        order; a shard's needed columns are read from HDF5 when its block needs them."""
        from genjax.datagen.shards import read_manifest

        if not os.path.isdir(path):
            raise ConfigError(f"data: {path} is not a directory")
        manifest = read_manifest(path)
        if manifest is None:
            raise ConfigError(f"data: {path} has no manifest.json (not a datagen output)")
        files = [
            os.path.join(path, s["file"])
            for s in manifest["shards"]
            if s.get("num_trajectories", 1)
        ]
        if not files:
            raise ConfigError(f"data: {path} lists no trajectories yet")
        return cls(loader=lambda i: read_shard_columns(files[i]), num_shards=len(files))


#: Shard columns training reads (`genjax.datagen.shards` layout, group /trajectories).
COLUMNS = ("trajectory", "obstacle_points", "in_hand_points", "has_in_hand", "seed", "scene_json")


def read_shard_columns(path: str, columns: tuple[str, ...] = COLUMNS) -> dict:
    """The `columns` of one HDF5 shard's /trajectories group (strings as Python str)."""
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        g = f["trajectories"]
        for k in columns:
            if k not in g:
                continue
            ds = g[k]
            if h5py.check_string_dtype(ds.dtype) is not None:
                out[k] = np.array(ds.asstr()[()], dtype=object)
            else:
                out[k] = ds[()]
    return out


def _split_key(scene_json) -> bytes:
    """The scene part (obstacles) of a row's problem JSON: forward and reversed copies and
    every problem of one scene share it."""
    try:
        d = json.loads(scene_json)
        d = d["problems"][0] if "problems" in d else d
        return json.dumps(d["obstacles"], sort_keys=True).encode()
    except (TypeError, ValueError, KeyError, IndexError):
        return _as_bytes(scene_json)


def _is_holdout(shard: dict, fraction: float) -> np.ndarray:
    """bool [N]: held-out rows, by a hash of each row's scene (its seed when absent)."""
    n = len(shard["trajectory"])
    if fraction <= 0.0:
        return np.zeros(n, bool)
    if "scene_json" in shard:
        keys = [_split_key(k) for k in shard["scene_json"]]
    else:
        keys = [_as_bytes(k) for k in shard.get("seed", np.arange(n))]
    h = np.array([zlib.crc32(k) for k in keys], np.uint64)
    return (h % np.uint64(10_000)) < np.uint64(round(fraction * 10_000))


def _as_bytes(k) -> bytes:
    if isinstance(k, bytes):
        return k
    if isinstance(k, str):
        return k.encode()
    return np.asarray(k).tobytes()


def _windows(
    shard: dict, rows: np.ndarray, ts: np.ndarray, history: int, num_obstacle: int
) -> dict:
    traj = np.asarray(shard["trajectory"], np.float32)[rows]  # [B, T, 7]
    idx = ts[:, None] + np.arange(history + 1)[None]
    seq = np.take_along_axis(traj, idx[..., None], axis=1)  # [B, H+1, 7]
    obstacles = np.asarray(shard["obstacle_points"][rows], np.float32)
    if obstacles.shape[1] < num_obstacle:
        raise ConfigError(
            f"model.num_obstacle_points: {num_obstacle} > the data's {obstacles.shape[1]}"
        )
    n = len(rows)
    if "in_hand_points" in shard:
        in_hand = np.asarray(shard["in_hand_points"][rows], np.float32)
        has = np.asarray(shard["has_in_hand"][rows], bool)
    else:
        in_hand, has = np.zeros((n, 256, 3), np.float32), np.zeros(n, bool)
    return {
        "q": seq[:, :-1],
        "dq": seq[:, 1:] - seq[:, :-1],
        "g": traj[:, -1],
        "obstacles": obstacles[:, :num_obstacle],
        "in_hand": in_hand,
        "has_in_hand": has,
    }


class WindowStream:
    """Deterministic, resumable batches of training (or held-out) windows."""

    def __init__(self, source: ShardSource, cfg: TrainConfig, holdout: bool = False):
        if source.num_shards == 0:
            raise ConfigError("data: no shards")
        self.source, self.cfg, self.holdout = source, cfg, holdout
        self._block = None
        self._cache: dict[int, tuple[dict, np.ndarray]] = {}
        self._rows: list[tuple[dict, np.ndarray]] = []

    def _shards_of_block(self, b: int) -> list[int]:
        n, k = self.source.num_shards, min(self.cfg.buffer_shards, self.source.num_shards)
        out = []
        for j in range(b * k, (b + 1) * k):
            epoch, pos = divmod(j, n)
            perm = np.random.default_rng((self.cfg.seed, 7, epoch)).permutation(n)
            out.append(int(perm[pos]))
        return out

    def _load_block(self, b: int) -> None:
        if self._block == b:
            return
        shards = self._shards_of_block(b)
        if sorted(shards) != sorted(self._cache):  # a buffer of every shard is read once
            self._cache = {}
            for i in shards:
                shard = self.source.load(i)
                keep = _is_holdout(shard, self.cfg.holdout_fraction) == self.holdout
                self._cache[i] = (shard, np.flatnonzero(keep))
        # in the block's order, as if reread: a resumed stream draws the same batches
        self._rows = [self._cache[i] for i in shards if len(self._cache[i][1])]
        self._block = b
        if not self._rows:
            raise ConfigError(
                f"holdout_fraction: block {b} has no {'held-out' if self.holdout else 'training'} trajectories"
            )

    def batch(self, step: int) -> dict:
        """The batch of gradient step `step` (numpy dict, see `_windows`)."""
        cfg = self.cfg
        b = 0 if self.holdout else step // cfg.steps_per_block
        self._load_block(b)
        rng = np.random.default_rng((cfg.seed, 11 if self.holdout else 13, step))
        which = rng.integers(len(self._rows), size=cfg.batch_size)
        parts = []
        h = cfg.model.history
        for s in np.unique(which):
            shard, rows = self._rows[s]
            k = int(np.sum(which == s))
            r = rows[rng.integers(len(rows), size=k)]
            t_max = np.asarray(shard["trajectory"]).shape[1] - h - 1
            ts = rng.integers(0, t_max + 1, size=k)
            parts.append(_windows(shard, r, ts, h, cfg.model.num_obstacle_points))
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


# ----------------------------------------------------------------------------- step


def make_optimizer(cfg: TrainConfig) -> optax.GradientTransformation:
    adam = optax.adam(cfg.learning_rate)
    return (
        optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), adam)
        if cfg.max_grad_norm > 0
        else adam
    )


def batch_clouds(sampler, batch: dict, key: jax.Array, model_cfg: PolicyConfig) -> jax.Array:
    """xyz [B, H, num_points, 3]: robot points at every q of the window, the window's
    obstacles and goal-robot points at g, sampled on device."""
    q = batch["q"]
    b, h = q.shape[:2]
    k_r, k_g = jax.random.split(key)
    keys = jax.random.split(k_r, b * h).reshape(b, h, -1)
    per_step = jax.vmap(robot_points, in_axes=(None, 0, 0, None, None))
    per_batch = jax.vmap(per_step, in_axes=(None, 0, 0, 0, 0))
    robot = per_batch(sampler, q, keys, batch["in_hand"], batch["has_in_hand"])
    goal = jax.vmap(robot_points, in_axes=(None, 0, 0, 0, 0))(
        sampler, batch["g"], jax.random.split(k_g, b), batch["in_hand"], batch["has_in_hand"]
    )
    return assemble_cloud(robot, batch["obstacles"][:, None], goal[:, None])


def train_step(
    state: TrainState, batch: dict, key: jax.Array, *, cfg: TrainConfig, sampler, optimizer
) -> tuple[TrainState, dict]:
    """One Adam step on the GMM NLL of `batch` (dropout on)."""
    k_pts, k_drop = jax.random.split(key)
    xyz = batch_clouds(sampler, batch, k_pts, cfg.model)
    loss_fn = lambda p: nll_loss(p, cfg.model, xyz, batch["q"], batch["g"], batch["dq"], k_drop)
    loss, grads = jax.value_and_grad(loss_fn)(state.params)
    updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    metrics = {"train/nll": loss, "train/grad_norm": optax.tree.norm(grads)}
    return TrainState(params, opt_state, state.step + 1), metrics


def eval_step(params, batch: dict, key: jax.Array, *, cfg: TrainConfig, sampler) -> jax.Array:
    """Held-out NLL (dropout off) of `batch`."""
    xyz = batch_clouds(sampler, batch, key, cfg.model)
    return nll_loss(params, cfg.model, xyz, batch["q"], batch["g"], batch["dq"])


class TrainResult(NamedTuple):
    params: Any
    metrics: dict[str, float]
    history: list[dict]
    best: dict | None = None  # {"step", "eval/nll"} of the lowest held-out NLL, if any


#: Called with (step, params, held-out NLL) whenever an evaluation beats the best so far.
BestFn = Callable[[int, Any, float], None]


def _to_device(batch: dict) -> dict:
    return {k: jnp.asarray(v) for k, v in batch.items()}


def train(
    cfg: TrainConfig,
    source: ShardSource,
    progress_fn: ProgressFn | None = None,
    checkpoint_dir: str | None = None,
    resume: bool = False,
    sampler=None,
    best_fn: BestFn | None = None,
    best: dict | None = None,
) -> TrainResult:
    """Trains from `source`; checkpoints to `checkpoint_dir` (resumed from when `resume`).
    `best`: the best evaluation of the run being resumed ({"step", "eval/nll"}, on the same
    held-out set); `best_fn` sees every evaluation that improves on it."""
    cfg = validate(cfg)
    sampler = sampler or make_robot_sampler(cfg.robot_points, cfg.model.num_robot_points)
    optimizer = make_optimizer(cfg)
    key = jax.random.PRNGKey(cfg.seed)
    k_init, k_train = jax.random.split(key)
    params = jax.jit(functools.partial(init_params, cfg.model))(k_init)
    state = TrainState(params, optimizer.init(params), jnp.zeros((), jnp.int32))
    ckpt = None
    if checkpoint_dir is not None:
        from genjax.checkpoint import Checkpointer

        ckpt = Checkpointer(checkpoint_dir, keep=cfg.keep_checkpoints)
        if resume and ckpt.latest_step() is not None:
            state, _ = ckpt.restore(ckpt.latest_step(), state)
    step_fn = jax.jit(
        functools.partial(train_step, cfg=cfg, sampler=sampler, optimizer=optimizer),
        donate_argnums=0,
    )
    eval_fn = jax.jit(functools.partial(eval_step, cfg=cfg, sampler=sampler))
    train_stream = WindowStream(source, cfg)
    holdout = None
    if cfg.holdout_fraction > 0:
        try:
            hs = WindowStream(source, cfg, holdout=True)
            holdout = [_to_device(hs.batch(i)) for i in range(cfg.eval_batches)]
        except ConfigError:
            holdout = None  # no held-out scene in the first buffer (tiny datasets)

    def evaluate(params) -> dict[str, float]:
        if holdout is None:
            return {}
        ks = jax.random.split(jax.random.PRNGKey(cfg.seed + 1), len(holdout))
        vals = [float(eval_fn(params, b, k)) for b, k in zip(holdout, ks, strict=True)]
        return {"eval/nll": float(np.mean(vals))}

    history: list[dict] = []
    start = int(state.step)
    acc: dict[str, list] = {}
    t_log, n_log = time.perf_counter(), 0
    metrics: dict[str, float] = {}
    t_start, done = time.perf_counter(), start
    for s in range(start, cfg.num_steps):
        batch = _to_device(train_stream.batch(s))
        state, m = step_fn(state, batch, jax.random.fold_in(k_train, s))
        for k, v in m.items():
            acc.setdefault(k, []).append(v)
        n_log += 1
        done = s + 1
        last = done == cfg.num_steps or (
            cfg.max_seconds > 0 and time.perf_counter() - t_start >= cfg.max_seconds
        )
        if done % cfg.log_every == 0 or last or done % cfg.eval_every == 0:
            metrics = {k: float(np.mean(jax.device_get(v))) for k, v in acc.items()}
            dt = time.perf_counter() - t_log
            metrics["time/steps_per_s"] = n_log / max(dt, 1e-9)
            metrics["time/samples_per_s"] = n_log * cfg.batch_size / max(dt, 1e-9)
            if done % cfg.eval_every == 0 or last:
                metrics.update(evaluate(state.params))
                nll = metrics.get("eval/nll")
                if nll is not None and np.isfinite(nll) and (
                    best is None or nll < best["eval/nll"]
                ):
                    best = {"step": done, "eval/nll": nll}
                    if best_fn is not None:
                        best_fn(done, state.params, nll)
            history.append({"step": done, **metrics})
            if progress_fn is not None:
                progress_fn(done, metrics)
            acc, t_log, n_log = {}, time.perf_counter(), 0
        if ckpt is not None and (done % cfg.checkpoint_every == 0 or last):
            ckpt.save(done, state, {"step": done, "config": json.loads(json.dumps(to_dict(cfg)))})
        if last:
            break
    if ckpt is not None:
        ckpt.close()
    if not metrics:
        metrics = evaluate(state.params)
    return TrainResult(state.params, {**metrics, "step": done}, history, best)


def restore_params(checkpoint_dir: str, cfg: TrainConfig, step: int | None = None):
    """Policy variables of the newest (or `step`) checkpoint in `checkpoint_dir`."""
    from genjax.checkpoint import Checkpointer

    optimizer = make_optimizer(cfg)
    params = jax.eval_shape(functools.partial(init_params, cfg.model), jax.random.PRNGKey(0))
    params = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), params)
    target = TrainState(params, optimizer.init(params), jnp.zeros((), jnp.int32))
    ckpt = Checkpointer(checkpoint_dir, keep=None)
    try:
        step = ckpt.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"checkpoint: no checkpoint in {checkpoint_dir}")
        state, _ = ckpt.restore(step, target)
    finally:
        ckpt.close()
    return state.params


__all__ = [
    "COLUMNS",
    "ShardSource",
    "TrainConfig",
    "TrainResult",
    "TrainState",
    "WindowStream",
    "batch_clouds",
    "eval_step",
    "make_optimizer",
    "read_shard_columns",
    "restore_params",
    "train",
    "train_step",
]
