"""Neural MP data engine: Panda sphere collision checking, OMPL expert, smoothing, relabelling,
point clouds.

The OMPL expert (`plan`, `ExpertConfig`, ...) is imported on first use, so the collision
checker and point clouds (used by the policy, TTO and evaluation) work without OMPL."""

import importlib

from genjax.planning.collision import (
    PANDA_SPHERES,
    CheckerConfig,
    CollisionChecker,
    Obstacles,
    box_sdf,
    held_object,
    sphere_box_distance,
    sphere_sphere_distance,
)
from genjax.planning.pointcloud import (
    RobotPointSampler,
    sample_obstacle_points,
    scene_point_cloud,
)
from genjax.planning.smoothing import ACC_LIMITS, VEL_LIMITS, SmoothedPath, smooth_path
from genjax.planning.trajectories import Trajectory, relabel, reverse, with_reversed

__all__ = [
    "ACC_LIMITS",
    "PANDA_SPHERES",
    "PLANNERS",
    "VEL_LIMITS",
    "CheckerConfig",
    "CollisionChecker",
    "ExpertConfig",
    "Obstacles",
    "PlanResult",
    "RobotPointSampler",
    "SmoothedPath",
    "Trajectory",
    "box_sdf",
    "execute_path",
    "held_object",
    "plan",
    "relabel",
    "reverse",
    "sample_obstacle_points",
    "scene_point_cloud",
    "smooth_path",
    "sphere_box_distance",
    "sphere_sphere_distance",
    "with_reversed",
]

_EXPERT = ("PLANNERS", "ExpertConfig", "PlanResult", "execute_path", "plan")


def __getattr__(name: str):
    if name in _EXPERT:
        return getattr(importlib.import_module("genjax.planning.expert"), name)
    raise AttributeError(f"module 'genjax.planning' has no attribute {name!r}")
