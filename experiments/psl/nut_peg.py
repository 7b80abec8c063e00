"""PSL-PPO on `psl_nut_peg` (grasp a square nut by its handle, lower it around a peg): `full`
= 4096 worlds (one GPU), `quick` = 32 worlds, a few CPU minutes."""

from experiments.psl._common import presets as _presets

ENV = "psl_nut_peg"


def presets():
    return _presets()


__all__ = ["ENV", "presets"]
