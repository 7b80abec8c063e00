"""OMPL planning expert for Neural MP data: 7-D joint-space plans with hindsight relabelling.

The thesis expert is AIT* (20-80 s budgets, 1 cm collision distance). PyPI `ompl` 2.0.1 has
no AIT* (ompl 1.7.0 does, with the older Python API), so the planner is configurable among
what 2.0.1 ships; the default, BIT*, is AIT*'s closest relative (informed, batch-sampled,
asymptotically optimal). State validity comes from `collision.CollisionChecker`; edges are
checked by a custom `MotionValidator` that densifies each edge to `checker.cfg.resolution`
and tests all its states in one batched call. Approximate solutions are kept: the path is
executed (interpolated and re-checked) and its reached state becomes the goal (hindsight
relabelling, thesis ch.5).

Determinism. A wall-clock budget makes plans depend on machine load. `max_checks` is a
deterministic budget instead: planning (and simplification, `simplify_checks`) stops after
that many collision-checked configurations, and `seed` resets OMPL's seed generator before
the planner is built, so the same problem gives the same path in any process (the data
engine relies on this). `time_limit` then only caps a runaway plan (status ends in
"(time cap)" when it fired: the one non-deterministic outcome).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import ompl.base as ob
import ompl.geometric as og
import ompl.util as ou

from envs_mjx.core import config as cfg_lib
from genjax.planning.collision import CollisionChecker

#: Planners of ompl 2.0.1 offered here. RRTConnect never reports approximate solutions.
PLANNERS = (
    "BITstar",
    "AORRTC",
    "RRTConnect",
    "RRT",
    "RRTstar",
    "InformedRRTstar",
    "PRMstar",
    "FMT",
)


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Planner settings."""

    planner: str = cfg_lib.field("BITstar", doc="OMPL 2.0.1 geometric planner.", choices=PLANNERS)
    time_limit: float = cfg_lib.field(5.0, doc="Planning budget per problem (s).", low=0.01)
    stop_at_first_solution: bool = cfg_lib.field(
        False,
        doc="Return as soon as an exact solution exists (else use the whole budget to improve it).",
    )
    simplify: bool = cfg_lib.field(
        True, doc="Shortcut-simplify the solution path (OMPL PathSimplifier)."
    )
    goal_threshold: float = cfg_lib.field(
        1e-3, doc="Joint-space distance counting as reaching the goal (rad).", low=0.0
    )
    max_checks: int = cfg_lib.field(
        0,
        doc="Deterministic budget: stop planning after this many collision-checked configurations (0: wall-clock time_limit only).",
        low=0,
    )
    simplify_checks: int = cfg_lib.field(
        20000, doc="With max_checks: collision-check budget of the path simplification.", low=0
    )
    seed: int = cfg_lib.field(
        -1,
        doc="Reset OMPL's seed generator to this value before planning (-1: leave it; needed for reproducible plans).",
        low=-1,
    )


@dataclasses.dataclass(frozen=True)
class PlanResult:
    """One expert plan.

    path: float64 [T, 7] joint waypoints (rad) from start to `goal`, None when nothing usable
    was found; goal: [7] the goal the path reaches (the relabelled one when `relabelled`).
    """

    path: np.ndarray | None
    goal: np.ndarray
    exact: bool
    relabelled: bool
    planning_time: float
    collision_checks: int
    status: str
    planner: str


class _BatchMotionValidator(ob.MotionValidator):
    """Edge check: densify to the checker's resolution, test all states in one batch."""

    def __init__(self, si, checker: CollisionChecker):
        super().__init__(si)
        self.checker = checker

    def checkMotion(self, s1, s2):  # noqa: N802  (OMPL's name)
        a = np.array([s1[i] for i in range(7)])
        b = np.array([s2[i] for i in range(7)])
        return self.checker.check_motion(a, b)


def _state(space, q):
    s = space.allocState()
    for i in range(7):
        s[i] = float(q[i])
    return s


