"""The `genjax` command line: train, export and benchmark.

    genjax train pick [--preset quick|full] --out DIR [--resume] [--num-envs N] [--impl jax|warp]
                      [--env.FIELD VALUE ...] [--ppo.FIELD VALUE ...]
    genjax export RUN_DIR --out DIR
    genjax bench env pick --num-envs N --steps K [--json OUT] [--env.FIELD VALUE ...]
    genjax datagen neural-mp ...   genjax train-mp ...   genjax mp-eval ...
    genjax distill SKILL ...       genjax replay ...     genjax peers ...   genjax psl ...

Every `--env.*` / `--ppo.*` flag is a field of the env config or of `PPOConfig`; `genjax
train pick --help` lists them with their docs. A bad value fails with one line naming the
field.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

from genjax import atomic
from genjax.runs import env_record_with_grasps, record_run_grasps, with_predated, with_run_grasps


def _split_field_flags(
    argv: list[str], groups: tuple[str, ...] = ("env", "ppo")
) -> tuple[Any, ...]:
    """Pulls `--G.X V` / `--G.X=V` out of argv for each G in `groups`: (rest, {X: V} per group)."""
    rest, over = [], [{} for _ in groups]
    i = 0
    while i < len(argv):
        a = argv[i]
        for prefix, dst in zip([f"--{g}." for g in groups], over, strict=True):
            if a.startswith(prefix):
                body = a[len(prefix) :]
                if "=" in body:
                    k, v = body.split("=", 1)
                else:
                    if i + 1 >= len(argv):
                        raise SystemExit(f"error: {a}: missing value")
                    k, v = body, argv[i + 1]
                    i += 1
                dst[k.replace("-", "_")] = v
                break
        else:
            rest.append(a)
        i += 1
    return (rest, *over)


def _fields_help(title: str, cls: type, prefix: str) -> str:
    from envs_mjx.core.config import help_lines

    lines = [f"{title}:"]
    for name, doc, default in help_lines(cls):
        lines.append(f"  --{prefix}.{name:<26} {doc} (default: {default})")
    return "\n".join(lines)


def _has_gpu() -> bool:
    import jax

    return jax.default_backend() in ("gpu", "cuda", "rocm")


class _RunLogger:
    """metrics.jsonl + TensorBoard + tqdm progress bar + curve.png for one run."""

    def __init__(self, out: str, total_steps: int, resume: bool):
        from tqdm import tqdm

        self.out = out
        self.path = os.path.join(out, "metrics.jsonl")
        if not resume and os.path.exists(self.path):
            os.remove(self.path)
        self.records: list[dict] = []
        if resume and os.path.exists(self.path):
            with open(self.path) as f:
                self.records = [json.loads(line) for line in f if line.strip()]
        try:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(os.path.join(out, "tensorboard"))
        except Exception:  # noqa: BLE001 - TensorBoard is optional at run time
            self.tb = None
        self.bar = tqdm(
            total=total_steps,
            unit="step",
            unit_scale=True,
            dynamic_ncols=True,
            file=sys.stderr,
            mininterval=1.0,
        )
        self.t0 = time.time()

    def __call__(self, env_steps: int, metrics: dict[str, float]) -> None:
        rec = {"env_steps": int(env_steps), "wall_s": round(time.time() - self.t0, 2)}
        rec.update({k: float(v) for k, v in metrics.items()})
        self.records.append(rec)
        with open(self.path, "a") as f:
            f.write(json.dumps(rec) + "\n")
        if self.tb is not None:
            for k, v in rec.items():
                if k != "env_steps":
                    self.tb.add_scalar(k, v, env_steps)
            self.tb.flush()
        self.bar.n = min(int(env_steps), self.bar.total)
        post = {}
        for k in ("episode/success_rate", "episode/reward", "eval/success_rate", "time/sps"):
            if k in rec:
                post[k.split("/")[-1]] = f"{rec[k]:.3g}"
        self.bar.set_postfix(post, refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()
        if self.tb is not None:
            self.tb.close()
        plot_curve(self.records, os.path.join(self.out, "curve.png"))


def plot_curve(records: list[dict], path: str) -> None:
    """Success rate and episode return against env steps (PNG, written atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    steps = [r["env_steps"] for r in records]
    for ax, keys, title in (
        (axes[0], ("episode/success_rate", "eval/success_rate"), "success"),
        (axes[1], ("episode/reward", "eval/episode_reward"), "episode return"),
    ):
        for k in keys:
            pts = [(s, r[k]) for s, r in zip(steps, records, strict=True) if k in r]
            if pts:
                ax.plot(
                    *zip(*pts, strict=True), marker="." if k.startswith("eval") else None, label=k
                )
        ax.set_xlabel("env steps")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)


