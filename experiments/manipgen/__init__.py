"""ManipGen local-skill experiments (PPO experts): one module per skill with presets."""

import importlib

from experiments.manipgen import pick

SKILLS = {"pick": pick}
SKILLS["place"] = importlib.import_module("experiments.manipgen.place")
# Articulated skills (module `open` would shadow the builtin if imported by name here).
SKILLS.update(
    {
        n: importlib.import_module(f"experiments.manipgen.{n}")
        for n in ("grasp_handle", "open", "close")
    }
)

__all__ = ["SKILLS", "pick"]
