"""Deployment: the CPU MuJoCo adapter, policy replay, RAPS on CPU and the peer-suite bridges
(robosuite, Meta-World, FrankaKitchen) running in their own managed venvs. Imports are lazy
so `genjax peers ...` starts without loading JAX or MuJoCo."""

from __future__ import annotations

__all__ = ["CpuEnv", "run_episode"]


def __getattr__(name: str):
    if name in __all__:
        from genjax.deploy import adapter

        return getattr(adapter, name)
    raise AttributeError(name)