def plan(checker: CollisionChecker, start, goal, cfg: ExpertConfig | None = None) -> PlanResult:
    """Plans from `start` to `goal` (float [7], rad) around the checker's obstacles."""
    cfg = cfg_lib.validate(cfg or ExpertConfig())
    start, goal = np.asarray(start, np.float64), np.asarray(goal, np.float64)
    n0 = checker.n_checks
    fail = dict(
        path=None, goal=goal, exact=False, relabelled=False, planning_time=0.0, planner=cfg.planner
    )
    ok = checker.check(np.stack([start, goal]))
    if not ok[0] or not ok[1]:
        return PlanResult(
            **fail,
            collision_checks=checker.n_checks - n0,
            status="invalid start" if not ok[0] else "invalid goal",
        )

    if cfg.seed >= 0:
        # OMPL seeds each RNG it creates from one generator; a later setSeed only rewinds that
        # generator to the process's first seed (logging an error, silenced here). So every
        # plan passes the same seed and starts from the same RNG stream in any process.
        ou.setLogLevel(ou.LogLevel.LOG_NONE)
        ou.RNG.setSeed(int(cfg.seed) or 1)
    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    space = ob.RealVectorStateSpace(7)
    bounds = ob.RealVectorBounds(7)
    for i in range(7):
        bounds.setLow(i, float(checker.lower[i]))
        bounds.setHigh(i, float(checker.upper[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    si = ss.getSpaceInformation()
    ss.setStateValidityChecker(lambda s: bool(checker.check(np.array([s[i] for i in range(7)]))[0]))
    validator = _BatchMotionValidator(si, checker)
    si.setMotionValidator(validator)
    ss.setStartAndGoalStates(_state(space, start), _state(space, goal), cfg.goal_threshold)
    planner = getattr(og, cfg.planner)(si)
    ss.setPlanner(planner)
    ss.setup()

    t0 = time.perf_counter()
    capped = [False]
    n_base = [checker.n_checks]

    def budget(limit: int):
        def done() -> bool:
            if time.perf_counter() - t0 > cfg.time_limit:
                capped[0] = True
                return True
            return checker.n_checks - n_base[0] >= limit

        return ob.PlannerTerminationCondition(done)

    ptc = (
        budget(cfg.max_checks)
        if cfg.max_checks > 0
        else ob.timedPlannerTerminationCondition(cfg.time_limit)
    )
    if cfg.stop_at_first_solution:
        ptc = ob.plannerOrTerminationCondition(
            ptc, ob.exactSolnPlannerTerminationCondition(ss.getProblemDefinition())
        )
    status = ss.solve(ptc)
    if cfg.simplify and ss.haveSolutionPath():
        if cfg.max_checks > 0:
            n_base[0] = checker.n_checks
            ss.simplifySolution(budget(cfg.simplify_checks))
        else:  # wall-clock mode: simplification shares the budget (planning time <= budget)
            left = cfg.time_limit - (time.perf_counter() - t0)
            if left > 0:
                ss.simplifySolution(min(1.0, left))
    status = str(status) + (" (time cap)" if capped[0] else "")
    elapsed = time.perf_counter() - t0
    if not ss.haveSolutionPath():
        return PlanResult(
            **{**fail, "planning_time": elapsed},
            collision_checks=checker.n_checks - n0,
            status=str(status),
        )
    p = ss.getSolutionPath()
    path = np.array([[p.getState(k)[i] for i in range(7)] for k in range(p.getStateCount())])
    exact = bool(ss.haveExactSolutionPath())
    path, reached = execute_path(checker, path)
    relabelled = not exact or not np.allclose(reached, goal, atol=cfg.goal_threshold)
    if exact and not relabelled:
        path[-1] = goal
    return PlanResult(
        path=path,
        goal=path[-1].copy(),
        exact=exact,
        relabelled=relabelled,
        planning_time=elapsed,
        collision_checks=checker.n_checks - n0,
        status=str(status),
        planner=cfg.planner,
    )


def execute_path(checker: CollisionChecker, path) -> tuple[np.ndarray, np.ndarray]:
    """Executes a joint path [T, 7] at the checker's resolution and stops before the first
    colliding state. Returns (the executed waypoints [T', 7], the reached state [7])."""
    path = np.asarray(path, np.float64)
    dense = checker.interpolate(path)
    free = checker.check(dense)
    if free.all():
        return path.copy(), path[-1].copy()
    last = int(np.argmin(free)) - 1  # index of the last free state before the first collision
    last = max(last, 0)
    # Keep the original waypoints passed before `last`, then the reached state.
    seg = (
        np.cumsum(
            [1]
            + [
                max(1, int(np.ceil(np.max(np.abs(b - a)) / checker.cfg.resolution)))
                for a, b in zip(path[:-1], path[1:], strict=True)
            ]
        )
        - 1
    )
    kept = path[seg < last]
    out = np.concatenate([kept, dense[last : last + 1]])
    return out, dense[last].copy()
