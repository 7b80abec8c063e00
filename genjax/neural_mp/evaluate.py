"""Motion-planning evaluator: any planner on problem-JSON problems, M-piNets success.

A planner maps a `Problem` and a time budget to a joint path [T, 7] (or None). The
executed path is the path linearly interpolated so no joint moves more than `resolution`
(0.01 rad) per state; it succeeds (M-piNets) when
  * the final TCP (site `gripper`) is within 1 cm and 15 deg of the goal configuration's,
  * no interpolated state is in collision, checked exactly with CPU MuJoCo
    (`envs_mjx.assets.scenes.problems.CollisionChecker`: robot meshes + in-hand object vs
    obstacles at `collision_distance` (0 = any penetration), plus robot self-collision),
  * no state leaves the joint limits.
Planners: `ompl:<name>` (the data engine's expert, `genjax.planning.expert.plan`, sphere-
model checking, the whole budget; cylinders and meshes by their bounding boxes), `neural-mp:CKPT` (policy + TTO, 100 rollouts) and
`neural-mp-base:CKPT` (one deterministic rollout). Reports hold per-problem results and
aggregates (success, collision and joint-limit rates, planning time; a planner's scene
setup - checker construction and compilation, point-cloud sampling - is reported apart as
`setup_time_s`, not as planning time) and are rewritten
atomically after every problem, so an interrupted evaluation keeps what it finished.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import numpy as np

from envs_mjx.assets.scenes.problems import CollisionChecker as MjChecker
from envs_mjx.assets.scenes.problems import Problem
from envs_mjx.core.config import ConfigError, field, to_dict, validate
from genjax.atomic import write_json


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Success criteria and checking resolution (M-piNets)."""

    position_tolerance: float = field(0.01, doc="final TCP position error allowed (m)", low=0.0)
    orientation_tolerance_deg: float = field(
        15.0, doc="final TCP orientation error allowed (deg)", low=0.0
    )
    collision_distance: float = field(
        0.0,
        doc="robot-obstacle distance below which MuJoCo reports a collision (m); 0 = penetration",
        low=0.0,
    )
    resolution: float = field(0.01, doc="max joint change between checked states (rad)", low=1e-4)
    self_collision: bool = field(True, doc="also count robot self-collisions")
    limit_tolerance: float = field(1e-6, doc="slack on the joint limits (rad)", low=0.0)
    seed: int = field(0, doc="seed of obstacle point sampling and policy rollouts")
    warmup: bool = field(
        True, doc="plan the first problem once untimed (compilation) before timing"
    )


def interpolate(path: np.ndarray, resolution: float) -> np.ndarray:
    """Densified joint path [M, 7]: every waypoint kept, <= `resolution` rad per joint step."""
    path = np.asarray(path, np.float64).reshape(-1, 7)
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        k = max(1, int(np.ceil(np.max(np.abs(b - a)) / resolution)))
        out.append(a + (np.arange(1, k + 1)[:, None] / k) * (b - a))
    return np.concatenate(out)


class _TCP:
    """Host FK of the TCP (jitted JAX kinematics of the same Panda)."""

    def __init__(self):
        from genjax.planning.collision import default_kinematics

        self.kin = default_kinematics()
        self._fk = jax.jit(self.kin.fk)

    def __call__(self, q) -> tuple[np.ndarray, np.ndarray]:
        p, r = self._fk(np.asarray(q, np.float32))
        return np.asarray(p, np.float64), np.asarray(r, np.float64)


def pose_error(tcp: _TCP, q, goal) -> tuple[float, float]:
    """(position error m, orientation error deg) between the TCP poses at q and goal."""
    p, r = tcp(q)
    pg, rg = tcp(goal)
    e = r.T @ rg
    # atan2(|sin|, cos) of the relative rotation: accurate near 0 deg, unlike arccos(cos).
    sin = np.linalg.norm([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]]) / 2.0
    cos = (np.trace(e) - 1.0) / 2.0
    return float(np.linalg.norm(p - pg)), float(np.degrees(np.arctan2(sin, cos)))


