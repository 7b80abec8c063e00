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


class DataMaker:
    """A fresh `mjx.Data` for one world of a batch: call it inside the traced reset. MJX-jax:
    one Data made here and reused (a jit constant). MuJoCo Warp: made at each call from the
    MjModel (host arrays, a jit constant too) with one contact buffer for every world of the
    batch, `naconmax` contacts in all (0: 48 per world x 8192; warp's own default holds one
    world's), and `njmax` constraint rows per world (0: 256). `kwargs` may be swapped for a
    while (a batch of another size, e.g. a grasp check's chunk of worlds)."""

    def __init__(self, m: mujoco.MjModel, impl: str, naconmax: int = 0, njmax: int = 0):
        self.m, self.impl = m, impl
        warp = impl == "warp"
        self.kwargs = dict(naconmax=naconmax or 48 * 8192, njmax=njmax or 256) if warp else {}
        self.data0 = None if warp else mjx.make_data(m, impl=impl)

    def __call__(self) -> mjx.Data:
        if self.data0 is not None:
            return self.data0
        return mjx.make_data(self.m, impl=self.impl, **self.kwargs)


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


def mocap_parents(m: mujoco.MjModel) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(body ids, their mocap ids) of the mocap bodies that carry child bodies (a door's
    root, say): those `follow_mocap` has to place for MJX `impl="jax"`."""
    import numpy as np

    has_child = np.zeros(m.nbody, bool)
    has_child[m.body_parentid[1:]] = True
    bodies = np.flatnonzero((m.body_mocapid >= 0) & has_child)
    return tuple(int(b) for b in bodies), tuple(int(m.body_mocapid[b]) for b in bodies)


def follow_mocap(model: mjx.Model, data: mjx.Data, bodies, mocap_ids) -> mjx.Model:
    """`model` with each of `bodies` (mocap bodies with children, `mocap_parents`) at `data`'s
    mocap pose, for MJX `impl="jax"`: its kinematics lays out the body tree from the model's
    `body_pos`/`body_quat` and only afterwards sets the mocap bodies' own poses, so their
    children stayed where the model put them (measured: every grasp_handle door's handle at
    the model's 0.4 m height while its root moved; C MuJoCo and MuJoCo Warp move the
    children). A mocap body is a child of the world, so its `body_pos`/`body_quat` are world
    poses. `model` itself on MuJoCo Warp or with no such body."""
    if not bodies or model.impl.value != "jax":
        return model
    import jax.numpy as jnp

    b, i = jnp.asarray(bodies), jnp.asarray(mocap_ids)
    quat = data.mocap_quat[i]
    quat = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)
    return model.tree_replace(
        {
            "body_pos": model.body_pos.at[b].set(data.mocap_pos[i]),
            "body_quat": model.body_quat.at[b].set(quat),
        }
    )
