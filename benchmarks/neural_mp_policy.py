"""Neural MP policy benchmark: TTO planning time and training throughput.

* TTO: `NeuralMPPlanner.plan` for N rollouts x T steps (default 100 x 100, the thesis
  setting; target <= 0.3 s on one H100, thesis 3.9 s) at the full model size (~22M
  parameters, 8192-point clouds), on a synthetic scene (table + shelf boards, 4096
  obstacle points). Compile time is reported apart; planning time is the median of
  `--repeats` calls after a warm-up (randomly initialised weights: no rollout stops early,
  so every call runs all T steps - the worst case).
* Training: jitted `train_step` at full size (batch 16, history 2, robot and goal points
  sampled on device every step) fed by the shard stream from in-memory synthetic shards;
  samples/s over `--train-steps` timed steps after a warm-up step.

  python benchmarks/neural_mp_policy.py --json OUT.json              # GPU, full size
  python benchmarks/neural_mp_policy.py --small --json OUT.json      # CPU smoke (< 2 min)
* FPS alone (`--fps-only IMPL[:WARPS],...`): the SA1 farthest point sampling of one TTO
  step (N rollouts x the model's cloud -> its SA1 centres) repeated T times in one jitted
  `lax.scan` (the cloud moves a little each time), per implementation, all in one process:
  the share of a TTO plan that FPS is.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from genjax.atomic import write_json
from genjax.neural_mp.model import PolicyConfig, count_params, init_params, small_config
from genjax.neural_mp.points import sample_shape_points
from genjax.neural_mp.rollout import NeuralMPPlanner, TTOConfig
from genjax.neural_mp.train import (
    ShardSource,
    TrainConfig,
    TrainState,
    WindowStream,
    make_optimizer,
    train_step,
)

HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785], np.float32)


def _scene() -> list[dict]:
    """A table in front of the robot and a two-board shelf on it (problem-JSON boxes)."""
    box = lambda p, h: {
        "type": "box",
        "position": p,
        "quaternion_wxyz": [1.0, 0, 0, 0],
        "half_extents": h,
    }
    return [
        box([0.6, 0.0, -0.05], [0.3, 0.6, 0.05]),
        box([0.75, 0.0, 0.25], [0.15, 0.4, 0.01]),
        box([0.75, 0.0, 0.55], [0.15, 0.4, 0.01]),
        box([0.9, 0.0, 0.3], [0.01, 0.4, 0.3]),
    ]


def _robot_points_kind(requested: str) -> str:
    if requested != "auto":
        return requested
    try:
        import genjax.planning.pointcloud  # noqa: F401
    except ImportError:
        return "spheres"
    return "mesh"


def bench_tto(cfg: PolicyConfig, params, tto: TTOConfig, kind: str, repeats: int) -> dict:
    obstacles = sample_shape_points(_scene(), cfg.num_obstacle_points, seed=0)
    planner = NeuralMPPlanner(params, cfg, tto, robot_points_kind=kind)
    goal = HOME + np.array([0.8, 0.3, 0.0, 0.3, 0.0, -0.2, 0.0], np.float32)
    t0 = time.perf_counter()
    planner.run(HOME, goal, obstacles, seed=0)
    compile_s = time.perf_counter() - t0
    times = []
    for r in range(repeats):
        out = planner.plan(HOME, goal, obstacles, seed=r + 1)
        times.append(out.planning_time)
    return {
        "num_rollouts": tto.num_rollouts,
        "max_steps": tto.max_steps,
        "compile_plus_first_s": round(compile_s, 3),
        "plan_s_median": float(np.median(times)),
        "plan_s_best": float(np.min(times)),
        "plan_s_all": [round(t, 4) for t in times],
        "policy_steps_per_s": tto.num_rollouts * tto.max_steps / float(np.median(times)),
    }


def _fps_scan(x, num_centres: int, calls: int, impl: str, num_warps):
    """`calls` FPS calls over x [B, N, 3] moved by 1e-3 m more each call: (sum, last idx)."""
    from genjax.nets.pointnet2 import farthest_point_sampling_batched

    def body(acc, t):
        idx = farthest_point_sampling_batched(x + 1e-3 * t, num_centres, impl, num_warps)
        return acc + jnp.sum(idx), idx

    acc, idx = jax.lax.scan(body, jnp.int32(0), jnp.arange(calls, dtype=jnp.float32))
    return acc, idx[-1]


def bench_fps(cfg: PolicyConfig, tto: TTOConfig, specs: str, repeats: int) -> dict:
    """Seconds per `tto.max_steps` SA1 FPS calls over [num_rollouts, num_points, 3], median
    of `repeats` timed calls after two warm-ups, for each "impl[:num_warps]" in `specs`;
    also whether each gives the first spec's indices (of the last call)."""
    rng = np.random.default_rng(0)
    cloud = jnp.asarray(rng.uniform(-1, 1, (tto.num_rollouts, cfg.num_points, 3)), jnp.float32)
    rows, first = {}, None
    for spec in specs.split(","):
        impl, _, warps = spec.partition(":")
        nw = int(warps) if warps else None

        fn = jax.jit(
            lambda x, impl=impl, nw=nw: _fps_scan(x, cfg.sa1_centres, tto.max_steps, impl, nw)
        )
        t0 = time.perf_counter()
        jax.block_until_ready(fn(cloud))
        compile_s = time.perf_counter() - t0
        jax.block_until_ready(fn(cloud))
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            _, idx = jax.block_until_ready(fn(cloud))
            times.append(time.perf_counter() - t0)
        idx = np.asarray(idx)
        first = idx if first is None else first
        rows[spec] = {
            "compile_plus_first_s": round(compile_s, 3),
            "s_median": float(np.median(times)),
            "s_all": [round(t, 5) for t in times],
            "same_indices_as_first": bool(np.array_equal(idx, first)),
        }
        print(f"fps {spec}: {rows[spec]['s_median']:.4f} s per {tto.max_steps} calls", flush=True)
    return {
        "batch": tto.num_rollouts,
        "num_points": cfg.num_points,
        "num_centres": cfg.sa1_centres,
        "calls": tto.max_steps,
        "rows": rows,
    }


