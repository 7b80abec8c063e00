"""`genjax datagen`: dataset generators.

    genjax datagen neural-mp --num-trajectories N --out DIR --workers W --seed S
                             [--ray-address ADDR] [--planner NAME] [--budget SECONDS]
                             [--shard-size K] [--FIELD VALUE ...]
    genjax datagen neural-mp-problems --num-problems N --out FILE.json --seed S
                             [--workers W] [--exclude-dataset DIR] [--FIELD VALUE ...]

Every flag is a field of `genjax.datagen.neural_mp.DatagenConfig` (`--help` lists them with
their docs); a bad value fails with one line naming the field. Re-running with the same
--out resumes the job. `neural-mp-problems` draws an evaluation set for `genjax mp-eval`
the same way the dataset draws its problems (no planning); a seed other than the training
dataset's gives held-out scenes (`--exclude-dataset` refuses the dataset's own seed).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import typing


def _parser() -> argparse.ArgumentParser:
    from envs_mjx.core.config import help_lines
    from genjax.datagen.neural_mp import DatagenConfig

    p = argparse.ArgumentParser(
        prog="genjax datagen neural-mp",
        description="Generate Neural MP expert trajectories (scenes, OMPL plans, smoothing, "
        "relabel + reverse, point clouds) into resumable HDF5 shards.",
    )
    hints = typing.get_type_hints(DatagenConfig)
    for name, doc, default in help_lines(DatagenConfig):
        flag = "--" + name.replace("_", "-")
        if hints[name] is bool:
            p.add_argument(
                flag,
                default=None,
                metavar="BOOL",
                help=f"{doc} (default: {default})".replace("%", "%%"),
            )
        else:
            p.add_argument(
                flag, default=None, help=f"{doc} (default: {default})".replace("%", "%%")
            )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def neural_mp_main(argv: list[str]) -> int:
    from envs_mjx.core.config import ConfigError, apply_overrides
    from genjax.datagen.neural_mp import DatagenConfig, generate

    args = _parser().parse_args(argv)
    over = {k: v for k, v in vars(args).items() if v is not None and k != "quiet"}
    try:
        cfg = apply_overrides(DatagenConfig(), over)
    except ConfigError as e:
        print(f"genjax datagen neural-mp: error: {e}", file=sys.stderr)
        return 2
    print(
        f"[genjax] datagen neural-mp -> {cfg.out}: {json.dumps(dataclasses.asdict(cfg))}",
        flush=True,
    )
    try:
        summary = generate(cfg, progress=not args.quiet)
    except ValueError as e:  # e.g. resuming a dataset made with another config
        print(f"genjax datagen neural-mp: error: {e}", file=sys.stderr)
        return 2
    print(
        "[genjax] "
        + json.dumps({k: (round(v, 2) if isinstance(v, float) else v) for k, v in summary.items()}),
        flush=True,
    )
    return 0


_PROBLEM_FIELDS = (
    "seed",
    "problems_per_scene",
    "tight_space_ratio",
    "in_hand_ratio",
    "problem_tries",
    "scene_tries",
    "max_units",
)


def neural_mp_problems_main(argv: list[str]) -> int:
    from envs_mjx.core.config import ConfigError, apply_overrides, help_lines
    from genjax.datagen.neural_mp import DatagenConfig, generate_problems
    from genjax.datagen.shards import read_manifest

    p = argparse.ArgumentParser(
        prog="genjax datagen neural-mp-problems",
        description="Draw a problem-JSON evaluation set (held out with a seed other than "
        "the training dataset's) for `genjax mp-eval`.",
    )
    p.add_argument("--num-problems", type=int, required=True, help="problems to write")
    p.add_argument("--out", required=True, help="problem JSON file (written atomically)")
    p.add_argument("--workers", type=int, default=0, help="processes (0: this one)")
    p.add_argument(
        "--exclude-dataset",
        default=None,
        metavar="DIR",
        help="a training dataset (manifest.json): refuse its seed, so scenes are held out",
    )
    docs = {name: (doc, default) for name, doc, default in help_lines(DatagenConfig)}
    for name in _PROBLEM_FIELDS:
        doc, default = docs[name]
        p.add_argument(
            "--" + name.replace("_", "-"),
            default=None,
            help=f"{doc} (default: {default})".replace("%", "%%"),
        )
    args = p.parse_args(argv)
    over = {k: getattr(args, k) for k in _PROBLEM_FIELDS if getattr(args, k) is not None}
    try:
        cfg = apply_overrides(DatagenConfig(), over)
        if args.workers < 0:
            raise ConfigError(f"workers: must be >= 0, got {args.workers}")
        if args.exclude_dataset is not None:
            man = read_manifest(args.exclude_dataset)
            if man is None:
                raise ConfigError(f"exclude_dataset: no manifest.json in {args.exclude_dataset}")
            if int(man["config"]["seed"]) == cfg.seed:
                raise ConfigError(
                    f"seed: {cfg.seed} is the seed of the dataset {args.exclude_dataset}; "
                    "held-out problems need another"
                )
        summary = generate_problems(
            cfg, args.num_problems, args.out, workers=args.workers, progress=True
        )
    except ConfigError as e:
        print(f"genjax datagen neural-mp-problems: error: {e}", file=sys.stderr)
        return 2
    print("[genjax] " + json.dumps(dict(summary, wall_s=round(summary["wall_s"], 2))), flush=True)
    return 0


GENERATORS = {"neural-mp": neural_mp_main, "neural-mp-problems": neural_mp_problems_main}


def main(argv: list[str]) -> int:
    """`genjax datagen GENERATOR ...` (registered in `genjax.cli.PLUGINS`)."""
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in GENERATORS:
        print(__doc__.strip())
        return 0 if not argv or argv[0] in ("-h", "--help") else 2
    return GENERATORS[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
