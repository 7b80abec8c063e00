"""Host-side RAPS: per-suite primitive configurations for the peer suites, the JSON phase
tables a peer executes, and the uniformly random primitive policy (the exploration baseline).

The primitive library, its phase tables and hybrid-action parsing live once in
`envs_mjx.raps` (JAX); our own tasks run it in-graph (MJX, or CPU through `CpuEnv`), peers
receive the same tables in their `make` request and execute them with their own controller.
Workspace boxes are in each suite's world frame (robosuite table top z = 0.8; Meta-World's
`hand_low`/`hand_high`; the kitchen's reachable counter region).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from envs_mjx.raps import SUITES, RapsConfig, arg_bounds, make_tables, parse_action, suite_config

#: RAPS settings of the peer suites (positional arguments in metres x pos_scale).
PEER_RAPS: dict[str, dict] = {
    "robosuite": dict(
        default_steps=30,
        pos_scale=0.25,
        workspace_low=(-0.35, -0.4, 0.81),
        workspace_high=(0.35, 0.4, 1.3),
    ),
    "metaworld": dict(
        default_steps=40,
        pos_scale=0.25,
        workspace_low=(-0.5, 0.4, 0.05),
        workspace_high=(0.5, 1.0, 0.5),
    ),
    "kitchen": dict(
        default_steps=40,
        pos_scale=0.3,
        workspace_low=(-1.0, -0.2, 1.4),
        workspace_high=(0.8, 1.2, 2.6),
    ),
}


def peer_config(suite: str, **overrides) -> RapsConfig:
    """The RAPS configuration of peer `suite` (its primitive subset and workspace)."""
    return suite_config(suite, **{**PEER_RAPS[suite], **overrides})


def peer_spec(cfg: RapsConfig) -> dict:
    """JSON-serialisable phase tables + workspace for a peer's `make` request."""
    t = make_tables(cfg)
    tables = {
        f.name: np.asarray(getattr(t, f.name)).tolist()
        for f in dataclasses.fields(t)
        if f.name not in ("max_steps",)
    }
    return {
        "primitives": list(cfg.primitives),
        "tables": tables,
        "workspace_low": list(cfg.workspace_low),
        "workspace_high": list(cfg.workspace_high),
    }


def parse(cfg: RapsConfig, action) -> tuple[int, np.ndarray]:
    """Hybrid action -> (primitive index, physical args [4]) on the host."""
    idx, args = parse_action(cfg, np.asarray(action, np.float32))
    return int(idx), np.asarray(args, np.float64)


def random_primitive(rng: np.random.Generator, cfg: RapsConfig) -> np.ndarray:
    """Uniformly random primitive with arguments uniform over their search space [K + A]."""
    low, high = arg_bounds(cfg)
    onehot = np.eye(cfg.num_primitives, dtype=np.float32)[rng.integers(cfg.num_primitives)]
    return np.concatenate([onehot, rng.uniform(low, high).astype(np.float32)])


__all__ = ["PEER_RAPS", "SUITES", "parse", "peer_config", "peer_spec", "random_primitive"]
