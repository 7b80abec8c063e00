"""Neural MP data engine: Panda sphere collision checking, OMPL expert, smoothing, relabelling,
point clouds."""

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
from genjax.planning.expert import PLANNERS, ExpertConfig, PlanResult, execute_path, plan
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
