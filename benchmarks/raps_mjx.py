"""RAPS-PPO in MJX: train a high-level PPO policy over RAPS primitives on the lift and door
replicas and record success vs wall-clock.

    python benchmarks/raps_mjx.py --json benchmarks/results/raps_mjx_gpu.json           # GPU, full preset
    python benchmarks/raps_mjx.py --small --json benchmarks/results/raps_mjx_cpu.json   # CPU, minutes

Every jitted call of `genjax.rl.ppo.train` appends {wall_s (since the start of training,
compile included), env_steps (primitive steps), low_level_steps, success_rate (training
episodes finished in the call), reward}; the end adds a deterministic evaluation. With
`--export DIR` the final policy is exported per task (`DIR/<task>`) with the env and RAPS
settings in its metadata, so `genjax replay DIR/<task> --task <task>` replays it on CPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

from genjax.atomic import write_json

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def configs(
    preset: dict,
    num_envs: int | None = None,
    updates: int | None = None,
    seed: int = 0,
    seconds: float = 0.0,
    sets: dict[str, dict[str, str]] | None = None,
):
    """(PPOConfig, RapsConfig) of a task preset with the command line's sizes and `--set`
    overrides. The network's head is the one-hot primitive logits (`head_size` = the number
    of primitives, after `raps.primitives` overrides) unless `ppo.network.head_size` is set."""
    from envs_mjx.core.config import apply_overrides
    from envs_mjx.raps import RapsConfig
    from genjax.rl.ppo import PPOConfig

    ppo = dict(preset["ppo"])
    if num_envs:
        ppo.update(num_envs=num_envs, minibatch_size=num_envs * ppo["unroll_length"] // 10)
    if updates:
        ppo["num_updates"] = updates
    ppo["seed"] = seed
    if seconds:
        ppo["max_seconds"] = seconds
    sets = sets or {}
    raps = apply_overrides(RapsConfig(**preset["raps"]), sets.get("raps"))
    # The one-hot primitive logits are the network's head (`ppo.network.head_*`), set before
    # the overrides so that a head-only setting (`head_entropy_coef`) validates.
    ppo.setdefault("network.head_size", raps.num_primitives)
    cfg = apply_overrides(apply_overrides(PPOConfig(), ppo), sets.get("ppo"))
    return cfg, raps


def run_task(
    task: str,
    preset: dict,
    num_envs: int | None,
    updates: int | None,
    export: str | None,
    seed: int = 0,
    seconds: float = 0.0,
    on_progress=None,
    sets: dict[str, dict[str, str]] | None = None,
) -> dict:
    import jax

    import envs_mjx
    from envs_mjx.raps import RapsWrapper
    from genjax.rl.ppo import train

    sets = sets or {}  # overrides checked before the env is built: a bad field fails at once
    cfg, raps = configs(preset, num_envs, updates, seed, seconds, sets)
    env = RapsWrapper(envs_mjx.make(task, **{**preset["env"], **sets.get("env", {})}), raps)
    curve, t0 = [], time.perf_counter()
    steps_per_primitive = float(sum(raps.primitive_steps()) / raps.num_primitives)

    def progress(env_steps: int, m: dict) -> None:
        rec = {
            "wall_s": time.perf_counter() - t0,
            "env_steps": int(env_steps),
            "low_level_steps": int(env_steps * steps_per_primitive),
            "success_rate": m.get("episode/success_rate"),
            "reward": m.get("episode/reward"),
            "eval_success_rate": m.get("eval/success_rate"),
        }
        curve.append(rec)
        if on_progress is not None:
            on_progress(task, curve)
        print(
            f"[{task}] {rec['wall_s']:7.1f}s steps={env_steps} success={rec['success_rate']} "
            f"reward={rec['reward']} eval={rec['eval_success_rate']}",
            flush=True,
        )

    res = train(env, cfg, progress_fn=progress)
    final = {k: v for k, v in res.metrics.items() if k.startswith("eval/")}
    if export:
        from genjax.export import export_policy

        raps_meta = {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(raps).items()
        }
        export_policy(
            os.path.join(export, task),
            res.params[1],
            res.params[0],
            res.networks.config,
            env.observation_size,
            env.action_size,
            metadata={"env": task, "env_overrides": preset["env"], "raps": raps_meta},
            platforms=("cpu",),
        )
    return {
        "task": task,
        "num_envs": cfg.num_envs,
        "updates": cfg.updates_total(),
        "gamma": cfg.gamma,
        "raps": dataclasses.asdict(raps),
        "curve": curve,
        "final_eval": final,
        "train_wall_s": time.perf_counter() - t0,
        "device": str(jax.devices()[0]),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--small", action="store_true", help="the CPU preset (64 worlds)")
    p.add_argument("--tasks", default="raps_lift,raps_door")
    p.add_argument("--num-envs", type=int, default=0)
    p.add_argument("--updates", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--seconds-per-task",
        type=float,
        default=0.0,
        help="wall-clock budget per task (PPO max_seconds, compile included); 0 = none",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="override a preset field; SECTION is env, raps or ppo (e.g. "
        "ppo.network.init_log_std=-1; the primitive choice's own: ppo.network.head_init_log_std, "
        "ppo.head_entropy_coef); repeatable",
    )
    p.add_argument("--export", default=None, help="export the final policies under this dir")
    p.add_argument("--json", default=None, help="write results here (atomically)")
    a = p.parse_args(argv)
    from envs_mjx.core.config import ConfigError
    from experiments.raps import EXPERIMENTS

    sets: dict[str, dict[str, str]] = {}
    for item in a.set:
        key, eq, value = item.partition("=")
        section, _, name = key.partition(".")
        if not eq or not name or section not in ("env", "raps", "ppo"):
            raise ConfigError(f"--set: expected SECTION.FIELD=VALUE (env|raps|ppo), got {item!r}")
        sets.setdefault(section, {})[name] = value

    preset_name = "small" if a.small else "full"
    out = {"benchmark": "raps_mjx", "preset": preset_name, "sets": a.set, "tasks": []}

    def write(partial: dict | None = None) -> None:
        if not a.json:
            return
        doc = dict(out, tasks=out["tasks"] + ([partial] if partial else []))
        write_json(a.json, doc)

    for task in a.tasks.split(","):
        preset = EXPERIMENTS[task].presets()[preset_name]
        out["tasks"].append(
            run_task(
                task,
                preset,
                a.num_envs or None,
                a.updates or None,
                a.export,
                a.seed,
                a.seconds_per_task,
                on_progress=lambda t, c: write({"task": t, "partial": True, "curve": c}),
                sets=sets,
            )
        )
        write()
    return 0


if __name__ == "__main__":
    sys.exit(main())
