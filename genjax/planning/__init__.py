"""Neural MP data engine: Panda sphere collision checking, OMPL expert, smoothing, relabelling."""

from genjax.planning.collision import (
    PANDA_SPHERES,
    CheckerConfig,
    CollisionChecker,
    Obstacles,
    box_sdf,
    sphere_box_distance,
    sphere_sphere_distance,
)
from genjax.planning.expert import PLANNERS, ExpertConfig, PlanResult, execute_path, plan
from genjax.planning.smoothing import ACC_LIMITS, VEL_LIMITS, SmoothedPath, smooth_path
from genjax.planning.trajectories import Trajectory, relabel, reverse, with_reversed

__all__ = [
    "ACC_LIMITS", "PANDA_SPHERES", "PLANNERS", "VEL_LIMITS", "CheckerConfig", "CollisionChecker",
    "ExpertConfig", "Obstacles", "PlanResult", "SmoothedPath", "Trajectory", "box_sdf",
    "execute_path", "plan", "relabel", "reverse", "smooth_path", "sphere_box_distance",
    "sphere_sphere_distance", "with_reversed",
]
