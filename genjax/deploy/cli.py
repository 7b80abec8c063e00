"""`genjax replay` and `genjax peers` (registered in `genjax.cli.PLUGINS`).

    genjax replay EXPORT_DIR --task TASK --episodes N [--video OUT.mp4] [--seed S]
    genjax replay --task TASK --episodes N --raps-random [--video OUT.mp4]
    genjax replay --task PEER_TASK --episodes N --raw-random   # raw-action exploration baseline
    genjax peers install robosuite|metaworld|kitchen|all [--force]
    genjax peers status

TASK: one of our envs (`pick`, `raps_lift`, `raps_door`) or `robosuite:<Env>`,
`metaworld:<task>`, `kitchen:<task>`. Videos need offscreen GL: `MUJOCO_GL=egl` (Mesa EGL,
the default set here) or `MUJOCO_GL=osmesa` (Debian's libosmesa6).
"""

from __future__ import annotations

import argparse
import os

from genjax.atomic import write_json


def replay_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="genjax replay", description="Replay an exported policy on CPU."
    )
    p.add_argument(
        "export_dir", nargs="?", help="genjax export directory (omit with --raps-random)"
    )
    p.add_argument(
        "--task",
        required=True,
        help="pick | raps_lift | raps_door | robosuite:Lift | metaworld:<task> | kitchen:<task>",
    )
    p.add_argument("--episodes", type=int, default=10, help="episodes to run")
    p.add_argument("--video", default=None, help="write the first episode to this .mp4")
    p.add_argument(
        "--raps-random",
        action="store_true",
        help="uniformly random RAPS primitives instead of a policy",
    )
    p.add_argument(
        "--raw-random",
        action="store_true",
        help="peer tasks: uniformly random raw actions for the low-level budget of a RAPS episode",
    )
    p.add_argument("--seed", type=int, default=0, help="first episode seed")
    p.add_argument(
        "--max-steps", type=int, default=0, help="policy steps per episode (0 = the task's horizon)"
    )
    p.add_argument("--json", default=None, help="also write the result as JSON here")
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error("--episodes: must be >= 1")
    if a.export_dir is None and not (a.raps_random or a.raw_random):
        p.error("EXPORT_DIR is required unless --raps-random or --raw-random")
    os.environ.setdefault("MUJOCO_GL", "egl")
    from genjax.deploy.replay import PEER_SUITES, random_raw, replay

    if a.raw_random:
        suite = a.task.partition(":")[0]
        if suite not in PEER_SUITES:
            p.error("--raw-random: only for peer tasks (robosuite:|metaworld:|kitchen:)")
        from genjax.deploy.raps import peer_config

        cfg = peer_config(suite)
        budget = a.max_steps or cfg.horizon * max(cfg.primitive_steps())
        res = random_raw(a.task, a.episodes, budget, seed=a.seed)
    else:
        policy, config = None, None
        if a.export_dir and not a.raps_random:
            from genjax.export import load_policy

            policy = load_policy(a.export_dir)
            config = policy.config
        res = replay(
            a.task,
            a.episodes,
            policy,
            config,
            raps_random=a.raps_random,
            video=a.video,
            seed=a.seed,
            max_steps=a.max_steps or None,
            log=lambda s: print(s, flush=True),
        )
    print(
        f"success_rate={res.success_rate:.3f} episodes={res.episodes} mean_return={res.mean_return:.3f} "
        f"episodes_per_min={res.episodes_per_minute:.1f}"
    )
    if a.video:
        print(f"video: {a.video}")
    if a.json:
        write_json(a.json, {"task": a.task, **res.as_dict()})
    return 0


def peers_main(argv: list[str]) -> int:
    from genjax.deploy import peers

    p = argparse.ArgumentParser(prog="genjax peers", description="Manage the peer-suite venvs.")
    sub = p.add_subparsers(dest="cmd", required=True)
    ins = sub.add_parser("install", help="create/update a suite's venv (idempotent)")
    ins.add_argument("suite", choices=sorted(peers.PINS) + ["all"])
    ins.add_argument("--force", action="store_true", help="reinstall even when the marker matches")
    sub.add_parser("status", help="list suites, pins and whether they are installed")
    a = p.parse_args(argv)
    if a.cmd == "install":
        for s in sorted(peers.PINS) if a.suite == "all" else [a.suite]:
            peers.install(s, force=a.force)
        return 0
    for s, pins in sorted(peers.PINS.items()):
        state = "installed" if peers.installed(s) else "missing"
        print(f"{s:<10} {state:<9} {peers.peers_root() / s}  {' '.join(pins)}")
    return 0


def psl_main(argv: list[str]) -> int:
    from genjax.deploy.plan.cli import main

    return main(argv)
