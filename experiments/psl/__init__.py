"""PSL in MJX: one local policy shared across the stages of a plan, trained with PPO over
batched worlds while a traced Sequencing Module moves the arm between stages (thesis ch.3;
`envs_mjx.psl_tasks`). One file per task; `presets()` returns {preset: {"env": env
overrides, "ppo": PPOConfig overrides}} like `experiments.manipgen`, so `genjax train
psl_pick_place --preset quick` finds them."""

from experiments.psl import nut_peg, pick_place

EXPERIMENTS = {"psl_pick_place": pick_place, "psl_nut_peg": nut_peg}
__all__ = ["EXPERIMENTS", "nut_peg", "pick_place"]
