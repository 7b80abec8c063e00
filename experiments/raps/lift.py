"""RAPS-PPO on the block-lift replica (`raps_lift`): `full` = 2048 worlds (one GPU),
`small` = 64 worlds, a few CPU minutes."""

from experiments.raps._common import presets

ENV = "raps_lift"
__all__ = ["ENV", "presets"]
