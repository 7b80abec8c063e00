"""PSL-PPO on `psl_pick_place` (grasp a cube, place it on a plate): `full` = 4096 worlds (one
GPU), `quick` = 32 worlds, a few CPU minutes."""

from experiments.psl._common import presets as _presets

ENV = "psl_pick_place"


def presets():
    return _presets()


__all__ = ["ENV", "presets"]
