"""Per-world domain randomisation of continuous `mjx.Model` fields (traced, no recompiles).

`make_randomization_fn(mj_model, ...)` returns `fn(mjx_model, keys[B]) -> (batched_model,
in_axes)` for `VmapWrapper(randomization_fn=...)` / `genjax.rl.ppo.train(randomization_fn=)`.
Only continuous parameters change (friction, mass, damping, gains); topology changes need a
new host-built model. Names are resolved to indices once, on the host.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import mujoco
import numpy as np


def _ids(m: mujoco.MjModel, obj: mujoco.mjtObj, names: Sequence[str], what: str) -> np.ndarray:
    out = []
    for n in names:
        i = mujoco.mj_name2id(m, obj, n)
        if i < 0:
            raise ValueError(f"{what}: no {obj.name[6:].lower()} named {n!r} in the model")
        out.append(i)
    return np.asarray(out, np.int64)


def make_randomization_fn(
    mj_model: mujoco.MjModel,
    friction_geoms: Sequence[str] = (),
    friction_range: tuple[float, float] = (0.6, 1.2),
    mass_bodies: Sequence[str] = (),
    mass_scale_range: tuple[float, float] = (0.8, 1.2),
    damping_joints: Sequence[str] = (),
    damping_scale_range: tuple[float, float] = (0.8, 1.2),
):
    """Sliding friction of `friction_geoms` ~ U(friction_range); mass and inertia of
    `mass_bodies` scaled by U(mass_scale_range); viscous damping of `damping_joints` scaled by
    U(damping_scale_range). Each world draws its own values."""
    for name, (lo, hi) in (("friction_range", friction_range), ("mass_scale_range", mass_scale_range),
                           ("damping_scale_range", damping_scale_range)):
        if not lo <= hi:
            raise ValueError(f"{name}: expected (low, high) with low <= high, got {(lo, hi)!r}")
    geoms = _ids(mj_model, mujoco.mjtObj.mjOBJ_GEOM, friction_geoms, "friction_geoms")
    bodies = _ids(mj_model, mujoco.mjtObj.mjOBJ_BODY, mass_bodies, "mass_bodies")
    joints = _ids(mj_model, mujoco.mjtObj.mjOBJ_JOINT, damping_joints, "damping_joints")
    dofs = np.asarray([mj_model.jnt_dofadr[j] for j in joints], np.int64)

    def one(model, key):
        kf, km, kd = jax.random.split(key, 3)
        out = {}
        if len(geoms):
            f = jax.random.uniform(kf, (len(geoms),), minval=friction_range[0], maxval=friction_range[1])
            out["geom_friction"] = model.geom_friction.at[geoms, 0].set(f)
        if len(bodies):
            s = jax.random.uniform(km, (len(bodies),), minval=mass_scale_range[0], maxval=mass_scale_range[1])
            out["body_mass"] = model.body_mass.at[bodies].multiply(s)
            out["body_inertia"] = model.body_inertia.at[bodies].multiply(s[:, None])
        if len(dofs):
            s = jax.random.uniform(kd, (len(dofs),), minval=damping_scale_range[0], maxval=damping_scale_range[1])
            out["dof_damping"] = model.dof_damping.at[dofs].multiply(s)
        return out

    def fn(model, keys):
        fields = jax.vmap(lambda k: one(model, k))(keys)
        batched = model.tree_replace(fields) if fields else model
        in_axes = jax.tree.map(lambda _: None, model)
        in_axes = in_axes.tree_replace({k: 0 for k in fields}) if fields else in_axes
        return batched, in_axes

    return fn
