"""ManipGen local skills, one task per module; importing this package registers them."""

from envs_mjx.skills import pick  # noqa: F401
