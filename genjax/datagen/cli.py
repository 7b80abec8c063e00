"""`genjax datagen`: dataset generators.

    genjax datagen neural-mp --num-trajectories N --out DIR --workers W --seed S
                             [--ray-address ADDR] [--planner NAME] [--budget SECONDS]
                             [--shard-size K] [--FIELD VALUE ...]

Every flag is a field of `genjax.datagen.neural_mp.DatagenConfig` (`--help` lists them with
their docs); a bad value fails with one line naming the field. Re-running with the same
--out resumes the job.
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


GENERATORS = {"neural-mp": neural_mp_main}


def main(argv: list[str]) -> int:
    """`genjax datagen GENERATOR ...` (registered in `genjax.cli.PLUGINS`)."""
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in GENERATORS:
        print(__doc__.strip())
        return 0 if not argv or argv[0] in ("-h", "--help") else 2
    return GENERATORS[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
