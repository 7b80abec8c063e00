"""Procedural and loaded assets for the skills (ManipGen objects; handles/doors to follow).

Host-side only: building assets makes a new MjSpec/model; nothing here is traced by JAX.
"""

from envs_mjx.assets.objects import (
    FAMILIES,
    PRIMITIVE_FAMILIES,
    CollisionPart,
    GraspConfig,
    Grasps,
    ObjectAsset,
    ObjectConfig,
    add_object,
    farthest_point_sampling,
    filter_grasps,
    generate_objects,
    load_mesh_folder,
    make_object,
    sample_antipodal_grasps,
)

__all__ = [
    "FAMILIES",
    "PRIMITIVE_FAMILIES",
    "CollisionPart",
    "GraspConfig",
    "Grasps",
    "ObjectAsset",
    "ObjectConfig",
    "add_object",
    "farthest_point_sampling",
    "filter_grasps",
    "generate_objects",
    "load_mesh_folder",
    "make_object",
    "sample_antipodal_grasps",
]
