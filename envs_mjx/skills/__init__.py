"""ManipGen local skills, one task per module; importing this package registers them."""

from envs_mjx import psl_tasks, raps_tasks  # noqa: F401  (registers psl_* / raps_lift, raps_door)
from envs_mjx.skills import articulate, grasp_handle, pick, place  # noqa: F401
