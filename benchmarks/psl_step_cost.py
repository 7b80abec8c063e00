"""Cost of a batched PSL step with the stage-advance sequencing guarded per batch vs computed
in every world on every step (issue 8 hot path).

    python benchmarks/psl_step_cost.py --json /tmp/psl_step_cost_cpu.json        # both, ratio
    python benchmarks/psl_step_cost.py --always-sequence --json out.json         # old path only

The env is the training stack (`envs_mjx.wrap_for_training`: Episode -> Vmap -> AutoReset) of
`psl_pick_place` / `psl_nut_peg` under uniform random actions, timed as one jitted `lax.scan`
of `--steps` steps (two warm-up calls, then the minimum of `--repeats` timed calls, the two
paths' calls interleaved).
`guarded`: `VmapWrapper` runs the IK move once per batch under `lax.cond(any(pending))`.
`always`: the move inside every world's step (the task's unbatched `lax.cond`, a select
under `vmap`), i.e. the 40-iteration IK in every world on every step, as before the guard.
Random actions time (nearly) every stage out together, at steps 25 and 50; with
`--desync` each world starts at a random stage clock, so stage ends are spread over the
steps (the guard's worst case: some world advances on most steps). `sequence_only` times the
vmapped move alone (what the always path adds per step). The load average is recorded: on a
shared machine compare the two paths of one run only.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _always_sequence_stack(task):
    """The training stack with the move inlined in every world's step (the pre-guard cost)."""
    from envs_mjx.core.env import Wrapper
    from envs_mjx.core.wrappers import wrap_for_training

    class AlwaysSequence(Wrapper):
        has_sequence_phase = False

        def policy_step(self, state, action):
            return self.env.step(state, action)  # policy_step + lax.cond(pending, move)

    return wrap_for_training(AlwaysSequence(task))


def time_paths(name: str, worlds: int, steps: int, repeats: int, paths, desync: bool):
    """Rows {path, scan_s (min over `repeats`), ...} for `paths` ("guarded", "always"); the
    paths' timed calls are interleaved with the same keys (same trajectories: the paths are
    equivalent) so that load changes on a shared machine hit both alike."""
    import jax
    import jax.numpy as jnp

    import envs_mjx

    task = envs_mjx.make(name)
    n_act = task.action_size
    fns, s0 = {}, None
    for path in paths:
        env = _always_sequence_stack(task) if path == "always" else envs_mjx.wrap_for_training(task)

        def start(key, env=env):
            s = env.reset(jax.random.split(key, worlds))
            if desync:
                t0 = jax.random.randint(key, (worlds,), 0, task.config.stage_timeout)
                s = s.replace(info={**s.info, "stage_t": t0.astype(jnp.int32)})
            return s

        def rollout(s, key, env=env):
            def body(s, k):
                a = jax.random.uniform(k, (worlds, n_act), minval=-1.0, maxval=1.0)
                s = env.step(s, a)
                return s, jnp.any(s.info["stage_t"] == 0)  # some world's stage ended / reset

            return jax.lax.scan(body, s, jax.random.split(key, steps))

        if s0 is None:
            s0 = jax.block_until_ready(jax.jit(start)(jax.random.PRNGKey(0)))
        f = jax.jit(rollout)
        t = time.perf_counter()
        jax.block_until_ready(f(s0, jax.random.PRNGKey(1)))
        first = time.perf_counter() - t
        jax.block_until_ready(f(s0, jax.random.PRNGKey(2)))
        fns[path] = (f, first)
    rows = {p: {"path": p, "times_s": []} for p in paths}
    for r in range(repeats):
        for path in paths:
            f, _ = fns[path]
            t = time.perf_counter()
            s, adv = jax.block_until_ready(f(s0, jax.random.PRNGKey(3 + r)))
            rows[path]["times_s"].append(round(time.perf_counter() - t, 4))
            rows[path]["steps_with_a_stage_end_or_reset"] = int(adv.sum())
            rows[path]["obs_finite"] = bool(jnp.all(jnp.isfinite(s.obs)))
    for path, row in rows.items():
        best = min(row["times_s"])
        row.update(
            scan_s=best,
            ms_per_step=round(1e3 * best / steps, 3),
            first_call_s=round(fns[path][1], 1),
        )
    return [rows[p] for p in paths]


def time_sequence(name: str, worlds: int, steps: int, repeats: int) -> dict:
    """The move alone: a jitted scan of `steps` vmapped `sequence` calls (the IK + pre-pose
    of every world), i.e. what the always path adds to each step."""
    import jax
    import jax.numpy as jnp

    import envs_mjx

    task = envs_mjx.make(name)
    s0 = jax.jit(jax.vmap(task.reset))(jax.random.split(jax.random.PRNGKey(0), worlds))
    stage, held = jnp.ones((worlds,), jnp.int32), jnp.zeros((worlds,), bool)

    def moves(data, key):
        def body(d, k):
            d = jax.vmap(task.sequence)(d, stage, jax.random.split(k, worlds), held)
            return d, ()

        return jax.lax.scan(body, data, jax.random.split(key, steps))[0]

    f = jax.jit(moves)
    for r in range(2):
        jax.block_until_ready(f(s0.data, jax.random.PRNGKey(r)))
    best = float("inf")
    for r in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(f(s0.data, jax.random.PRNGKey(10 + r)))
        best = min(best, time.perf_counter() - t)
    return {"scan_s": round(best, 4), "ms_per_call": round(1e3 * best / steps, 3)}


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", default="psl_pick_place,psl_nut_peg", help="comma-separated")
    p.add_argument("--worlds", type=int, default=64, help="batch size")
    p.add_argument("--steps", type=int, default=50, help="steps per timed scan (one episode)")
    p.add_argument("--repeats", type=int, default=3, help="timed calls (minimum reported)")
    p.add_argument(
        "--always-sequence",
        action="store_true",
        help="time only the old path (IK in every world on every step)",
    )
    p.add_argument("--guarded-only", action="store_true", help="time only the guarded path")
    p.add_argument("--desync", action="store_true", help="random per-world start stage clock")
    p.add_argument("--json", default=None, help="write the results here (atomically)")
    a = p.parse_args(argv)

    import jax
    import mujoco

    from genjax.datagen.shards import write_json_atomic

    paths = ["always"] if a.always_sequence else ["guarded"] if a.guarded_only else None
    paths = paths or ["guarded", "always"]
    results = {}
    for name in a.envs.split(","):
        rows = time_paths(name, a.worlds, a.steps, a.repeats, paths, a.desync)
        entry = {r["path"]: r for r in rows}
        if len(rows) == 2:
            entry["always_over_guarded"] = round(rows[1]["scan_s"] / rows[0]["scan_s"], 2)
            entry["sequence_only"] = time_sequence(name, a.worlds, a.steps, a.repeats)
        results[name] = entry
        print(name, entry, flush=True)
    record = {
        "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
        "machine": f"{os.cpu_count()}-core CPU ({_cpu_model()})",
        "backend": jax.default_backend(),
        "versions": {
            "python": platform.python_version(),
            "jax": jax.__version__,
            "mujoco": mujoco.__version__,
        },
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "load_average_1_5_15": [round(x, 2) for x in os.getloadavg()],
        "worlds": a.worlds,
        "steps": a.steps,
        "desync": a.desync,
        "results": results,
    }
    if a.json:
        write_json_atomic(a.json, record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
