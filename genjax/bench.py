"""Env throughput benchmark (`genjax bench env <name>`): compile times and env-steps/s.

Measures the batched training env exactly as PPO steps it (Episode -> Vmap -> AutoReset, so
auto-resets and scripted terminal phases are paid for), with uniformly random actions, as a
jitted `lax.scan` of `steps` steps after two warm-up calls (a jitted function may recompile
on its second call). Reports reset and rollout compile times and steady-state env-steps/s.
"""

from __future__ import annotations

import platform
import time
from typing import Any

import jax
import jax.numpy as jnp

from genjax import atomic


def bench_env(
    name: str,
    num_envs: int,
    steps: int,
    repeats: int = 3,
    seed: int = 0,
    env: Any = None,
    **overrides: Any,
) -> dict[str, Any]:
    """Returns a JSON-ready dict of timings for env `name` at `num_envs` worlds (pass a
    built `env` to reuse it across batch sizes)."""
    import envs_mjx

    t0 = time.perf_counter()
    if env is None:
        env = envs_mjx.make(name, **overrides)
    build_s = time.perf_counter() - t0
    benv = envs_mjx.wrap_for_training(env)
    keys = jax.random.split(jax.random.PRNGKey(seed), num_envs)

    reset = jax.jit(benv.reset)
    t0 = time.perf_counter()
    state = reset(keys)
    jax.block_until_ready(state.obs)
    reset_compile_s = time.perf_counter() - t0

    def rollout(state, key):
        def body(carry, k):
            s = carry
            a = jax.random.uniform(k, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            s = benv.step(s, a)
            return s, jnp.mean(s.reward)

        return jax.lax.scan(body, state, jax.random.split(key, steps))

    rollout = jax.jit(rollout)
    key = jax.random.PRNGKey(seed + 1)
    t0 = time.perf_counter()
    state, r = rollout(state, key)
    jax.block_until_ready(r)
    rollout_compile_s = time.perf_counter() - t0
    state, r = rollout(state, key)  # second call: catches a recompile
    jax.block_until_ready(r)
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        state, r = rollout(state, jax.random.fold_in(key, i))
        jax.block_until_ready(r)
        times.append(time.perf_counter() - t0)
    best = min(times)
    return {
        "env": name,
        "num_envs": num_envs,
        "steps_per_call": steps,
        "overrides": {k: str(v) for k, v in overrides.items()},
        "build_s": round(build_s, 2),
        "reset_compile_s": round(reset_compile_s, 2),
        "rollout_compile_s": round(rollout_compile_s, 2),
        "rollout_s": [round(t, 4) for t in times],
        "env_steps_per_s": round(num_envs * steps / best),
        "finite_reward": bool(jnp.all(jnp.isfinite(r))),
        "device": str(jax.devices()[0].device_kind),
        "platform": jax.default_backend(),
        "jax": jax.__version__,
        "python": platform.python_version(),
        "date": time.strftime("%Y-%m-%d"),
    }


def write_json(result: dict, path: str) -> None:
    """Atomic JSON write (`genjax.atomic`)."""
    atomic.write_json(path, result, indent=1)
