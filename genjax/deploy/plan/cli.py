"""`genjax psl` (delegated from `genjax.deploy.cli.psl_main`).

    genjax psl --task tabletop-pick-place --episodes N [--backend cached|llm] [--seed S]
               [--neural-mp CKPT] [--timeout 25]
    genjax psl --task robosuite:<Task> --skills scripted|DIR --episodes N [--noise SIGMA]
               [--missing-skills error|scripted] [--learned.FIELD V ...] [--timeout N]
               [--ik-fallback M] [--video OUT.mp4] [--json OUT]
    genjax psl --show-plan TASK [--backend cached|llm]

Runs the CPU PSL pipeline (plan -> sequence -> scripted local policy per stage) and prints
JSON with success and stages completed. robosuite tasks run in the robosuite peer venv
(`genjax peers install robosuite`) through `robosuite_scene` (tasks: its `TASKS`); `--skills
DIR` runs exported ManipGen students on the wrist camera (`learned_skills`).
"""

from __future__ import annotations

import argparse
import json
import sys

from genjax.atomic import write_bytes


def main(argv: list[str]) -> int:
    from genjax.cli import _fields_help, _split_field_flags

    argv, learned_over = _split_field_flags(list(argv), ("learned",))
    p = argparse.ArgumentParser(prog="genjax psl", description="Plan-Seq-Learn on CPU.",
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    if "-h" in argv or "--help" in argv:
        from genjax.deploy.plan.learned_skills import LearnedSkillsConfig

        p.epilog = _fields_help("learned skills (--skills DIR)", LearnedSkillsConfig, "learned")
    p.add_argument("--task", default="tabletop-pick-place", help="task (CPU: tabletop-pick-place)")
    p.add_argument("--episodes", type=int, default=1, help="episodes to run")
    p.add_argument("--seed", type=int, default=0, help="first episode seed")
    p.add_argument("--backend", choices=("cached", "llm"), default="cached",
                   help="plans: thesis appendix cache, or GENJAX_LLM_* endpoint")  # fmt: skip
    p.add_argument("--timeout", type=int, default=None,
                   help="steps per stage before timing out (default: 25; a robosuite task's "
                   "own, e.g. Door 80)")  # fmt: skip
    p.add_argument("--neural-mp", default=None, help="Neural MP export/run dir for reaching")
    p.add_argument("--show-plan", metavar="TASK", help="print the parsed plan of TASK and exit")
    p.add_argument("--skills", default="scripted",
                   help="robosuite local policies: 'scripted', or a folder of exported "
                        "students, one per skill (DIR/pick, DIR/place, ...)")  # fmt: skip
    p.add_argument("--missing-skills", choices=("error", "scripted"), default="error",
                   help="--skills DIR without a student a stage needs: refuse (error), or run "
                        "that stage's scripted policy (scripted)")  # fmt: skip
    p.add_argument("--noise", type=float, default=0.0, help="target pose noise std (m)")
    p.add_argument("--ik-fallback", type=float, default=0.0, metavar="M",
                   help="robosuite: a stage goal IK misses by up to M (m + rad; e.g. a noisy "
                        "pose estimate just out of reach) is reached at IK's nearest pose "
                        "instead of failing the stage (0: fail, the default)")  # fmt: skip
    p.add_argument("--video", default=None, help="mp4 of the first episode (robosuite)")
    p.add_argument("--json", default=None, help="also write the JSON summary here")
    p.add_argument("--camera-size", type=int, default=0, metavar="PIXELS",
                   help="robosuite: global camera images PIXELS square (0 = the scene's 128)")  # fmt: skip
    a = p.parse_args(argv)
    if a.camera_size < 0 or 0 < a.camera_size < 16:
        p.error(f"--camera-size: {a.camera_size} pixels (0 for the default, or at least 16)")
    from genjax.deploy.plan.llm import plan_task

    if a.show_plan:
        out = plan_task(a.show_plan, backend=a.backend)
        print(json.dumps({"steps": [[s.target, s.condition] for s in out.steps],
                          "pruned": [[x.step.target, x.step.condition, x.reason]
                                     for x in out.pruned]}))  # fmt: skip
        return 0
    if a.ik_fallback < 0:
        p.error(f"--ik-fallback {a.ik_fallback}: must be >= 0 (m + rad)")
    if a.timeout is not None and a.timeout < 1:
        p.error(f"--timeout {a.timeout}: steps per stage must be at least 1")
    if a.task.startswith("robosuite:"):
        from envs_mjx.core.config import ConfigError
        from genjax.deploy.plan import robosuite_scene as R

        name = a.task.partition(":")[2]
        if name not in R.TASKS:
            p.error(f"--task {a.task!r}: robosuite tasks with a PSL mapping: {sorted(R.TASKS)}")
        from envs_mjx.core.config import apply_overrides
        from genjax.deploy.plan.learned_skills import LearnedSkillsConfig

        try:
            if learned_over and a.skills == "scripted":
                raise ConfigError(f"learned.{next(iter(learned_over))}: set with --skills DIR only")
            learned = apply_overrides(LearnedSkillsConfig(), learned_over)
            out = R.run(name, a.episodes, a.seed, a.noise, a.skills, a.video, a.backend,
                        log=lambda m: print(m, file=sys.stderr),
                        camera_size=a.camera_size, missing_skills=a.missing_skills,
                        learned=learned, timeout=a.timeout,
                        ik_fallback=a.ik_fallback)  # fmt: skip
        except (NotImplementedError, ConfigError) as e:
            p.error(str(e))
        text = json.dumps(out)
        if a.json:
            write_bytes(a.json, text.encode())
        print(text)
        return 0
    if learned_over:
        p.error(f"--learned.{next(iter(learned_over))}: robosuite tasks with --skills DIR only")
    if a.task != "tabletop-pick-place":
        p.error(f"--task {a.task!r}: tabletop-pick-place or robosuite:<Task>")
    from envs_mjx.core.stages import STAGE_TIMEOUT
    from genjax.deploy.plan.pipeline import PSLPipeline, TabletopScene

    pipe = PSLPipeline(TabletopScene(), task=a.task, backend=a.backend, timeout=a.timeout or STAGE_TIMEOUT,
                       neural_mp=a.neural_mp)  # fmt: skip
    reports = [pipe.run_episode(a.seed + i) for i in range(a.episodes)]
    print(json.dumps({
        "task": a.task, "episodes": a.episodes,
        "success_rate": sum(r.success for r in reports) / len(reports),
        "avg_stages_completed": sum(r.stages_completed for r in reports) / len(reports),
        "num_stages": reports[0].num_stages,
        "episodes_detail": [{"success": r.success, "stages_completed": r.stages_completed,
                             "steps": [s.steps for s in r.stages]} for r in reports],
    }))  # fmt: skip
    return 0
