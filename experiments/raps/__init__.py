"""RAPS-PPO in MJX: a high-level PPO policy over parameterised primitives (thesis ch.2) on
the lift and door replicas (`envs_mjx.raps_tasks`). One file per task; `presets()` returns
{preset: {"env": env overrides, "raps": RapsConfig overrides, "ppo": PPOConfig overrides}}."""

from experiments.raps import door, lift

EXPERIMENTS = {"raps_lift": lift, "raps_door": door}
__all__ = ["EXPERIMENTS", "door", "lift"]
