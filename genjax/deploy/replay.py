"""Replay an exported policy (or uniformly random RAPS primitives) in a task, on the CPU.

Tasks: our envs by registry name (`pick`, `raps_lift`, `raps_door`, ...) stepped by
`CpuEnv` (C MuJoCo + the env's own JAX task functions), or peer tasks `robosuite:<Env>`,
`metaworld:<task>`, `kitchen:<task>` stepped in their own venvs (`genjax.deploy.peers`).
The policy comes from `genjax.export.load_policy` (no training code). Its action size picks
the action space: the task's raw actions, or the RAPS hybrid action of the task's primitive
configuration (export metadata `raps`, else the suite defaults). Videos are rendered
offscreen (`MUJOCO_GL=egl` with Mesa's EGL, or `osmesa` with libosmesa6) and written with
imageio-ffmpeg: one frame per policy step (a RAPS step shows the pose after the primitive).
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

PEER_SUITES = ("robosuite", "metaworld", "kitchen")


@dataclasses.dataclass
class ReplayResult:
    episodes: int
    success_rate: float
    mean_return: float
    mean_length: float
    seconds: float

    @property
    def episodes_per_minute(self) -> float:
        return 60.0 * self.episodes / max(self.seconds, 1e-9)

    def as_dict(self) -> dict:
        return {**dataclasses.asdict(self), "episodes_per_minute": self.episodes_per_minute}


class _VideoWriter:
    def __init__(self, path: str | None, fps: int = 10):
        self.path, self.fps, self.frames = path, fps, []

    def add(self, frame: np.ndarray | None) -> None:
        if self.path and frame is not None:
            self.frames.append(np.asarray(frame, np.uint8))

    def close(self) -> None:
        if not self.path or not self.frames:
            return
        import imageio.v2 as imageio

        root, ext = os.path.splitext(self.path)
        tmp = f"{root}.tmp{os.getpid()}{ext}"
        with imageio.get_writer(tmp, fps=self.fps, macro_block_size=1) as w:
            for f in self.frames:
                w.append_data(f)
        os.replace(tmp, self.path)


def _our_renderer(cpu_env, size=(240, 320)):
    import mujoco

    renderer = mujoco.Renderer(cpu_env.mj_model, *size)
    cam = mujoco.MjvCamera()
    cam.lookat[:] = (0.55, 0.0, 0.15)
    cam.distance, cam.azimuth, cam.elevation = 1.4, 150.0, -25.0

    def render(state) -> np.ndarray:
        renderer.update_scene(cpu_env.sync(state), camera=cam)
        return renderer.render()

    return render


def make_our_task(
    task: str, policy_config: dict | None, raps_random: bool, overrides: dict | None = None
):
    """(CpuEnv, raps config or None) for one of our registered envs."""
    import envs_mjx
    from envs_mjx.raps import RapsConfig, RapsWrapper
    from genjax.deploy.adapter import CpuEnv

    meta = (policy_config or {}).get("metadata", {})
    if meta.get("env_config") and meta.get("skill") == task:
        # a `genjax export` of a skill expert: the env it trained on (object, handle, kept
        # pre-grasps, observation inputs), on MJX-jax beside the CPU adapter
        from envs_mjx.core.config import from_dict
        from genjax.runs import with_predated

        cfg_type = type(envs_mjx.default_config(task))
        rec = with_predated(dict(meta["env_config"]), cfg_type)
        env = envs_mjx.make(task, config=from_dict(cfg_type, {**rec, "impl": "jax"}),
                            **(overrides or {}))  # fmt: skip
    else:
        env = envs_mjx.make(task, **{**meta.get("env_overrides", {}), **(overrides or {})})
    want = None if policy_config is None else int(policy_config["action_size"])
    raps = None
    if raps_random or (want is not None and want != env.action_size):
        if not hasattr(env, "ee_pose"):
            raise SystemExit(
                f"error: task {task!r} has no RAPS low level (ee_pose); "
                f"policy action size {want} != {env.action_size}"
            )
        raps = RapsConfig(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in meta.get("raps", {}).items()}
        )
        if want is not None and want != raps.action_size:
            raise SystemExit(
                f"error: policy action size {want} matches neither {task!r} ({env.action_size}) "
                f"nor its RAPS action ({raps.action_size})"
            )
        env = RapsWrapper(env, raps)
    return CpuEnv(env), raps


def replay(
    task: str,
    episodes: int,
    policy: Callable[[np.ndarray], np.ndarray] | None = None,
    policy_config: dict | None = None,
    raps_random: bool = False,
    video: str | None = None,
    seed: int = 0,
    max_steps: int | None = None,
    cpu_env: Any = None,
    overrides: dict | None = None,
    log: Callable[[str], None] | None = None,
) -> ReplayResult:
    """Runs `episodes` episodes; `policy(obs [obs]) -> action [act]` unless `raps_random`."""
    if policy is None and not raps_random:
        raise ValueError("policy: required unless raps_random")
    suite, _, name = task.partition(":")
    if suite in PEER_SUITES and name:
        return _replay_peer(
            suite, name, episodes, policy, policy_config, raps_random, video, seed, max_steps, log
        )
    import jax

    from envs_mjx.raps import random_action
    from genjax.deploy.adapter import run_episode

    raps = None
    if cpu_env is None:
        cpu_env, raps = make_our_task(task, policy_config, raps_random, overrides)
    elif raps_random:
        raps = cpu_env.env.config
    if raps_random:
        keys = iter(jax.random.split(jax.random.PRNGKey(seed + 10_000), 1_000_000))
        act = jax.jit(lambda k: random_action(k, raps))
        policy_fn = lambda obs: np.asarray(act(next(keys)))  # noqa: E731
    else:
        policy_fn = lambda obs: np.asarray(policy(obs[None]))[0]  # noqa: E731
    writer = _VideoWriter(video, fps=4 if raps is not None else 20)
    render = _our_renderer(cpu_env) if video else None
    stats, t0 = [], time.perf_counter()
    for ep in range(episodes):
        on_step = (lambda s: writer.add(render(s))) if (render and ep == 0) else None
        r = run_episode(cpu_env, policy_fn, jax.random.PRNGKey(seed + ep), max_steps, on_step)
        stats.append(r)
        if log:
            log(
                f"episode {ep}: success={r['success']:.0f} return={r['return']:.3f} length={r['length']:.0f}"
            )
    seconds = time.perf_counter() - t0
    writer.close()
    return ReplayResult(
        episodes,
        float(np.mean([s["success"] for s in stats])),
        float(np.mean([s["return"] for s in stats])),
        float(np.mean([s["length"] for s in stats])),
        seconds,
    )


def _replay_peer(
    suite, task, episodes, policy, policy_config, raps_random, video, seed, max_steps, log
):
    from genjax.deploy.peers import PeerEnv
    from genjax.deploy.raps import parse, peer_config, random_primitive

    cfg = peer_config(suite)
    meta = (policy_config or {}).get("metadata", {})
    if meta.get("raps"):
        cfg = peer_config(
            suite, **{k: tuple(v) if isinstance(v, list) else v for k, v in meta["raps"].items()}
        )
    rng = np.random.default_rng(seed)
    writer = _VideoWriter(video, fps=4)
    stats, t0 = [], time.perf_counter()
    with PeerEnv(suite, task, seed=seed, raps=cfg, render=(240, 320) if video else None) as env:
        use_raps = raps_random or (
            policy_config is not None and int(policy_config["action_size"]) == cfg.action_size
        )
        if (
            policy_config is not None
            and not use_raps
            and int(policy_config["action_size"]) != env.action_size
        ):
            raise SystemExit(
                f"error: policy action size {policy_config['action_size']} matches neither "
                f"{suite}:{task} ({env.action_size}) nor its RAPS action ({cfg.action_size})"
            )
        horizon = max_steps or (cfg.horizon if use_raps else env.max_episode_steps)
        for ep in range(episodes):
            obs = env.reset(seed + ep)
            ret, success, n = 0.0, False, 0
            if ep == 0:
                writer.add(env.render() if video else None)
            for _ in range(horizon):
                a = random_primitive(rng, cfg) if raps_random else np.asarray(policy(obs[None]))[0]
                if use_raps:
                    obs, r, s, d, _ = env.primitive(*parse(cfg, a))
                else:
                    obs, r, s, d = env.step(a)
                ret, success, n = ret + r, success or s, n + 1
                if ep == 0 and video:
                    writer.add(env.render())
                if d:
                    break
            stats.append((float(success), ret, n))
            if log:
                log(f"episode {ep}: success={success:d} return={ret:.3f} length={n}")
    seconds = time.perf_counter() - t0
    writer.close()
    s = np.asarray(stats)
    return ReplayResult(
        episodes, float(s[:, 0].mean()), float(s[:, 1].mean()), float(s[:, 2].mean()), seconds
    )


def random_raw(task: str, episodes: int, steps: int, seed: int = 0) -> ReplayResult:
    """Uniformly random raw actions in [-1, 1] for `steps` low-level steps per episode (peer
    tasks): the raw-action exploration baseline the thesis compares RAPS against."""
    from genjax.deploy.peers import PeerEnv

    suite, _, name = task.partition(":")
    rng = np.random.default_rng(seed)
    stats, t0 = [], time.perf_counter()
    with PeerEnv(suite, name, seed=seed) as env:
        for ep in range(episodes):
            env.reset(seed + ep)
            ret, success, n = 0.0, False, 0
            for _ in range(steps):
                _, r, s, d = env.step(rng.uniform(-1.0, 1.0, env.action_size))
                ret, success, n = ret + r, success or s, n + 1
                if d:
                    break
            stats.append((float(success), ret, n))
    s = np.asarray(stats)
    return ReplayResult(
        episodes,
        float(s[:, 0].mean()),
        float(s[:, 1].mean()),
        float(s[:, 2].mean()),
        time.perf_counter() - t0,
    )
