"""CPU MuJoCo counterpart of any `envs_mjx` env: same model, same task functions.

`CpuEnv(env)` runs the env's own `reset` / `step` (observation, reward, success, scripted
terminal phase, RAPS wrapper: one source of truth) as JAX-on-CPU programs in which every
`mjx.step` / `mjx.forward` call is replaced by a host callback into C MuJoCo on one
`mujoco.MjData` built from the env's `mj_model`. The callback writes the integration state
(qpos, qvel, act, ctrl, mocap, warm start, applied forces, time) into the MjData, calls
`mj_step` / `mj_forward`, and hands back an `mjx.Data` whose public fields (xpos, qfrc_bias,
qfrc_constraint, sensordata, ...) are the C results - the host-side equivalent of
`mjx.put_data` without its per-call device transfers (15 ms -> ~0.1 ms here). MJX-private
fields (the padded contact list and constraint rows) are refreshed only with
`sync_private=True` (the full `mjx.put_data`, slow); the tasks in this repository read only
public fields.

The swap is done while tracing (`mujoco.mjx.step` / `forward` are patched under a lock for
the duration of `jax.jit(...).lower`), so it applies to code that calls `mjx.step(model, d)`
through the module attribute, as every env here does. Per-world model randomisation
(`VmapWrapper(randomization_fn=...)`) has no CPU counterpart: the CPU world uses `mj_model`.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs_mjx.core.env import Env, State

_PATCH_LOCK = threading.Lock()
#: MjData fields that define the next step (mjSTATE_INTEGRATION plus the controls).
_STATE_FIELDS = (
    "qpos",
    "qvel",
    "act",
    "ctrl",
    "mocap_pos",
    "mocap_quat",
    "qacc_warmstart",
    "qfrc_applied",
    "xfrc_applied",
)


class _HostPhysics:
    """Host callbacks `step(m, data) -> data`, `forward(m, data) -> data` on one MjData.

    Only the integration state crosses into the callback and one packed float buffer plus
    one int buffer come back (each transferred array costs a device put); fields C MuJoCo
    does not produce in MJX's layout pass through from the input unchanged.
    """

    def __init__(self, mj_model: mujoco.MjModel, sync_private: bool):
        self.m = mj_model
        self.d = mujoco.MjData(mj_model)
        self.sync_private = sync_private
        mujoco.mj_forward(self.m, self.d)
        template = mjx.put_data(self.m, self.d, impl="jax")
        paths, self.treedef = jax.tree_util.tree_flatten_with_path(template)
        self._template = [np.asarray(leaf) for _, leaf in paths]
        names = [
            ".".join(str(getattr(k, "name", getattr(k, "key", k))) for k in p) for p, _ in paths
        ]
        self._state_idx = [names.index(f) for f in _STATE_FIELDS + ("time",)]
        # leaf -> MjData attribute copied back each call (same element count), else None.
        self._source: list[str | None] = []
        for name, leaf in zip(names, self._template, strict=True):
            attr = name.removeprefix("_impl.")
            ok = (
                "." not in attr
                and hasattr(self.d, attr)
                and np.size(getattr(self.d, attr)) == leaf.size
            )
            self._source.append(attr if (ok or sync_private) else None)
        self._groups = {}
        for kind, dt in (("f", np.float32), ("i", np.int32)):
            idx = [
                i
                for i, src in enumerate(self._source)
                if src is not None and self._template[i].dtype.kind == kind
            ]
            sizes = [self._template[i].size for i in idx]
            self._groups[kind] = (idx, np.cumsum([0] + sizes), dt)
        self.steps = 0

    def _read(self, leaves) -> None:
        for f, x in zip(_STATE_FIELDS, leaves[:-1], strict=True):  # last: time
            dst = getattr(self.d, f)
            dst[...] = np.asarray(x).reshape(dst.shape)
        self.d.time = float(np.asarray(leaves[-1]))

    def _write(self) -> tuple[np.ndarray, np.ndarray]:
        if self.sync_private:
            vals = [
                np.asarray(x) for x in jax.tree.leaves(mjx.put_data(self.m, self.d, impl="jax"))
            ]
        else:
            vals = None
        out = []
        for kind in ("f", "i"):
            idx, offs, dt = self._groups[kind]
            buf = np.empty(int(offs[-1]), dt)
            for j, i in enumerate(idx):
                v = vals[i] if vals is not None else getattr(self.d, self._source[i])
                buf[offs[j] : offs[j + 1]] = np.ravel(v)
            out.append(buf)
        return out[0], out[1]

    def _host(self, fn: Callable, *leaves):
        self._read(leaves)
        fn(self.m, self.d)
        self.steps += fn is mujoco.mj_step
        return self._write()

    def _call(self, fn: Callable, data: mjx.Data) -> mjx.Data:
        leaves = jax.tree.leaves(data)
        shapes = tuple(
            jax.ShapeDtypeStruct((int(self._groups[k][1][-1]),), self._groups[k][2]) for k in "fi"
        )
        bufs = jax.pure_callback(
            lambda *x: self._host(fn, *x), shapes, *[leaves[i] for i in self._state_idx]
        )
        leaves = list(leaves)
        for kind, buf in zip("fi", bufs, strict=True):
            idx, offs, _ = self._groups[kind]
            for j, i in enumerate(idx):
                t = self._template[i]
                leaves[i] = (
                    buf[int(offs[j]) : int(offs[j + 1])].reshape(t.shape).astype(leaves[i].dtype)
                )
        return jax.tree.unflatten(self.treedef, leaves)

    def step(self, model, data):  # signature of mjx.step
        return self._call(mujoco.mj_step, data)

    def forward(self, model, data):  # signature of mjx.forward
        return self._call(mujoco.mj_forward, data)


@contextlib.contextmanager
def cpu_physics(physics: _HostPhysics):
    """While active, `mjx.step` / `mjx.forward` trace to C MuJoCo host callbacks."""
    with _PATCH_LOCK:
        old = mjx.step, mjx.forward
        mjx.step, mjx.forward = physics.step, physics.forward
        try:
            yield
        finally:
            mjx.step, mjx.forward = old


class CpuEnv:
    """One world of `env` (unbatched) stepped by C MuJoCo on the host CPU.

    `reset(key) -> State`, `step(state, action) -> State` (the env's `step`, terminal phase
    included) and `policy_step`; states are ordinary `State` pytrees whose `data` holds the
    C results. `physics_steps` counts `mj_step` calls.
    """

    def __init__(self, env: Env, sync_private: bool = False):
        self.env = env
        inner = env.unwrapped
        if not hasattr(inner, "mj_model"):
            raise TypeError(f"env: {type(inner).__name__} has no mj_model")
        self.mj_model: mujoco.MjModel = inner.mj_model
        self.physics = _HostPhysics(self.mj_model, sync_private)
        cpu = jax.devices("cpu")[0]
        key = jax.device_put(jax.random.PRNGKey(0), cpu)
        with jax.default_device(cpu), cpu_physics(self.physics):
            self._reset = jax.jit(lambda k: env.reset(k)).lower(key).compile()
            st = jax.eval_shape(env.reset, key)
            act = jax.ShapeDtypeStruct((env.action_size,), jnp.float32)
            self._step = jax.jit(lambda s, a: env.step(s, a)).lower(st, act).compile()
        self._cpu = cpu

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def episode_length(self) -> int | None:
        return self.env.episode_length

    @property
    def mj_data(self) -> mujoco.MjData:
        """The C data of the last physics call (for rendering)."""
        return self.physics.d

    @property
    def physics_steps(self) -> int:
        return self.physics.steps

    def reset(self, key: jax.Array) -> State:
        return self._reset(jax.device_put(key, self._cpu))

    def step(self, state: State, action: Any) -> State:
        return self._step(state, jax.device_put(jnp.asarray(action, jnp.float32), self._cpu))

    def sync(self, state: State) -> mujoco.MjData:
        """Writes `state.data` into `mj_data` and runs `mj_forward` (e.g. before rendering)."""
        leaves = jax.tree.leaves(state.data)
        self.physics._read([np.asarray(leaves[i]) for i in self.physics._state_idx])
        mujoco.mj_forward(self.mj_model, self.physics.d)
        return self.physics.d


def run_episode(
    cpu_env: CpuEnv,
    policy: Callable[[np.ndarray], np.ndarray],
    key: jax.Array,
    max_steps: int | None = None,
    on_step: Callable[[State], None] | None = None,
) -> dict[str, float]:
    """One episode: `policy(obs float32 [obs]) -> action [act]` until done or `max_steps`
    (default: the env's horizon). Returns return, length and the final metrics."""
    steps = max_steps or cpu_env.episode_length
    if steps is None:
        raise ValueError("max_steps: the env has no horizon of its own; pass one")
    state = cpu_env.reset(key)
    if on_step is not None:
        on_step(state)
    ret, n = 0.0, 0
    success = 0.0
    for _ in range(steps):
        state = cpu_env.step(state, policy(np.asarray(state.obs)))
        ret += float(state.reward)
        n += 1
        success = max(success, float(state.metrics.get("success", 0.0)))
        if on_step is not None:
            on_step(state)
        if float(state.done) > 0:
            break
    return {"return": ret, "length": float(n), "success": success}