def eval_base_env(env, env_cfg, resume: bool, backend: str):
    """The task PPO's evaluator runs on (None: `env` itself). A fallback for a warp whose
    stream registration `envs_mjx.core.warp_streams` could not reference count (or
    `GENJAX_WARP_STREAM_REFCOUNT=0`): a resumed grasp_handle / open / close run on MuJoCo
    Warp on a GPU with `warp_graph_mode` 'auto' then evaluates without CUDA graphs ('none')
    and keeps them for training. Without the counts every resumed grasp_handle run under
    Warp's graphs crashed at its first evaluation ("Warp error: unknown stream", 6 of 6,
    H200), and a fresh one at its update-50 evaluation; a run without graphs evaluated but
    trained ~16x slower (`benchmarks/results/2026-12-20_warp_resume_h200.json`,
    `2026-12-22_warp_resume_refcount_h200.json`). With the counts (the default) resumed runs
    evaluated under the graphs, so this returns None."""
    from envs_mjx.core import warp_streams
    from envs_mjx.skills.grasp_handle import ArticulatedSkillConfig

    if not (
        resume
        and backend == "gpu"
        and isinstance(env_cfg, ArticulatedSkillConfig)
        and env_cfg.impl == "warp"
        and env_cfg.warp_graph_mode == "auto"
    ) or warp_streams.active():
        return None
    from envs_mjx.core.backend import with_warp_graph_mode

    print(
        "[genjax] resumed MuJoCo Warp run without reference-counted streams: evaluating "
        "without CUDA graphs (warp_graph_mode none; training keeps them; pass "
        "--env.warp_graph_mode to choose)",
        flush=True,
    )
    return with_warp_graph_mode(env, "none")


#: Per-invocation budgets and reporting, and how MuJoCo Warp launches its kernels (not the
#: physics): a resumed run may change these (and only these).
RESUME_MAY_DIFFER = frozenset({"num_updates", "eval_every", "checkpoint_every",
                               "updates_per_call", "max_seconds", "num_eval_episodes",
                               "keep_best", "warp_graph_mode", "early_stop_patience"})  # fmt: skip


def early_stop_summary(metrics: dict, patience: int) -> tuple[dict, str] | None:
    """({update, best_update} for eval.json, a log line) when `train` stopped early (its
    last metrics carry `early_stop/best_update`), else None."""
    if "early_stop/best_update" not in metrics:
        return None
    update, best = int(metrics["update"]), int(metrics["early_stop/best_update"])
    line = (f"[genjax] early stop at update {update}: no better held-out evaluation in the "
            f"{patience} updates since update {best}")  # fmt: skip
    return {"update": update, "best_update": best}, line


def check_resume(record: dict, old: dict, out: str) -> None:
    """Raises ConfigError naming the first env/PPO field of `record` (this invocation's
    config) that differs from `old` (the config.json of the run being resumed in `out`),
    other than `RESUME_MAY_DIFFER`."""
    from envs_mjx.core.config import ConfigError

    def as_json(v):  # a tuple field reads back from config.json as a list
        return json.loads(json.dumps(v))

    from genjax.runs import PREDATED

    for part in ("env", "ppo"):
        for k, v in record[part].items():
            if k in RESUME_MAY_DIFFER:
                continue
            # a field the old run predates (absent from its config.json) holds its default
            # then, or for a `PREDATED` one, its value before it existed
            was = PREDATED.get(k, v) if part == "env" else v
            if as_json(v) != as_json(old.get(part, {}).get(k, was)):
                raise ConfigError(f"{k}: differs from the run being resumed in {out}")


