"""Articulated assets for ManipGen's grasp_handle/open/close: procedural handles on cuboid
doors and drawers (host-side topology, per-world traced continuous parameters)."""

from envs_mjx.assets.articulated.cabinets import (
    ArticulatedConfig,
    ArticulatedIds,
    add_articulated,
    add_articulated_set,
    articulated_ids,
    make_randomization_fn,
    sample_placement,
    sample_world_params,
)
from envs_mjx.assets.articulated.handle_set import (
    HandleLayout,
    HandleSet,
    HandleTable,
    build_handle_set,
    make_handle_set,
)
from envs_mjx.assets.articulated.handles import (
    HANDLE_FAMILIES,
    HandleAsset,
    make_handle,
    sample_handle_grasps,
)

__all__ = [
    "HANDLE_FAMILIES",
    "ArticulatedConfig",
    "ArticulatedIds",
    "HandleAsset",
    "HandleLayout",
    "HandleSet",
    "HandleTable",
    "add_articulated",
    "add_articulated_set",
    "articulated_ids",
    "build_handle_set",
    "make_handle",
    "make_handle_set",
    "make_randomization_fn",
    "sample_handle_grasps",
    "sample_placement",
    "sample_world_params",
]
