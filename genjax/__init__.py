"""genjax: the learning side (RL, imitation, planning, deployment) of the project.

Kept import-light on purpose: `genjax.export.load_policy` must work without Flax or the
trainers, so nothing heavy is imported here.
"""

__all__: list[str] = []