def cmd_train(argv: list[str]) -> int:
    # MuJoCo Warp (pick's full preset) allocates GPU memory beside JAX: JAX must not take 75%
    # of it up front. Read when JAX creates its GPU client, i.e. after this line.
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    from envs_mjx.core.config import ConfigError

    argv, env_over, ppo_over = _split_field_flags(argv)
    p = argparse.ArgumentParser(
        prog="genjax train",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Train a ManipGen skill expert with PPO on batched MJX worlds.",
    )
    p.add_argument("skill", help="skill to train (registered env), e.g. pick")
    p.add_argument(
        "--preset",
        choices=("quick", "full"),
        default=None,
        help="experiment preset; default: full on a GPU, quick on CPU",
    )
    p.add_argument("--out", required=False, default=None, help="run directory")
    p.add_argument("--resume", action="store_true", help="continue from DIR/checkpoints")
    p.add_argument(
        "--num-envs", type=int, default=None, help="parallel worlds (overrides the preset)"
    )
    p.add_argument("--impl", choices=("jax", "warp"), default=None, help="physics backend")
    p.add_argument("--updates", type=int, default=None, help="PPO updates (overrides the preset)")
    p.add_argument("--seed", type=int, default=None, help="PRNG seed")
    p.add_argument("--no-export", action="store_true", help="skip writing DIR/export at the end")
    if "-h" in argv or "--help" in argv:
        import envs_mjx
        from genjax.rl.ppo import PPOConfig

        skill = next((a for a in argv if not a.startswith("-")), "pick")
        try:
            env_cls = type(envs_mjx.default_config(skill))
        except ConfigError:
            env_cls = type(envs_mjx.default_config("pick"))
        p.epilog = (
            _fields_help(f"env config ({skill})", env_cls, "env")
            + "\n\n"
            + _fields_help("PPO config", PPOConfig, "ppo")
        )
        p.print_help()
        return 0
    args = p.parse_args(argv)
    if args.out is None:
        args.out = os.path.join("runs", args.skill)
    try:
        return _train(args, env_over, ppo_over)
    except ConfigError as e:
        print(f"genjax train: error: {e}", file=sys.stderr)
        return 2


