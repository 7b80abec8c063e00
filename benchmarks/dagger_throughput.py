"""DAgger throughput on the pick skill: wrist-render frames/s alone, and end-to-end DAgger
env-steps/s (student acting from rendered depth, PPO-teacher labels, buffer insert, student
SGD with augmentation) — one jitted iteration per collection.

    python benchmarks/dagger_throughput.py --json benchmarks/results/dagger_h100.json   # GPU
    python benchmarks/dagger_throughput.py --small                                      # CPU

The teacher is a freshly initialised PPO policy (throughput does not depend on its quality).
Prints one summary line; `--json` writes all numbers atomically.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

from genjax.atomic import write_json

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _timed(fn, repeats):
    import jax

    jax.block_until_ready(fn())  # compile + warm up
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t)
    return best


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--small", action="store_true", help="tiny CPU run (few worlds, small net)")
    p.add_argument(
        "--render-envs", default="1024,4096", help="worlds for the render-only benchmark"
    )
    p.add_argument("--envs", type=int, default=4096, help="worlds for the end-to-end benchmark")
    p.add_argument("--episode-length", type=int, default=120, help="steps per collected trajectory")
    p.add_argument(
        "--sgd-steps", type=int, default=16, help="student minibatch updates per iteration"
    )
    p.add_argument("--batch-size", type=int, default=2048, help="student minibatch size")
    p.add_argument("--buffer-k", type=int, default=2, help="buffer = K x envs trajectories")
    p.add_argument("--repeats", type=int, default=2, help="timed repeats (best is kept)")
    p.add_argument("--json", default=None, help="write results here")
    args = p.parse_args(argv)

    import jax
    import jax.numpy as jnp

    import envs_mjx
    from envs_mjx.sensors import StudentObsWrapper, make_ray_scene, render
    from genjax.augment import AugmentConfig
    from genjax.imitation.dagger import Dagger, DaggerConfig, TeacherGroup
    from genjax.nets.resnet import ResNetConfig
    from genjax.rl.ppo.networks import make_ppo_networks

    net = ResNetConfig(dtype="bfloat16" if jax.default_backend() == "gpu" else "float32")
    if args.small:
        args.render_envs, args.envs, args.episode_length = "8", 4, 4
        args.sgd_steps, args.batch_size, args.buffer_k, args.repeats = 2, 32, 2, 1
        net = ResNetConfig(
            widths=(16, 32), blocks=(1, 1), stem_width=16, keypoints=16, mlp_hidden=(128, 128)
        )
    env_kw = dict(grasp_check=False, grasp_candidates=128)
    if args.small:
        env_kw.update(num_clutter=0, num_obstacles=0)
    t0 = time.perf_counter()
    env = envs_mjx.make("pick", **env_kw)
    build_s = time.perf_counter() - t0
    res = {
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0]),
        "env": "pick",
        "env_overrides": env_kw,
        "build_s": round(build_s, 1),
        "render": [],
    }

    scene = make_ray_scene(env.mj_model)
    rend = jax.jit(jax.vmap(lambda d: render(scene, d)))
    for n in [int(v) for v in str(args.render_envs).split(",") if v]:
        states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
        dt = _timed(lambda states=states: rend(states.data), args.repeats)
        res["render"].append(
            {
                "worlds": n,
                "frames_per_s": round(n / dt, 1),
                "s_per_batch": dt,
                "geoms": int(len(scene.geom_ids)),
                "pixels": 84 * 84,
            }
        )

    _write(args.json, res)  # render numbers survive a DAgger compile cut short

    nets = make_ppo_networks(env.observation_size, 6)
    pparams = nets.init(jax.random.PRNGKey(0))
    from genjax.normalize import init_stats

    policy = nets.make_inference_fn((init_stats(env.observation_size), pparams["policy"]), True)
    teacher = lambda obs: policy(obs, jnp.zeros((2,), jnp.uint32))[0]
    cfg = DaggerConfig(
        envs_per_group=args.envs,
        trajectories_per_object=args.envs,
        buffer_k=args.buffer_k,
        episode_length=args.episode_length,
        batch_size=args.batch_size,
        max_sgd_steps=args.sgd_steps,
        network=net,
        augment=AugmentConfig(),
    )
    d = Dagger([TeacherGroup("pick", StudentObsWrapper(env, cfg.camera), teacher)], cfg)
    ts, buf = d.init(jax.random.PRNGKey(1))
    print(f"render done {res['render']}; compiling one DAgger iteration", flush=True)
    t = time.perf_counter()
    ts, buf, m = d.iterate(ts, buf)
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t
    # an upper bound on one iteration (compile included) survives a cut-short timed repeat
    res["dagger_first_iteration_incl_compile_s"] = round(compile_s, 1)
    _write(args.json, res)
    best = float("inf")
    for _ in range(args.repeats):
        t = time.perf_counter()
        ts, buf, m = d.iterate(ts, buf)
        jax.block_until_ready(m)
        best = min(best, time.perf_counter() - t)
    steps = args.envs * args.episode_length
    res["dagger"] = {
        "worlds": args.envs,
        "episode_length": args.episode_length,
        "sgd_steps": args.sgd_steps,
        "batch_size": args.batch_size,
        "network": dataclasses.asdict(net),
        "iteration_s": best,
        "first_iteration_s": round(compile_s, 1),
        "env_steps_per_s": round(steps / best, 1),
        "loss": float(m["train/loss"]),
    }
    line = (
        "dagger_throughput "
        + " ".join(f"render@{r['worlds']}={r['frames_per_s']:.0f}fps" for r in res["render"])
        + f" dagger@{args.envs}={res['dagger']['env_steps_per_s']:.0f}steps/s"
        + f" backend={res['backend']}"
    )
    print(line, flush=True)
    _write(args.json, res)
    return 0


def _write(path: str | None, res: dict) -> None:
    if not path:
        return
    write_json(path, res)


if __name__ == "__main__":
    raise SystemExit(main())
