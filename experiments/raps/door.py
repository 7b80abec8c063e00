"""RAPS-PPO on the hinged-door replica (`raps_door`): `full` = 2048 worlds (one GPU),
`small` = 64 worlds, a few CPU minutes."""

from experiments.raps._common import presets

ENV = "raps_door"
__all__ = ["ENV", "presets"]