def _train(args, env_over: dict, ppo_over: dict) -> int:
    import jax
    import numpy as np

    import envs_mjx
    from envs_mjx.core.config import ConfigError, apply_overrides, to_dict
    from experiments.manipgen import SKILLS
    from experiments.psl import EXPERIMENTS as PSL
    from genjax.rl.ppo import PPOConfig, evaluate, train

    SKILLS = {**SKILLS, **PSL}  # PSL tasks train with the same PPO loop

    if args.skill not in SKILLS:
        raise ConfigError(f"skill: no experiment for {args.skill!r} (have: {sorted(SKILLS)})")
    preset = args.preset or ("full" if _has_gpu() else "quick")
    exp = SKILLS[args.skill].presets()[preset]
    env_kw = {**exp["env"], **env_over}
    ppo_kw = {**exp["ppo"], **ppo_over}
    if args.impl:
        env_kw["impl"] = args.impl
    if args.num_envs:
        ppo_kw["num_envs"] = args.num_envs
        ppo_kw["minibatch_size"] = min(
            int(ppo_kw.get("minibatch_size", 16384)),
            args.num_envs * int(ppo_kw.get("unroll_length", 32)),
        )
    if args.updates:
        ppo_kw["num_updates"] = args.updates
    if args.seed is not None:
        ppo_kw["seed"] = args.seed
    env_cfg = apply_overrides(envs_mjx.default_config(args.skill), env_kw)
    ppo_cfg = apply_overrides(PPOConfig(), ppo_kw)

    os.makedirs(args.out, exist_ok=True)
    cfg_path = os.path.join(args.out, "config.json")
    record = {
        "skill": args.skill,
        "preset": preset,
        "env": to_dict(env_cfg),
        "ppo": to_dict(ppo_cfg),
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
    }
    if args.resume and os.path.exists(cfg_path):
        with open(cfg_path) as f:
            check_resume(record, json.load(f), args.out)
    atomic.write_json(cfg_path, record)

    print(
        f"[genjax] training {args.skill} preset={preset} envs={ppo_cfg.num_envs} "
        f"updates={ppo_cfg.updates_total()} backend={jax.default_backend()} out={args.out}",
        flush=True,
    )
    # The pre-grasps this run keeps (`genjax.runs`): a resumed run, an export and a teacher
    # rebuilt elsewhere use the same ones (another backend's grasp check keeps a few others)
    if args.resume:
        env_cfg = with_run_grasps(args.out, env_cfg)
    env = envs_mjx.make(args.skill, config=env_cfg)
    record_run_grasps(args.out, env, args.resume, jax.default_backend())
    total = (
        ppo_cfg.updates_total() * ppo_cfg.num_envs * ppo_cfg.unroll_length * ppo_cfg.action_repeat
    )
    log = _RunLogger(args.out, total, args.resume)
    t0 = time.time()
    try:
        rand = env.randomization_fn() if hasattr(env, "randomization_fn") else None
        result = train(
            env,
            ppo_cfg,
            progress_fn=log,
            checkpoint_dir=os.path.abspath(os.path.join(args.out, "checkpoints")),
            resume=args.resume,
            randomization_fn=rand,
            eval_base_env=eval_base_env(env, env_cfg, args.resume, jax.default_backend()),
        )
    finally:
        log.close()
    train_s = time.time() - t0

    # Final evaluation on held-out initial states (reset keys no training reset used): the
    # trainer's own end-of-run evaluation when it ran one, else a separate pass.
    n_eval = ppo_cfg.num_eval_episodes
    ev = {k: v for k, v in result.metrics.items() if k.startswith("eval/")}
    if not ev:
        n_eval = 16
        eval_env = envs_mjx.wrap_for_training(env)
        policy = result.make_policy(result.params, True)
        ev = evaluate(eval_env, policy, n_eval, jax.random.PRNGKey(10_000 + ppo_cfg.seed))
    ev = {k: float(np.asarray(v)) for k, v in ev.items()}
    # steps actually run (a wall-clock budget can stop before the planned `total`)
    done = log.records[-1]["env_steps"] if log.records else 0
    summary = {"train_wall_s": round(train_s, 1), "env_steps": done, "policy": "last", **ev}
    stopped = early_stop_summary(result.metrics, ppo_cfg.early_stop_patience)
    if stopped is not None:
        summary["early_stop"], line = stopped
        print(line, flush=True)
    print(
        f"[genjax] final evaluation over {n_eval} held-out episodes: "
        f"success_rate={ev.get('eval/success_rate', float('nan')):.3f} "
        f"return={ev.get('eval/episode_reward', float('nan')):.2f} ({train_s:.0f} s training)",
        flush=True,
    )
    if result.best_metrics is not None:  # keep_best: the exported policy is an earlier one
        b = result.best_metrics
        summary.update(policy="best", policy_env_steps=b["env_steps"])
        summary.update({k: float(v) for k, v in b.items() if k.startswith("eval/")})
        summary.update({"last/" + k: v for k, v in ev.items()})
        summary.update({k: float(v) for k, v in b.items() if k.startswith("rescored/")})
        print(
            f"[genjax] exporting the best evaluation's policy ({b['env_steps']:.0f} steps): "
            f"success_rate={b.get('eval/success_rate', float('nan')):.3f}, "
            f"{b.get('rescored/eval/success_rate', float('nan')):.3f} on fresh held-out "
            "episodes",
            flush=True,
        )
    atomic.write_json(os.path.join(args.out, "eval.json"), summary)
    if not args.no_export:
        _export(args.out, os.path.join(args.out, "export"), result=result, env=env)
    return 0


def _export(run_dir: str, out: str, result=None, env=None, best: bool = False) -> str:
    from genjax.export import export_policy

    with open(os.path.join(run_dir, "config.json")) as f:
        record = json.load(f)
    if result is None:
        import envs_mjx
        from envs_mjx.core.config import from_dict
        from genjax.rl.ppo import PPOConfig
        from genjax.rl.ppo.train import restore_policy

        cfg_type = type(envs_mjx.default_config(record["skill"]))
        record["env"] = with_predated(record["env"], cfg_type)
        env_cfg = with_run_grasps(run_dir, from_dict(cfg_type, record["env"]))
        ppo_cfg = from_dict(PPOConfig, record["ppo"])
        env = envs_mjx.make(record["skill"], config=env_cfg)
        result = restore_policy(
            os.path.abspath(os.path.join(run_dir, "checkpoints")), env, ppo_cfg, best=best
        )
    obs_stats, policy_vars = result.params
    which = {"policy": "last", "update": result.metrics.get("update")}
    if result.best_metrics is not None:
        which = {"policy": "best", "update": result.best_metrics.get("update")}
        which["eval_success_rate"] = result.best_metrics.get("eval/success_rate")
    path = export_policy(
        out,
        policy_vars,
        obs_stats,
        result.networks.config,
        int(env.observation_size),
        int(env.action_size),
        metadata={
            "skill": record["skill"],
            # with the pre-grasps the policy trained on: a rebuild elsewhere uses them
            "env_config": env_record_with_grasps(record["env"], env),
            "preset": record.get("preset"),
            **which,
        },
    )
    print(f"[genjax] exported policy to {path}", flush=True)
    return path