def _synthetic_shards(cfg: PolicyConfig, n: int, shards: int) -> ShardSource:
    out = []
    for s in range(shards):
        rng = np.random.default_rng(s)
        a = rng.uniform(-1, 1, (n, 7))
        b = a + rng.uniform(-1, 1, (n, 7))
        t = np.linspace(0, 1, 50)[None, :, None]
        out.append(
            {
                "trajectory": (a[:, None] + t * (b - a)[:, None]).astype(np.float32),
                "obstacle_points": rng.uniform(-1, 1, (n, cfg.num_obstacle_points, 3)).astype(
                    np.float32
                ),
                "in_hand_points": rng.normal(0, 0.03, (n, 256, 3)).astype(np.float32),
                "has_in_hand": rng.uniform(size=n) < 0.5,
                "scene_json": np.array([f"s{s}-{i}" for i in range(n)]),
            }
        )
    return ShardSource(out)


def bench_train(cfg: PolicyConfig, batch_size: int, steps: int, kind: str) -> dict:
    import functools

    from genjax.neural_mp.points import make_robot_sampler

    tc = TrainConfig(model=cfg, batch_size=batch_size, robot_points=kind, holdout_fraction=0.0)
    stream = WindowStream(_synthetic_shards(cfg, 64, 2), tc)
    opt = make_optimizer(tc)
    params = jax.jit(functools.partial(init_params, cfg))(jax.random.PRNGKey(0))
    state = TrainState(params, opt.init(params), jnp.zeros((), jnp.int32))
    sampler = make_robot_sampler(kind, cfg.num_robot_points)
    fn = jax.jit(
        functools.partial(train_step, cfg=tc, sampler=sampler, optimizer=opt), donate_argnums=0
    )
    key = jax.random.PRNGKey(1)
    t0 = time.perf_counter()
    state, m = fn(state, {k: jnp.asarray(v) for k, v in stream.batch(0).items()}, key)
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for s in range(1, steps + 1):
        state, m = fn(
            state,
            {k: jnp.asarray(v) for k, v in stream.batch(s).items()},
            jax.random.fold_in(key, s),
        )
    jax.block_until_ready(m)
    dt = time.perf_counter() - t0
    return {
        "batch_size": batch_size,
        "timed_steps": steps,
        "compile_plus_first_s": round(compile_s, 3),
        "steps_per_s": steps / dt,
        "samples_per_s": steps * batch_size / dt,
        "final_nll": float(m["train/nll"]),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--small", action="store_true", help="tiny model/rollouts for a CPU smoke run")
    ap.add_argument(
        "--rollouts", type=int, default=None, help="TTO rollouts (default 100; small 8)"
    )
    ap.add_argument(
        "--steps", type=int, default=None, help="steps per rollout (default 100; small 10)"
    )
    ap.add_argument(
        "--repeats", type=int, default=None, help="timed TTO calls (default 5; small 2)"
    )
    ap.add_argument("--batch-size", type=int, default=16, help="training batch (thesis 16)")
    ap.add_argument(
        "--train-steps", type=int, default=None, help="timed training steps (default 50; small 5)"
    )
    ap.add_argument(
        "--robot-points",
        default="auto",
        choices=("auto", "mesh", "spheres"),
        help="robot point sampler (auto: the data engine's mesh sampler if installed)",
    )
    ap.add_argument("--bf16", action="store_true", help="PointNet++ shared MLPs in bfloat16")
    ap.add_argument(
        "--fps",
        default="auto",
        choices=("jax", "pallas", "pallas_load", "auto"),
        help="farthest point sampling implementation (PolicyConfig.fps_impl; auto = its default)",
    )
    ap.add_argument(
        "--fps-only",
        default=None,
        metavar="IMPL[:WARPS],...",
        help="time only the SA1 FPS of a TTO plan per implementation (e.g. "
        "'pallas,pallas_load,pallas_load:8') and exit",
    )
    ap.add_argument("--skip-train", action="store_true")
    ap.add_argument("--json", default=None, help="write the result here (atomically)")
    args = ap.parse_args()
    small = args.small
    cfg = (
        small_config(
            num_robot_points=64,
            num_obstacle_points=128,
            sa1_centres=16,
            sa2_centres=8,
            sa1_samples=8,
            sa2_samples=8,
            lstm_features=32,
        )
        if small
        else PolicyConfig()
    )
    if args.bf16:
        cfg = dataclasses.replace(cfg, pointnet_dtype="bfloat16")
    cfg = dataclasses.replace(cfg, fps_impl=args.fps)
    tto = TTOConfig(
        num_rollouts=args.rollouts or (8 if small else 100),
        max_steps=args.steps or (10 if small else 100),
    )
    kind = _robot_points_kind(args.robot_points)
    params = jax.jit(lambda k: init_params(cfg, k))(jax.random.PRNGKey(0))
    out = {
        "benchmark": "neural_mp_policy",
        "small": small,
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "host": platform.node(),
        "jax": jax.__version__,
        "robot_points": kind,
        "pointnet_dtype": cfg.pointnet_dtype,
        "fps_impl": cfg.fps_impl,
        "num_params": count_params(params),
        "num_points": cfg.num_points,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }

    def write():
        if args.json:
            write_json(args.json, out)

    if args.fps_only:
        out["fps"] = bench_fps(cfg, tto, args.fps_only, args.repeats or (2 if small else 5))
        write()
        return 0
    out["tto"] = bench_tto(cfg, params, tto, kind, args.repeats or (2 if small else 5))
    write()  # partial results survive a lost machine
    if not args.skip_train:
        out["train"] = bench_train(
            cfg, args.batch_size, args.train_steps or (5 if small else 50), kind
        )
    write()
    t = out["tto"]
    line = (
        f"neural_mp_policy [{out['backend']}{' small' if small else ''}] params={out['num_params'] / 1e6:.2f}M "
        f"TTO {t['num_rollouts']}x{t['max_steps']}: {t['plan_s_median']:.3f} s (best {t['plan_s_best']:.3f}, "
        f"compile {t['compile_plus_first_s']:.0f} s)"
    )
    if "train" in out:
        line += f"; train batch {out['train']['batch_size']}: {out['train']['samples_per_s']:.1f} samples/s"
    print(line, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
