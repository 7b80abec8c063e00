"""`genjax train-mp` and `genjax mp-eval` (registered in `genjax.cli.PLUGINS`).

genjax train-mp --data DIR --out DIR [--resume] [--steps N] [--small]
                [--train.FIELD V ...] [--model.FIELD V ...]
genjax mp-eval --problems FILE.json --planner neural-mp:CKPT|neural-mp-base:CKPT|ompl:NAME
               --budget SECONDS --out REPORT.json [--limit N] [--eval.FIELD V] [--tto.FIELD V]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

from envs_mjx.core.config import ConfigError, apply_overrides, help_lines, to_dict
from genjax.atomic import write_json


def _split(
    argv: list[str], prefixes: tuple[str, ...]
) -> tuple[list[str], dict[str, dict[str, str]]]:
    rest, over = [], {p: {} for p in prefixes}
    i = 0
    while i < len(argv):
        a = argv[i]
        for p in prefixes:
            flag = f"--{p}."
            if a.startswith(flag):
                body = a[len(flag) :]
                if "=" in body:
                    k, v = body.split("=", 1)
                else:
                    if i + 1 >= len(argv):
                        raise SystemExit(f"error: {a}: missing value")
                    k, v = body, argv[i + 1]
                    i += 1
                over[p][k.replace("-", "_")] = v
                break
        else:
            rest.append(a)
        i += 1
    return rest, over


def _fields(title: str, cls: type, prefix: str) -> str:
    lines = [f"{title}:"]
    for name, doc, default in help_lines(cls):
        lines.append(f"  --{prefix}.{name:<24} {doc} (default: {default})")
    return "\n".join(lines)


class _Logger:
    """metrics.jsonl (appended, kept on --resume) + TensorBoard scalars + one stderr line."""

    def __init__(self, out: str, resume: bool):
        self.path = os.path.join(out, "metrics.jsonl")
        if not resume and os.path.exists(self.path):
            os.remove(self.path)
        try:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(os.path.join(out, "tensorboard"))
        except Exception:  # noqa: BLE001 - TensorBoard is optional at run time
            self.tb = None
        self.t0 = time.time()

    def __call__(self, step: int, metrics: dict[str, float]) -> None:
        rec = {"step": int(step), "wall_s": round(time.time() - self.t0, 2), **metrics}
        with open(self.path, "a") as f:
            f.write(json.dumps(rec) + "\n")
        if self.tb is not None:
            for k, v in metrics.items():
                self.tb.add_scalar(k, v, step)
            self.tb.flush()
        shown = " ".join(
            f"{k.split('/')[-1]}={v:.4g}"
            for k, v in metrics.items()
            if k in ("train/nll", "eval/nll", "time/samples_per_s")
        )
        print(f"[train-mp] step {step} {shown}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def train_main(argv: list[str]) -> int:
    from genjax.neural_mp.model import PolicyConfig, small_config
    from genjax.neural_mp.train import TrainConfig

    argv, over = _split(list(argv), ("train", "model"))
    p = argparse.ArgumentParser(
        prog="genjax train-mp",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Train the Neural MP policy (GMM NLL) on generated expert shards.",
    )
    p.add_argument("--data", required=False, help="shard directory of `genjax datagen neural-mp`")
    p.add_argument(
        "--out",
        required=False,
        help="run directory (config.json, checkpoints/, metrics.jsonl, tensorboard/, export/)",
    )
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoints")
    p.add_argument("--steps", type=int, default=None, help="gradient steps (= --train.num_steps)")
    p.add_argument("--small", action="store_true", help="tiny widths and clouds (CPU smoke runs)")
    p.add_argument("--no-export", action="store_true", help="skip OUT/export")
    if "-h" in argv or "--help" in argv:
        p.epilog = (
            _fields("training config", TrainConfig, "train")
            + "\n\n"
            + _fields("model config", PolicyConfig, "model")
        )
        p.print_help()
        return 0
    args = p.parse_args(argv)
    if not args.data or not args.out:
        print("genjax train-mp: error: --data and --out are required", file=sys.stderr)
        return 2
    try:
        model = apply_overrides(small_config() if args.small else PolicyConfig(), over["model"])
        train_over = dict(over["train"])
        if args.steps is not None:
            train_over["num_steps"] = args.steps
        cfg = apply_overrides(TrainConfig(model=model), train_over)
        return _train(args, cfg)
    except (ConfigError, FileNotFoundError) as e:
        print(f"genjax train-mp: error: {e}", file=sys.stderr)
        return 2


def _train(args, cfg) -> int:
    import jax

    from genjax.neural_mp.export import export_policy, load_policy
    from genjax.neural_mp.train import ShardSource, train

    os.makedirs(args.out, exist_ok=True)
    cfg_path = os.path.join(args.out, "config.json")
    record = {
        "train": to_dict(cfg),
        "data": os.path.abspath(args.data),
        "backend": jax.default_backend(),
    }
    if args.resume and os.path.exists(cfg_path):
        with open(cfg_path) as f:
            old = json.load(f)["train"]
        new = json.loads(json.dumps(record["train"]))
        for k, v in new.items():
            if (
                k not in ("num_steps", "max_seconds", "eval_every", "log_every", "checkpoint_every")
                and old.get(k, v) != v
            ):
                raise ConfigError(f"{k}: differs from the run being resumed in {args.out}")
    write_json(cfg_path, record)
    source = ShardSource.from_directory(args.data)
    print(
        f"[train-mp] {source.num_shards} shards, {cfg.num_steps} steps, batch {cfg.batch_size}, "
        f"backend {jax.default_backend()}, out {args.out}",
        file=sys.stderr,
        flush=True,
    )
    best_dir = os.path.join(args.out, "best")
    best = _resumed_best(best_dir, source.num_shards) if args.resume else None

    def keep_best(step, params, nll):  # weights only: a full export lowers the step (slow)
        meta = {"step": step, "eval/nll": nll, "num_shards": source.num_shards}
        export_policy(best_dir, params, cfg.model, cfg.robot_points, meta, with_step=False)

    log = _Logger(args.out, args.resume)
    try:
        result = train(
            cfg,
            source,
            progress_fn=log,
            resume=args.resume,
            checkpoint_dir=os.path.abspath(os.path.join(args.out, "checkpoints")),
            best_fn=keep_best if cfg.export_best else None,
            best=best,
        )
    finally:
        log.close()
    best = result.best if cfg.export_best and os.path.isdir(best_dir) else None
    write_json(os.path.join(args.out, "eval.json"), {**result.metrics, "best": best})
    if not args.no_export:
        last = {"train": to_dict(cfg), "steps": result.metrics["step"]}
        if best is None:
            params, meta = result.params, {**last, "selected": "last"}
        else:
            params = load_policy(best_dir)[0]
            meta = {**last, "steps": best["step"], "selected": "best held-out NLL",
                    "eval/nll": best["eval/nll"], "last_step": result.metrics["step"]}  # fmt: skip
            export_policy(
                os.path.join(args.out, "export_last"),
                result.params,
                cfg.model,
                cfg.robot_points,
                metadata={**last, "selected": "last"},
            )
        path = export_policy(
            os.path.join(args.out, "export"), params, cfg.model, cfg.robot_points, metadata=meta
        )
        print(
            f"[train-mp] exported policy ({meta['selected']}, step {meta['steps']}) to {path}",
            file=sys.stderr,
            flush=True,
        )
    return 0


def _resumed_best(best_dir: str, num_shards: int) -> dict | None:
    """The best evaluation kept by the run being resumed, if it scored the same held-out set
    (the held-out batches come from the data: a grown dataset restarts the selection)."""
    path = os.path.join(best_dir, "policy.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        meta = json.load(f).get("metadata", {})
    if meta.get("num_shards") != num_shards:
        print(
            f"[train-mp] the data has {num_shards} shards, the kept best policy was scored on "
            f"{meta.get('num_shards')}: the best held-out selection restarts",
            file=sys.stderr,
            flush=True,
        )
        return None
    return {"step": int(meta["step"]), "eval/nll": float(meta["eval/nll"])}


def _parse_shard(text: str) -> tuple[int, int]:
    try:
        k, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise ConfigError(f"shard: expected K/N (e.g. 0/4), got {text!r}") from None
    if not 0 <= k < n:
        raise ConfigError(f"shard: need 0 <= K < N, got {text!r}")
    return k, n


def _resumable(out: str, planner: str, budget: float) -> list[dict]:
    """The per-problem results of an earlier report at `out` (none when it is absent)."""
    if not os.path.exists(out):
        return []
    try:
        with open(out) as f:
            old = json.load(f)
    except (OSError, ValueError) as e:
        raise ConfigError(f"out: cannot resume from {out}: {e}") from None
    if old.get("planner") != planner or old.get("budget_s") != budget:
        raise ConfigError(
            f"out: {out} holds planner {old.get('planner')!r} at budget {old.get('budget_s')} s, "
            f"not {planner!r} at {budget} s"
        )
    return list(old.get("problems", []))


def eval_main(argv: list[str]) -> int:
    from genjax.neural_mp.evaluate import EvalConfig
    from genjax.neural_mp.rollout import TTOConfig

    argv, over = _split(list(argv), ("eval", "tto"))
    p = argparse.ArgumentParser(
        prog="genjax mp-eval",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Evaluate a motion planner on problem-JSON problems (M-piNets success).",
    )
    p.add_argument("--problems", required=False, help="problem JSON file")
    p.add_argument(
        "--planner", required=False, help="neural-mp:CKPT | neural-mp-base:CKPT | ompl:NAME"
    )
    p.add_argument("--budget", type=float, default=10.0, help="planning budget per problem (s)")
    p.add_argument(
        "--out", required=False, help="report JSON (rewritten atomically after every problem)"
    )
    p.add_argument("--limit", type=int, default=None, help="evaluate the first N problems only")
    p.add_argument(
        "--shard",
        default=None,
        help="K/N: evaluate every N-th problem from the K-th (0-based; after --limit), so "
        "N processes share a problem file",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="keep the results already in --out (same planner and budget) and evaluate the rest",
    )
    if "-h" in argv or "--help" in argv:
        p.epilog = (
            _fields("evaluation config", EvalConfig, "eval")
            + "\n\n"
            + _fields("TTO config", TTOConfig, "tto")
        )
        p.print_help()
        return 0
    args = p.parse_args(argv)
    if not (args.problems and args.planner and args.out):
        print(
            "genjax mp-eval: error: --problems, --planner and --out are required", file=sys.stderr
        )
        return 2
    try:
        from envs_mjx.assets.scenes.problems import load_problems
        from genjax.neural_mp.evaluate import make_planner, run_evaluation

        if args.budget <= 0:
            raise ConfigError(f"budget: must be > 0, got {args.budget}")
        cfg = apply_overrides(EvalConfig(), over["eval"])
        tto = apply_overrides(TTOConfig(), over["tto"])
        problems = load_problems(args.problems)[: args.limit]
        if args.shard is not None:
            k, n = _parse_shard(args.shard)
            problems = problems[k::n]
        done = _resumable(args.out, args.planner, args.budget) if args.resume else []
        base_dir = os.path.dirname(os.path.abspath(args.problems))
        planner = make_planner(args.planner, cfg, base_dir, tto)
    except (ConfigError, ValueError, FileNotFoundError) as e:
        print(f"genjax mp-eval: error: {e}", file=sys.stderr)
        return 2

    def progress(i, r):
        print(
            f"[mp-eval] {i + 1}/{len(problems)} {r['name']}: success={r['success']} "
            f"collision={r['collision']} t={r['planning_time_s']:.3f}s",
            file=sys.stderr,
            flush=True,
        )

    report = run_evaluation(
        problems, planner, args.budget, cfg, args.out, args.planner, base_dir, progress, done
    )
    report["tto"] = dataclasses.asdict(tto)
    write_json(args.out, report, indent=1)
    a = report["aggregate"]
    print(
        json.dumps(
            {
                k: a[k]
                for k in ("num_problems", "success_rate", "collision_rate", "mean_planning_time_s")
                if k in a
            }
        ),
        flush=True,
    )
    return 0


__all__ = ["eval_main", "train_main"]
