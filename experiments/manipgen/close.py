"""PPO expert for the ManipGen close skill (door or drawer handle, `asset.kind`).

Same presets as the open skill (`experiments.manipgen.open`); only the env differs.
"""

from __future__ import annotations

import importlib

# `open` would shadow the builtin if imported by name.
presets = importlib.import_module("experiments.manipgen.open").presets

ENV = "close"