def evaluate_path(problem: Problem, path, checker: MjChecker, tcp: _TCP, cfg: EvalConfig) -> dict:
    """Per-problem verdict for `path` [T, 7] (rad) or None (no path)."""
    if path is None or len(path) == 0:
        return {
            "found_path": False,
            "success": False,
            "reached_goal": False,
            "collision": False,
            "joint_limit_violation": False,
        }
    path = np.asarray(path, np.float64)
    dense = interpolate(path, cfg.resolution)
    lo, hi = checker.lower - cfg.limit_tolerance, checker.upper + cfg.limit_tolerance
    in_limits = np.all((dense >= lo) & (dense <= hi), axis=1)
    first_hit = -1
    for i, q in enumerate(dense):
        if checker.in_collision(q):
            first_hit = i
            break
    pos_err, ang_err = pose_error(tcp, path[-1], problem.goal)
    reached = pos_err <= cfg.position_tolerance and ang_err <= cfg.orientation_tolerance_deg
    collision = first_hit >= 0
    violation = not bool(np.all(in_limits))
    return {
        "found_path": True,
        "success": bool(reached and not collision and not violation),
        "reached_goal": bool(reached),
        "collision": bool(collision),
        "joint_limit_violation": violation,
        "position_error_m": pos_err,
        "orientation_error_deg": ang_err,
        "num_waypoints": int(len(path)),
        "num_checked_states": int(len(dense)),
        "first_collision_state": first_hit,
        "joint_path_length_rad": float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))),
    }


# ----------------------------------------------------------------------------- planners

PlanFn = Callable[[Problem, float], tuple[np.ndarray | None, dict]]


def _sphere_obstacles(shapes: Sequence[dict], base_dir: Path | None):
    from genjax.neural_mp.points import bounding_box
    from genjax.planning.collision import Obstacles

    boxes, spheres = [], []
    for s in shapes:
        if s["type"] == "sphere":
            spheres.append((s["position"], s["radius"]))
        else:  # boxes exactly; cylinders and meshes by their bounding boxes (conservative)
            boxes.append(bounding_box(s, base_dir))
    return Obstacles.make(boxes, spheres)


def ompl_planner(
    name: str, base_dir: str | Path | None = None, stop_at_first_solution: bool = False
) -> PlanFn:
    """`ompl:<name>`: the data engine's OMPL expert with the whole budget."""
    from genjax.neural_mp.points import bounding_box
    from genjax.planning.collision import CollisionChecker
    from genjax.planning.expert import PLANNERS, ExpertConfig, plan

    if name not in PLANNERS:
        raise ConfigError(f"planner: unknown OMPL planner {name!r} (have: {list(PLANNERS)})")
    bd = None if base_dir is None else Path(base_dir)

    def run(problem: Problem, budget: float):
        t0 = time.perf_counter()
        held = None if problem.in_hand is None else bounding_box(problem.in_hand, bd)
        checker = CollisionChecker(_sphere_obstacles(problem.obstacles, bd), held_box=held)
        for k in range(7):  # compile the checker's batch buckets (1, 4, ..., 4096) off the budget
            checker.distance(np.zeros((4**k, 7), np.float32))
        setup = time.perf_counter() - t0
        res = plan(
            checker,
            problem.start,
            problem.goal,
            ExpertConfig(
                planner=name, time_limit=budget, stop_at_first_solution=stop_at_first_solution
            ),
        )
        info = {
            "status": res.status,
            "exact": res.exact,
            "relabelled": res.relabelled,
            "collision_checks": res.collision_checks,
            "setup_time_s": setup,
        }
        return (res.path if res.path is not None else None), info

    return run


def neural_planner(
    ckpt: str, base: bool = False, tto=None, seed: int = 0, base_dir: str | Path | None = None
) -> PlanFn:
    """`neural-mp:CKPT` (TTO) or `neural-mp-base:CKPT` (one deterministic rollout)."""
    from genjax.neural_mp.export import load_policy
    from genjax.neural_mp.points import (
        IN_HAND_POINTS,
        bounding_box,
        in_hand_points,
        obstacle_points,
    )
    from genjax.neural_mp.rollout import NeuralMPPlanner, TTOConfig

    params, model_cfg, kind = load_policy(ckpt)
    tto = tto or TTOConfig()
    if base:
        tto = dataclasses.replace(tto, num_rollouts=1, stochastic=False)
    planner = NeuralMPPlanner(params, model_cfg, tto, robot_points_kind=kind)

    def run(problem: Problem, budget: float):
        del budget  # the policy's cost is fixed; `within_budget` reports it
        t0 = time.perf_counter()
        obs = obstacle_points(problem.obstacles, model_cfg.num_obstacle_points, seed, base_dir)
        ih = box = None
        if problem.in_hand is not None:
            local = dict(problem.in_hand)
            ih = in_hand_points(local, IN_HAND_POINTS, seed, base_dir)
            box = bounding_box(local, base_dir)
        setup = time.perf_counter() - t0
        out = planner.plan(problem.start, problem.goal, obs, ih, box, seed)
        return out.path, {
            "tto_reached": out.reached,
            "tto_score": out.score,
            "tto_num_reached": out.num_reached,
            "setup_time_s": setup,
        }

    return run


