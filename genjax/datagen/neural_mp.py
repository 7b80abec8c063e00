"""The Neural MP data engine: deterministic work units, Ray scale-out, resumable shards.

Work unit i of a job with seed S is a pure function of (config, S, i): its seed
`unit_seed(S, i)` draws one procedural scene (`envs_mjx.assets.scenes.generate_scene`),
`problems_per_scene` start/goal problems (`sample_unit_problems`: types decided first
from the seed, tight-space goals and in-hand objects at the thesis ratios, valid for the
expert's checker; a type the scene cannot host is redrawn in a fresh scene), the obstacle
points, and for each problem an OMPL plan (`genjax.planning.plan`, deterministic check budget and OMPL seed), cubic-spline
smoothing to 50 waypoints (collision-checked again, and re-checked with exact MuJoCo
geometry including self-collision when `exact_recheck`), hindsight relabelling and the
reversed copy. Units run anywhere (in-process, local Ray worker processes, an existing Ray
cluster) and in any order; the driver writes them to shards strictly in unit order, so the
dataset is the same for a given seed whatever the worker count, and a killed job resumes
at the manifest's `units_done` with nothing lost or duplicated. The job stops at the
first unit at which the stored trajectories (forward + reversed) reach `num_trajectories`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable

import numpy as np

from envs_mjx.core.config import ConfigError, field, to_dict, validate
from genjax.datagen.shards import ShardWriter
from genjax.planning.expert import PLANNERS

N_WAYPOINTS = 50


@dataclasses.dataclass(frozen=True)
class DatagenConfig:
    """`genjax datagen neural-mp` settings (each field is a --flag)."""

    num_trajectories: int = field(
        1000, low=1, doc="stop once this many trajectories (forward + reversed) are stored"
    )
    out: str = field(
        "data/neural_mp",
        doc="dataset directory (manifest.json + shard_*.h5); an existing one is resumed",
    )
    workers: int = field(2, low=0, doc="worker processes (0: run units in this process, no Ray)")
    backend: str = field(
        "auto",
        choices=("auto", "ray", "processes"),
        doc="workers > 0: 'ray' (local Ray workers or ray_address), 'processes' (stdlib "
        "spawned processes, one machine, no Ray) or 'auto' (Ray when installed)",
    )
    seed: int = field(0, low=0, doc="dataset seed: unit i uses a seed derived from (seed, i)")
    ray_address: str | None = field(
        None, doc="connect to this Ray cluster instead of starting local workers"
    )
    planner: str = field("BITstar", choices=PLANNERS, doc="OMPL planner of the expert")
    budget: float = field(
        300.0,
        low=0.01,
        doc="runaway cap per plan, wall-clock s (max_checks is the budget; a capped plan is not reproducible)",
    )
    max_checks: int = field(
        20000, low=1, doc="deterministic planning budget: collision-checked configurations per plan"
    )
    simplify_checks: int = field(
        5000, low=0, doc="collision-check budget of the path simplification"
    )
    shard_size: int = field(16, low=1, doc="work units (scenes) per shard")
    problems_per_scene: int = field(
        4, low=1, doc="planning problems per generated scene (one work unit)"
    )
    tight_space_ratio: float = field(
        0.5, low=0.0, high=1.0, doc="share of tight-space goals (thesis 50%)"
    )
    in_hand_ratio: float = field(
        0.5, low=0.0, high=1.0, doc="share of problems with an object in hand (thesis 0.5)"
    )
    obstacle_points: int = field(4096, low=1, doc="obstacle surface points stored per trajectory")
    in_hand_points: int = field(
        256, low=1, doc="in-hand object surface points stored per trajectory (hand frame)"
    )
    problem_tries: int = field(
        3,
        low=1,
        doc="draws per scene of a problem of its decided type (tight/free, in hand or not)",
    )
    scene_tries: int = field(
        4,
        low=1,
        doc="scenes a problem is drawn in (its type kept) before its slot is left empty",
    )
    exact_recheck: bool = field(
        True, doc="re-check smoothed paths with MuJoCo mesh geometry incl. self-collision"
    )
    max_units: int = field(0, low=0, doc="give up after this many units (0: no limit)")
    inflight_per_worker: int = field(2, low=1, doc="Ray tasks queued per worker")

    def dataset_key(self) -> dict:
        """The fields that determine the data: a resumed job must match them."""
        skip = {
            "num_trajectories",
            "out",
            "workers",
            "backend",
            "ray_address",
            "max_units",
            "inflight_per_worker",
            "budget",
        }
        return {k: v for k, v in to_dict(self).items() if k not in skip}


def unit_seed(seed: int, unit: int) -> int:
    """The 31-bit seed of work unit `unit` of a job seeded `seed`."""
    return int(np.random.SeedSequence([int(seed), int(unit)]).generate_state(1, np.uint32)[0] >> 1)


def _setup_worker_jax() -> None:
    """Persistent XLA compile cache for worker processes (compiles dominate short units)."""
    import jax

    if not jax.config.jax_compilation_cache_dir:
        from envs_mjx.core.cache import cache_root

        d = cache_root()
        jax.config.update("jax_compilation_cache_dir", os.path.join(d, "xla"))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _path_length(wps: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(wps, axis=0), axis=1).sum())


def _smooth_fitting(path: np.ndarray, checker, max_step: float = 0.1, tries: int = 6):
    """Smooths `path`; when the result needs steps over `max_step`, retries on prefixes of
    the (densified) path, shrunk by the step ratio, until one fits. Returns (SmoothedPath,
    whether the path was cut)."""
    from genjax.planning import smooth_path

    sm = smooth_path(path, checker=checker, n_waypoints=N_WAYPOINTS, max_step=max_step)
    if sm.ok or not sm.reason.startswith("step"):
        return sm, False
    dense = checker.interpolate(path)
    res = checker.cfg.resolution
    # Index in `dense` of each expert waypoint (interpolate keeps them all).
    at = np.cumsum(
        [0]
        + [
            max(1, int(np.ceil(np.max(np.abs(b - a)) / res)))
            for a, b in zip(path[:-1], path[1:], strict=True)
        ]
    )
    frac = 1.0
    for _ in range(tries):
        step = float(np.abs(np.diff(sm.waypoints, axis=0)).max())
        frac *= 0.97 * max_step / step
        k = max(1, int(frac * (len(dense) - 1)))
        # Keep the expert's own waypoints that lie before the cut, then the cut state.
        prefix = np.concatenate([dense[at[at < k]], dense[k : k + 1]])
        sm = smooth_path(prefix, checker=checker, n_waypoints=N_WAYPOINTS, max_step=max_step)
        if sm.ok or not sm.reason.startswith("step"):
            return sm, True
    return sm, True


def _problem_config(cfg: DatagenConfig):
    from envs_mjx.assets.scenes import ProblemConfig

    return ProblemConfig(
        tight_space_ratio=cfg.tight_space_ratio,
        in_hand_ratio=cfg.in_hand_ratio,
        resample_tries=cfg.problem_tries,
    )


def _expert_accept(obs) -> Callable[[np.ndarray, dict | None], np.ndarray]:
    """`sample_problems`' `accept`: the expert's own sphere checker (with the held object).
    MuJoCo validates against the meshes; the sphere model is more conservative, so a start
    or goal must pass both or the planner would reject the problem. One checker per held
    object, the latest kept (the sampler asks for one object at a time)."""
    from genjax.planning import CheckerConfig, CollisionChecker
    from genjax.planning.collision import held_object

    cache: dict[str, CollisionChecker] = {}

    def accept(qs: np.ndarray, in_hand: dict | None) -> np.ndarray:
        key = json.dumps(in_hand, sort_keys=True)
        if key not in cache:
            cache.clear()
            cache[key] = CollisionChecker(obs, CheckerConfig(), **held_object(in_hand))
        return cache[key].check(qs)

    return accept


def sample_unit_problems(cfg: DatagenConfig, unit: int, scene=None) -> list:
    """The planning problems of work unit `unit`, without planning: what `run_unit` plans.

    Their types (tight/free goal, in hand or not) are decided first from the unit seed
    (`problem_types`); each is drawn in the unit's scene, valid for both MuJoCo and the
    expert's sphere checker. A problem whose type the scene cannot host (no valid tight goal
    within `problem_tries` draws) is drawn again in a fresh scene of the unit, up to
    `scene_tries` scenes, so the realised types follow the configured ratios. Problems keep
    their slot order and each carries its own scene's obstacles; names are
    f"unit{unit}[s{k}]_{slot:04d}_{type}" (k: the fresh scene's index). `scene`: the unit's
    first scene when already generated."""
    from envs_mjx.assets.scenes import generate_scene, problem_types, sample_problems
    from genjax.planning import Obstacles

    cfg = validate(cfg)
    s = unit_seed(cfg.seed, unit)
    pcfg = _problem_config(cfg)
    types = problem_types(cfg.problems_per_scene, s, pcfg)
    slots: dict[int, object] = {}
    missing = list(range(cfg.problems_per_scene))
    for k in range(cfg.scene_tries):
        if not missing:
            break
        sk = s if k == 0 else unit_seed(s, k)
        scene = scene if k == 0 and scene is not None else generate_scene(sk)
        prefix = f"unit{unit}" if k == 0 else f"unit{unit}s{k}"
        got = sample_problems(
            scene,
            len(missing),
            seed=sk,
            cfg=pcfg,
            name=prefix,
            accept=_expert_accept(Obstacles.from_shapes(scene.obstacles())),
            types=types[missing],
        )
        for p in got:  # f"{prefix}_{index into missing}_{type}"
            _, i, kind = p.name.split("_", 2)
            j = missing[int(i)]
            slots[j] = dataclasses.replace(p, name=f"{prefix}_{j:04d}_{kind}")
        missing = [j for j in missing if j not in slots]
    return [slots[j] for j in sorted(slots)]


def run_unit(cfg: DatagenConfig, unit: int) -> dict:
    """Work unit `unit`: {"unit", "trajectories": columns, "problems": columns, "timing"}.
    Columns are numpy arrays in the shard layout (`genjax.datagen.shards`)."""
    _setup_worker_jax()
    from envs_mjx.assets.scenes import generate_scene
    from envs_mjx.assets.scenes.problems import CollisionChecker as ExactChecker
    from envs_mjx.assets.scenes.problems import problem_type
    from genjax.planning import CheckerConfig, CollisionChecker, ExpertConfig, Obstacles, plan
    from genjax.planning.collision import held_object
    from genjax.planning.pointcloud import sample_obstacle_points, sample_shape_surface
    from genjax.planning.trajectories import Trajectory, relabel, reverse

    cpu0, wall0 = time.process_time(), time.perf_counter()
    s = unit_seed(cfg.seed, unit)
    scene = generate_scene(s)
    scene_s = time.perf_counter() - wall0
    problems = sample_unit_problems(cfg, unit, scene)
    # Problems redrawn in a fresh scene k of the unit (`sample_unit_problems`, name
    # "unit{u}s{k}_...") bring its obstacles: obstacle model, points and exact checker.
    per_scene: dict[str, tuple] = {}
    for p in problems:
        k = p.name.split("_")[0]
        if k not in per_scene:
            o = list(p.obstacles)
            sk = s if k == f"unit{unit}" else unit_seed(s, int(k.split("s")[-1]))
            per_scene[k] = (
                Obstacles.from_shapes(o),
                sample_obstacle_points(o, cfg.obstacle_points, seed=sk),
                ExactChecker(o, None, 0.0) if cfg.exact_recheck else None,
            )
    setup_cpu = time.process_time() - cpu0
    ecfg = ExpertConfig(
        planner=cfg.planner,
        time_limit=cfg.budget,
        max_checks=cfg.max_checks,
        simplify_checks=cfg.simplify_checks,
        seed=1,
    )
    traj_rows, prob_rows = [], []
    for j, p in enumerate(problems):
        c0 = time.process_time()
        kind = problem_type(p)
        obs, obstacle_pts, exact = per_scene[p.name.split("_")[0]]
        checker = CollisionChecker(obs, CheckerConfig(), **held_object(p.in_hand))
        res = plan(checker, np.asarray(p.start), np.asarray(p.goal), ecfg)
        status, accepted = res.status, False
        if res.path is not None:
            sm, cut = _smooth_fitting(res.path, checker)
            if cut:  # only a prefix fits 50 steps of <= 0.1 rad: its end becomes the goal
                res = dataclasses.replace(res, relabelled=True, goal=sm.waypoints[-1].copy())
                status = f"{status}; cut to fit {N_WAYPOINTS} steps"
            accepted = sm.ok
            if not sm.ok:
                status = f"{status}; smoothing: {sm.reason}"
            elif exact is not None:
                exact.set_in_hand(p.in_hand)
                dense = checker.interpolate(sm.waypoints)
                if any(exact.in_collision(q) for q in dense):
                    accepted, status = False, f"{status}; exact recheck: collision"
        if accepted:
            fwd = relabel(Trajectory(np.asarray(p.start), res.goal, sm.waypoints, res.relabelled))
            rng = np.random.default_rng([s, j])
            held = (
                sample_shape_surface(p.in_hand, cfg.in_hand_points, rng)
                if p.in_hand
                else np.zeros((cfg.in_hand_points, 3))
            )
            for t in (fwd, reverse(fwd)):
                body = dataclasses.replace(
                    p, start=tuple(map(float, t.start)), goal=tuple(map(float, t.goal))
                )
                traj_rows.append(
                    {
                        "start": t.start,
                        "goal": t.goal,
                        "trajectory": t.waypoints,
                        "duration": sm.duration,
                        "obstacle_points": obstacle_pts,
                        "in_hand_points": held,
                        "has_in_hand": p.in_hand is not None,
                        "reversed": t.reversed,
                        "relabelled": t.relabelled,
                        "seed": s,
                        "unit": unit,
                        "problem_type": kind,
                        "planner_time": res.planning_time,
                        "planner_status": status,
                        "path_length": _path_length(t.waypoints),
                        "scene_json": json.dumps(body.to_dict()),
                    }
                )
        prob_rows.append(
            {
                "unit": unit,
                "seed": s,
                "problem_type": kind,
                "accepted": accepted,
                "exact": res.exact,
                "relabelled": res.relabelled,
                "planner_status": status,
                "planner_time": res.planning_time,
                "cpu_s": time.process_time() - c0 + setup_cpu / max(len(problems), 1),
                "collision_checks": res.collision_checks,
            }
        )
    return {
        "unit": unit,
        "trajectories": _columns(traj_rows, cfg, TRAJ_SPEC),
        "problems": _columns(prob_rows, cfg, PROB_SPEC),
        "timing": {
            "cpu_s": time.process_time() - cpu0,
            "wall_s": time.perf_counter() - wall0,
            "scene_s": scene_s,
            "setup_cpu_s": setup_cpu,
        },
    }


#: Column dtypes and per-row shapes (strings: object).
TRAJ_SPEC: dict[str, tuple] = {
    "start": (np.float32, (7,)),
    "goal": (np.float32, (7,)),
    "trajectory": (np.float32, (N_WAYPOINTS, 7)),
    "duration": (np.float32, ()),
    "obstacle_points": (np.float32, ("obstacle_points", 3)),
    "in_hand_points": (np.float32, ("in_hand_points", 3)),
    "has_in_hand": (bool, ()),
    "reversed": (bool, ()),
    "relabelled": (bool, ()),
    "seed": (np.int64, ()),
    "unit": (np.int64, ()),
    "problem_type": (object, ()),
    "planner_time": (np.float32, ()),
    "planner_status": (object, ()),
    "path_length": (np.float32, ()),
    "scene_json": (object, ()),
}
PROB_SPEC: dict[str, tuple] = {
    "unit": (np.int64, ()),
    "seed": (np.int64, ()),
    "problem_type": (object, ()),
    "accepted": (bool, ()),
    "exact": (bool, ()),
    "relabelled": (bool, ()),
    "planner_status": (object, ()),
    "planner_time": (np.float32, ()),
    "cpu_s": (np.float32, ()),
    "collision_checks": (np.int64, ()),
}


def _columns(rows: list[dict], cfg: DatagenConfig, spec: dict) -> dict[str, np.ndarray]:
    out = {}
    for k, (dt, shape) in spec.items():
        shape = tuple(getattr(cfg, s) if isinstance(s, str) else s for s in shape)
        if rows:
            out[k] = np.array([r[k] for r in rows], dtype=dt).reshape((len(rows), *shape))
        else:
            out[k] = np.zeros((0, *shape), dtype=dt)
    return out


def _concat(parts: list[dict]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


# ----------------------------------------------------------------------------- executors


def _worker_env() -> dict[str, str]:
    """Environment of Ray worker processes: one XLA thread each (one core per worker), the
    same Panda source and compile cache as the driver."""
    env = {
        "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
        "GENJAX_QUIET_SOURCE": "1",
        "JAX_PLATFORMS": "cpu",
    }
    for k in ("MENAGERIE_ROOT", "GENJAX_CACHE"):
        if os.environ.get(k):
            env[k] = os.environ[k]
    return env


class _InProcess:
    def __init__(self, cfg: DatagenConfig):
        self.cfg, self.queue = cfg, []

    def capacity(self) -> int:
        return 1

    def pending_count(self) -> int:
        return len(self.queue)

    def submit(self, unit: int) -> None:
        self.queue.append(unit)

    def next_done(self) -> dict:
        return run_unit(self.cfg, self.queue.pop(0))

    def close(self) -> None:
        pass


def _init_process_worker(env: dict[str, str]) -> None:
    os.environ.update(env)  # before this process first touches a JAX backend
    import jax

    jax.config.update("jax_platforms", "cpu")


class _Processes:
    """Spawned worker processes of the standard library (one machine, no Ray): the
    fallback where Ray is not installed. Units run as `run_unit` does under Ray."""

    def __init__(self, cfg: DatagenConfig):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self.cfg = cfg
        self.pool = ProcessPoolExecutor(
            cfg.workers,
            mp_context=mp.get_context("spawn"),
            initializer=_init_process_worker,
            initargs=(_worker_env(),),
        )
        self.pending: list = []
        self.slots = cfg.workers * cfg.inflight_per_worker

    def capacity(self) -> int:
        return self.slots

    def pending_count(self) -> int:
        return len(self.pending)

    def submit(self, unit: int) -> None:
        self.pending.append(self.pool.submit(run_unit, self.cfg, unit))

    def next_done(self) -> dict:
        from concurrent.futures import FIRST_COMPLETED, wait

        done: set = set()
        while not done:  # short waits keep Ctrl-C / SIGTERM responsive
            done, _ = wait(self.pending, timeout=1.0, return_when=FIRST_COMPLETED)
        f = next(f for f in self.pending if f in done)
        self.pending.remove(f)
        return f.result()

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)


def _executor(cfg: DatagenConfig):
    """In-process for workers=0 (no Ray address); else Ray or spawned processes."""
    if cfg.workers == 0 and not cfg.ray_address:
        return _InProcess(cfg)
    backend = cfg.backend
    if backend == "auto":
        import importlib.util

        backend = "ray" if cfg.ray_address or importlib.util.find_spec("ray") else "processes"
    if backend == "processes":
        if cfg.ray_address:
            raise ConfigError("backend: 'processes' cannot use ray_address")
        return _Processes(cfg)
    return _Ray(cfg)


class _Ray:
    def __init__(self, cfg: DatagenConfig):
        import ray

        self.ray, self.cfg = ray, cfg
        self.started = False
        if not ray.is_initialized():
            kw = dict(runtime_env={"env_vars": _worker_env()}, log_to_driver=False)
            if cfg.ray_address:
                ray.init(address=cfg.ray_address, **kw)
            else:
                ray.init(num_cpus=max(cfg.workers, 1), include_dashboard=False, **kw)
                self.started = True
        self.task = ray.remote(num_cpus=1, max_retries=3)(run_unit)
        self.cfg_ref = ray.put(cfg)
        self.pending: list = []
        n = cfg.workers or int(ray.cluster_resources().get("CPU", 1))
        self.slots = max(1, n) * cfg.inflight_per_worker

    def capacity(self) -> int:
        return self.slots

    def pending_count(self) -> int:
        return len(self.pending)

    def submit(self, unit: int) -> None:
        self.pending.append(self.task.remote(self.cfg_ref, unit))

    def next_done(self) -> dict:
        done = []
        while not done:  # short waits keep Ctrl-C / SIGTERM responsive
            done, self.pending = self.ray.wait(self.pending, num_returns=1, timeout=1.0)
        return self.ray.get(done[0])

    def close(self) -> None:
        for r in self.pending:
            self.ray.cancel(r, force=True)
        if self.started:
            self.ray.shutdown()


# ----------------------------------------------------------------------------- driver


def generate(
    cfg: DatagenConfig, progress: bool = True, on_shard: Callable[[dict], None] | None = None
) -> dict:
    """Runs (or resumes) the job described by `cfg`; returns a summary dict (units, stored
    trajectories, expert success, CPU seconds). Shards are written in unit order."""
    cfg = validate(cfg)
    writer = ShardWriter(cfg.out, config=cfg.dataset_key())
    summary = {
        "units": writer.units_done,
        "trajectories": writer.num_trajectories,
        "problems": 0,
        "accepted": 0,
        "cpu_s": 0.0,
        "unit_wall_s": 0.0,
        "new_units": 0,
    }
    if writer.num_trajectories >= cfg.num_trajectories:
        writer.mark_complete()
        return summary
    ex = _executor(cfg)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=cfg.num_trajectories,
            initial=writer.num_trajectories,
            unit="traj",
            file=sys.stderr,
            dynamic_ncols=True,
            mininterval=1.0,
        )
    t0 = time.perf_counter()
    next_unit, lo = writer.units_done, writer.units_done
    results: dict[int, dict] = {}
    stored = writer.num_trajectories
    limit = cfg.max_units or sys.maxsize
    try:
        while True:
            while ex.pending_count() < ex.capacity() and next_unit < limit:
                ex.submit(next_unit)
                next_unit += 1
            if ex.pending_count() == 0:
                break
            r = ex.next_done()
            results[r["unit"]] = r
            summary["problems"] += len(r["problems"]["accepted"])
            summary["accepted"] += int(r["problems"]["accepted"].sum())
            summary["cpu_s"] += r["timing"]["cpu_s"]
            summary["unit_wall_s"] += r["timing"]["wall_s"]
            summary["new_units"] += 1
            # Flush contiguous units from `lo`: a full shard, or the unit reaching the target.
            hi, count, done = lo, stored, False
            while hi in results and hi - lo < cfg.shard_size:
                count += len(results[hi]["trajectories"]["start"])
                hi += 1
                if count >= cfg.num_trajectories or hi >= limit:
                    done = True
                    break
            if done or hi - lo == cfg.shard_size:
                parts = [results.pop(u) for u in range(lo, hi)]
                writer.write(
                    (lo, hi),
                    _concat([p["trajectories"] for p in parts]),
                    _concat([p["problems"] for p in parts]),
                    complete=done,
                )
                stored, lo = count, hi
                if on_shard is not None:
                    on_shard(writer.manifest)
            if bar is not None:
                el = time.perf_counter() - t0
                bar.n = min(stored, cfg.num_trajectories)
                bar.set_postfix(
                    {
                        "traj/s": f"{(stored - summary['trajectories']) / max(el, 1e-9):.2f}",
                        "expert": f"{summary['accepted']}/{summary['problems']}",
                        "units": lo,
                    },
                    refresh=False,
                )
                bar.refresh()
            if done:
                break
    finally:
        ex.close()
        if bar is not None:
            bar.close()
    summary.update(
        units=writer.units_done,
        trajectories=writer.num_trajectories,
        wall_s=time.perf_counter() - t0,
    )
    return summary


def _unit_problems_worker(args: tuple) -> list:
    cfg, unit = args
    _setup_worker_jax()
    return sample_unit_problems(cfg, unit)


def generate_problems(
    cfg: DatagenConfig, num_problems: int, out: str, workers: int = 0, progress: bool = False
) -> dict:
    """A problem-JSON evaluation set (`genjax mp-eval --problems`) drawn exactly like the
    dataset's problems (`sample_unit_problems`: same scene generator, type ratios and
    expert-valid starts/goals) from the units of `cfg.seed`, without planning.

    Units 0, 1, ... are taken in order until `num_problems` problems exist (the first
    `num_problems` are kept), so the file is a pure function of (config, num_problems) for
    any `workers` count (0: this process; else that many spawned processes). A seed other
    than the training dataset's gives held-out scenes. Written atomically; returns a summary
    (problems, units, problems per type, wall_s)."""
    from envs_mjx.assets.scenes.problems import problem_type, write_problems

    cfg = validate(cfg)
    if num_problems < 1:
        raise ConfigError(f"num_problems: must be >= 1, got {num_problems}")
    t0 = time.perf_counter()
    got: list = []
    unit = 0
    batch = max(1, workers) * 2
    pool = None
    if workers > 0:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=num_problems, desc="problems", file=sys.stderr)
    try:
        while len(got) < num_problems:
            if cfg.max_units and unit >= cfg.max_units:
                break
            units = list(range(unit, unit + batch))
            if cfg.max_units:
                units = [u for u in units if u < cfg.max_units]
            if not units:
                break
            jobs = [(cfg, u) for u in units]
            results = (
                pool.map(_unit_problems_worker, jobs)
                if pool
                else map(lambda j: sample_unit_problems(*j), jobs)
            )
            for r in results:  # in unit order
                got.extend(r)
            unit = units[-1] + 1
            if bar is not None:
                bar.n = min(len(got), num_problems)
                bar.refresh()
    finally:
        if pool is not None:
            pool.shutdown()
        if bar is not None:
            bar.close()
    problems = got[:num_problems]
    write_problems(out, problems)
    types: dict[str, int] = {}
    for p in problems:
        types[problem_type(p)] = types.get(problem_type(p), 0) + 1
    return {
        "problems": len(problems),
        "units": unit,
        "seed": cfg.seed,
        "types": dict(sorted(types.items())),
        "wall_s": time.perf_counter() - t0,
    }


__all__ = [
    "DatagenConfig",
    "generate",
    "generate_problems",
    "run_unit",
    "sample_unit_problems",
    "unit_seed",
]
