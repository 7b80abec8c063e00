"""On-device image augmentations (jit/vmap-able, parameters in `AugmentConfig`)."""

from genjax.augment.depth import (
    AugmentConfig,
    augment_batch,
    augment_depth,
    augment_mask,
    augment_student_image,
    center_crop,
    edge_noise,
    erase_rectangle,
    hole_mask,
    random_crop,
    random_holes,
    shift_mask,
)

__all__ = [
    "AugmentConfig",
    "augment_batch",
    "augment_depth",
    "augment_mask",
    "augment_student_image",
    "center_crop",
    "edge_noise",
    "erase_rectangle",
    "hole_mask",
    "random_crop",
    "random_holes",
    "shift_mask",
]
