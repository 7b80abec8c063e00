"""Physics backend selection: `mjx.put_model` for `impl="jax"` or MuJoCo Warp.

MuJoCo Warp runs each MJX call as a Warp kernel sequence behind a JAX FFI callback, and
`graph_mode` says who captures that sequence as a CUDA graph. MJX's default on a GPU is
`WARP` (Warp captures one graph per distinct set of buffer addresses and keeps the last 32);
`WARP_STAGED` captures once per call site against staging buffers and copies in and out;
`NONE` launches the kernels without any graph (slowest, nothing cached). `auto` keeps MJX's
choice (`WARP` on a GPU, `JAX` on warp's CPU device)."""

from __future__ import annotations

import copy

import mujoco
from mujoco import mjx

from envs_mjx.core.config import ConfigError

WARP_GRAPH_MODES = ("auto", "warp", "warp_staged", "none")


def put_model(m: mujoco.MjModel, impl: str, warp_graph_mode: str = "auto") -> mjx.Model:
    """`mjx.put_model(m, impl=impl)`, with MuJoCo Warp's CUDA-graph mode when impl='warp'."""
    _check(warp_graph_mode)
    if impl == "warp":
        from envs_mjx.core import warp_streams

        warp_streams.ensure()  # before any FFI call wraps XLA's stream (see warp_streams)
    if impl != "warp" or warp_graph_mode == "auto":
        return mjx.put_model(m, impl=impl)
    return mjx.put_model(m, impl=impl, graph_mode=_mode(warp_graph_mode))


def _check(warp_graph_mode: str) -> None:
    if warp_graph_mode not in WARP_GRAPH_MODES:
        raise ConfigError(f"warp_graph_mode: {warp_graph_mode!r} is not one of {WARP_GRAPH_MODES}")


def _mode(warp_graph_mode: str):
    import warp as wp

    return getattr(wp.JaxCallableGraphMode, warp_graph_mode.upper())


def with_warp_graph_mode(env, warp_graph_mode: str):
    """A shallow copy of the unwrapped task `env` whose MuJoCo Warp model runs under another
    graph mode (everything else shared); `env` itself when it is not on `impl="warp"` or
    the mode is `auto`. The graph mode is static model data, so programs traced with the
    copy are separate programs (e.g. an evaluator without CUDA graphs beside a trainer with
    them)."""
    _check(warp_graph_mode)
    base = env.unwrapped
    m = getattr(base, "mjx_model", None)
    if m is None or m.impl.value != "warp" or warp_graph_mode == "auto":
        return base
    out = copy.copy(base)
    impl = m.opt._impl.replace(graph_mode=_mode(warp_graph_mode))
    out.mjx_model = m.replace(opt=m.opt.replace(_impl=impl))
    return out
