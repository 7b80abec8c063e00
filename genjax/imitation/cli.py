"""`genjax distill SKILL --teachers DIR --out DIR [--preset quick|full]`: multitask DAgger.

DIR (teachers) is one `genjax train` run directory or `genjax export` directory, or a folder
of them (one object group per sub-directory). Each group's env is rebuilt from the config its
expert was trained with, then distillation's own env settings (`experiments.manipgen.distill.
env_defaults`: place's target straight below the start), then `--env.FIELD VALUE` overrides,
and wrapped with the wrist camera.
Writes OUT/{config.json, metrics.jsonl, checkpoints/, curve.png, eval.json, export/}.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

from genjax.cli import _split_field_flags


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="genjax distill",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Distil PPO experts into a wrist-depth visuomotor student (multitask DAgger).",
    )
    p.add_argument("skill", help="skill the experts were trained on (registered env), e.g. pick")
    p.add_argument("--teachers", required=True, help="a run/export directory or a folder of them")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument(
        "--preset",
        choices=("quick", "full"),
        default=None,
        help="experiment preset; default: full on a GPU, quick on CPU",
    )
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoints")
    p.add_argument("--no-export", action="store_true", help="skip writing OUT/export")
    return p


def main(argv: list[str]) -> int:
    from envs_mjx.core.config import ConfigError

    argv, env_over, dag_over = _split_field_flags(list(argv), ("env", "dagger"))
    p = _parser()
    if "-h" in argv or "--help" in argv:
        from envs_mjx.core.config import help_lines
        from genjax.imitation.dagger import DaggerConfig

        lines = ["DAgger config:"]
        for name, doc, default in help_lines(DaggerConfig):
            lines.append(f"  --dagger.{name:<30} {doc} (default: {default})")
        lines.append(
            "\n  --env.FIELD VALUE              override a field of the skill's env config"
        )
        p.epilog = "\n".join(lines)
        p.print_help()
        return 0
    args = p.parse_args(argv)
    try:
        return _distill(args, env_over, dag_over)
    except (ConfigError, FileNotFoundError) as e:
        print(f"genjax distill: error: {e}", file=sys.stderr)
        return 2


def distill_env_config(skill: str, env_dict: dict | None, env_over: dict):
    """A group's env config: its teacher's (`env_dict`; None: the skill's defaults), then
    distillation's own settings (`experiments.manipgen.distill.env_defaults`), then the
    user's `--env.FIELD` overrides (`env_over`)."""
    import envs_mjx
    from envs_mjx.core.config import apply_overrides, from_dict
    from experiments.manipgen import distill as exp

    base = envs_mjx.default_config(skill)
    cfg = from_dict(type(base), env_dict) if env_dict else base
    return apply_overrides(cfg, {**exp.env_defaults().get(skill, {}), **env_over})


def _distill(args, env_over: dict, dag_over: dict) -> int:
    import jax

    import envs_mjx
    from envs_mjx.core.config import ConfigError, apply_overrides, to_dict
    from envs_mjx.sensors import StudentObsWrapper
    from experiments.manipgen import distill as exp
    from genjax.atomic import write_json
    from genjax.cli import _RunLogger
    from genjax.imitation.dagger import (
        Dagger,
        DaggerConfig,
        TeacherGroup,
        export_student,
        load_teacher,
        teacher_dirs,
        train,
    )

    preset = args.preset or ("full" if jax.default_backend() in ("gpu", "cuda") else "quick")
    cfg = apply_overrides(DaggerConfig(), {**exp.presets()[preset], **dag_over})
    if not os.path.isdir(args.teachers):
        raise ConfigError(f"teachers: {args.teachers} is not a directory")
    groups, env_records = [], {}
    for path in teacher_dirs(args.teachers):
        skill, env_dict, fn = load_teacher(path)
        if skill != args.skill:
            raise ConfigError(f"teachers: {path} is a {skill!r} expert, not {args.skill!r}")
        env_cfg = distill_env_config(skill, env_dict, env_over)
        env = StudentObsWrapper(envs_mjx.make(skill, config=env_cfg), cfg.camera)
        name = os.path.basename(os.path.normpath(path))
        groups.append(TeacherGroup(name, env, fn))
        env_records[name] = to_dict(env_cfg)

    os.makedirs(args.out, exist_ok=True)
    record = {
        "skill": args.skill,
        "preset": preset,
        "teachers": os.path.abspath(args.teachers),
        "dagger": to_dict(cfg),
        "env": env_records,
        "backend": jax.default_backend(),
    }
    cfg_path = os.path.join(args.out, "config.json")
    if args.resume and os.path.exists(cfg_path):
        with open(cfg_path) as f:
            old = json.load(f)
        for k, v in record["dagger"].items():
            loop = ("iterations", "eval_every", "checkpoint_every", "max_seconds", "resume_refill")
            if k in loop:
                continue
            if json.loads(json.dumps(v)) != old.get("dagger", {}).get(k, v):
                raise ConfigError(f"{k}: differs from the run being resumed in {args.out}")
    write_json(cfg_path, record)

    d = Dagger(groups, cfg)
    total = cfg.iterations * d.n_collect * d.horizon
    print(
        f"[genjax] distilling {args.skill} preset={preset} groups={len(groups)} "
        f"worlds={d.n_collect} buffer={cfg.capacity()} traj iterations={cfg.iterations} "
        f"backend={jax.default_backend()} out={args.out}",
        flush=True,
    )
    log = _RunLogger(args.out, total, args.resume)
    t0 = time.time()
    try:
        res = train(
            groups,
            cfg,
            progress_fn=log,
            resume=args.resume,
            dagger=d,
            checkpoint_dir=os.path.abspath(os.path.join(args.out, "checkpoints")),
        )
    finally:
        log.close()
    ev = {k: v for k, v in res.metrics.items() if k.startswith("eval/")}
    summary = {
        "train_wall_s": round(time.time() - t0, 1),
        "iterations": res.history[-1]["iteration"] if res.history else 0,
        "env_steps": res.metrics.get("env_steps", 0.0),  # a max_seconds stop runs fewer
        **ev,
    }
    write_json(os.path.join(args.out, "eval.json"), summary)
    print(
        f"[genjax] student success={ev.get('eval/student_success', float('nan')):.3f} "
        f"teacher success={ev.get('eval/teacher_success', float('nan')):.3f}",
        flush=True,
    )
    if not args.no_export:
        out = export_student(
            os.path.join(args.out, "export"),
            d.student,
            res.params,
            cfg.network,
            metadata={
                "skill": args.skill,
                "preset": preset,
                "camera": dataclasses.asdict(cfg.camera),
                "proprio": "tcp pos rel [3], rot rel cols [6], vel [6]",
            },
        )
        print(f"[genjax] exported student to {out}", flush=True)
    return 0