def make_planner(
    spec: str, cfg: EvalConfig, base_dir: str | Path | None = None, tto=None
) -> PlanFn:
    """Planner from its command-line spec (`ompl:NAME`, `neural-mp:CKPT`, `neural-mp-base:CKPT`)."""
    kind, _, arg = spec.partition(":")
    if not arg:
        raise ConfigError(f"planner: expected KIND:ARG, got {spec!r}")
    if kind == "ompl":
        return ompl_planner(arg, base_dir)
    if kind in ("neural-mp", "neural-mp-base"):
        return neural_planner(
            arg, base=kind == "neural-mp-base", tto=tto, seed=cfg.seed, base_dir=base_dir
        )
    raise ConfigError(f"planner: kind must be ompl, neural-mp or neural-mp-base, got {kind!r}")


# ----------------------------------------------------------------------------- runs


def aggregate(results: list[dict]) -> dict:
    n = len(results)
    if n == 0:
        return {"num_problems": 0}
    rate = lambda k: float(np.mean([bool(r.get(k, False)) for r in results]))
    times = np.array([r["planning_time_s"] for r in results], float)
    return {
        "num_problems": n,
        "success_rate": rate("success"),
        "found_path_rate": rate("found_path"),
        "reached_goal_rate": rate("reached_goal"),
        "collision_rate": rate("collision"),
        "joint_limit_violation_rate": rate("joint_limit_violation"),
        "within_budget_rate": rate("within_budget"),
        "mean_planning_time_s": float(times.mean()),
        "median_planning_time_s": float(np.median(times)),
        "max_planning_time_s": float(times.max()),
    }


def run_evaluation(
    problems: Sequence[Problem],
    planner: PlanFn,
    budget: float,
    cfg: EvalConfig | None = None,
    out: str | Path | None = None,
    planner_name: str = "",
    base_dir: str | Path | None = None,
    progress: Callable[[int, dict], None] | None = None,
    done: Sequence[dict] = (),
) -> dict:
    """Plans and scores every problem; returns (and writes to `out`) the report. `done`:
    results of an interrupted run of the same problems (kept; their problems are skipped)."""
    cfg = validate(cfg or EvalConfig())
    tcp = _TCP()
    checkers: dict[str, MjChecker] = {}
    names = {p.name for p in problems}
    results: list[dict] = [dict(r) for r in done if r.get("name") in names]
    skip = {r["name"] for r in results}
    problems = [p for p in problems if p.name not in skip]
    report = {
        "planner": planner_name,
        "budget_s": budget,
        "config": to_dict(cfg),
        "problems": results,
        "aggregate": aggregate(results),
    }
    if cfg.warmup and problems:
        planner(problems[0], budget)
    for i, p in enumerate(problems, start=len(results)):
        t0 = time.perf_counter()
        try:
            path, info = planner(p, budget)
            error = None
        except Exception as e:  # noqa: BLE001 - a planner crash is a failed problem, reported
            path, info, error = None, {}, f"{type(e).__name__}: {e}"
        dt = time.perf_counter() - t0
        setup = float(info.pop("setup_time_s", 0.0))
        dt -= setup  # scene setup (checker build/compile, point sampling) is not planning
        key = json.dumps([p.obstacles, p.in_hand], sort_keys=True)
        if key not in checkers:
            if len(checkers) > 8:
                checkers.clear()
            checkers[key] = MjChecker(
                p.obstacles,
                p.in_hand,
                cfg.collision_distance,
                base_dir=base_dir,
                self_collision=cfg.self_collision,
            )
        r = {
            "name": p.name,
            **evaluate_path(p, path, checkers[key], tcp, cfg),
            "planning_time_s": dt,
            "setup_time_s": setup,
            "within_budget": dt <= budget,
            **info,
        }
        if error:
            r["error"] = error
        results.append(r)
        report["aggregate"] = aggregate(results)
        if out is not None:
            write_json(out, report, indent=1)
        if progress is not None:
            progress(i, r)
    return report


__all__ = [
    "EvalConfig",
    "aggregate",
    "evaluate_path",
    "interpolate",
    "make_planner",
    "neural_planner",
    "ompl_planner",
    "pose_error",
    "run_evaluation",
]