def cmd_export(argv: list[str]) -> int:
    from envs_mjx.core.config import ConfigError

    p = argparse.ArgumentParser(
        prog="genjax export",
        description="Export a trained run's policy (jax.export + safetensors + JSON).",
    )
    p.add_argument("run_dir", help="a `genjax train` output directory")
    p.add_argument("--out", required=True, help="export directory")
    p.add_argument(
        "--best",
        action="store_true",
        help="the best held-out evaluation's policy (checkpointed by keep_best runs), "
        "not the newest checkpoint's",
    )
    args = p.parse_args(argv)
    if not os.path.exists(os.path.join(args.run_dir, "config.json")):
        print(f"genjax export: error: run_dir: no config.json in {args.run_dir}", file=sys.stderr)
        return 2
    try:
        _export(args.run_dir, args.out, best=args.best)
    except (ConfigError, FileNotFoundError) as e:
        print(f"genjax export: error: {e}", file=sys.stderr)
        return 2
    return 0


def cmd_bench(argv: list[str]) -> int:
    from envs_mjx.core.config import ConfigError

    argv, env_over, _ = _split_field_flags(argv)
    p = argparse.ArgumentParser(prog="genjax bench", description="Throughput benchmarks.")
    p.add_argument("what", choices=("env",), help="what to benchmark")
    p.add_argument("name", help="registered env, e.g. pick")
    p.add_argument(
        "--num-envs", default="1024", help="parallel worlds; a comma list runs several sizes"
    )
    p.add_argument("--steps", type=int, default=100, help="env steps per timed scan")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats (best is reported)")
    p.add_argument("--json", default=None, help="write the result here (atomically)")
    args = p.parse_args(argv)
    import envs_mjx
    from genjax.bench import bench_env, write_json

    try:
        sizes = [int(v) for v in str(args.num_envs).split(",") if v.strip()]
    except ValueError:
        print(
            f"genjax bench: error: num_envs: expected integers, got {args.num_envs!r}",
            file=sys.stderr,
        )
        return 2
    t0 = time.perf_counter()
    try:
        env = envs_mjx.make(args.name, **env_over)
    except ConfigError as e:
        print(f"genjax bench: error: {e}", file=sys.stderr)
        return 2
    build_s = time.perf_counter() - t0
    results = []
    for n in sizes:
        res = bench_env(args.name, n, args.steps, args.repeats, env=env)
        res["overrides"] = dict(env_over)
        res["build_s"] = round(build_s, 2)
        results.append(res)
        print(json.dumps(res), flush=True)
        if args.json:  # rewritten after every size: partial results survive a lost machine
            write_json(results[0] if len(sizes) == 1 else {"results": results}, args.json)
    return 0


# Sub-commands that live with their subsystem: "module:function", imported only when used.
# Each function takes `argv: list[str]` (the words after the sub-command) and returns an exit
# code. A module listed here but not importable is reported, not hidden.
PLUGINS: dict[str, str] = {
    "datagen": "genjax.datagen.cli:main",
    "train-mp": "genjax.neural_mp.cli:train_main",
    "mp-eval": "genjax.neural_mp.cli:eval_main",
    "distill": "genjax.imitation.cli:main",
    "replay": "genjax.deploy.cli:replay_main",
    "peers": "genjax.deploy.cli:peers_main",
    "psl": "genjax.deploy.cli:psl_main",
}


def _plugin(name: str):
    import importlib

    mod, fn = PLUGINS[name].split(":")
    return getattr(importlib.import_module(mod), fn)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    cmds = {"train": cmd_train, "export": cmd_export, "bench": cmd_bench}
    if argv and argv[0] in PLUGINS:
        return _plugin(argv[0])(argv[1:])
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in cmds:
        print(__doc__.strip())
        return 0 if (not argv or argv[0] in ("-h", "--help")) else 2
    return cmds[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main())
