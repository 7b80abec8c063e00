"""ManipGen local-skill experiments (PPO experts): one module per skill with presets."""

from experiments.manipgen import pick

SKILLS = {"pick": pick}

__all__ = ["SKILLS", "pick"]
