"""Sensors rendered inside the jitted rollout: wrist depth + target segmentation (ray cast)
and the distillation student's observation wrapper."""

from envs_mjx.sensors.camera import (
    CameraConfig,
    RayScene,
    ReferenceRenderer,
    make_ray_scene,
    pixel_directions,
    render,
    rendered_geoms,
)
from envs_mjx.sensors.student import PROPRIO_SIZE, StudentObsWrapper, student_image

__all__ = [
    "PROPRIO_SIZE",
    "CameraConfig",
    "RayScene",
    "ReferenceRenderer",
    "StudentObsWrapper",
    "make_ray_scene",
    "pixel_directions",
    "render",
    "rendered_geoms",
    "student_image",
]
