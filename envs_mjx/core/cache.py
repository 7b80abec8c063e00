"""On-disk memo keys for host-side precomputation (grasp checks, start states).

A cached answer depends on the compiled scene as much as on the config: a changed robot
source, joint limit, pad friction or solver option must give a new key, so keys hash the
model's numbers (`model_fingerprint`), not only its name."""

from __future__ import annotations

import hashlib
import io
import os

import mujoco
import numpy as np

_FIELDS = (
    "body_pos",
    "body_quat",
    "body_mass",
    "body_inertia",
    "jnt_range",
    "jnt_axis",
    "dof_damping",
    "dof_armature",
    "geom_type",
    "geom_size",
    "geom_pos",
    "geom_quat",
    "geom_friction",
    "geom_solref",
    "geom_solimp",
    "geom_condim",
    "actuator_gainprm",
    "actuator_biasprm",
    "actuator_ctrlrange",
    "actuator_forcerange",
    "eq_solref",
    "eq_solimp",
)


def cache_root() -> str:
    """`$GENJAX_CACHE` when set and non-empty, else `~/.cache/genjax`."""
    return os.environ.get("GENJAX_CACHE") or os.path.join(
        os.path.expanduser("~"), ".cache", "genjax"
    )


def model_fingerprint(m: mujoco.MjModel) -> bytes:
    """sha256 over the model's kinematic, inertial, contact, actuator and solver numbers."""
    h = hashlib.sha256()
    for name in _FIELDS:
        h.update(name.encode())
        h.update(np.ascontiguousarray(getattr(m, name), np.float64).tobytes())
    o = m.opt
    h.update(
        repr(
            (
                o.timestep,
                o.integrator,
                o.cone,
                o.impratio,
                o.iterations,
                o.ls_iterations,
                o.noslip_iterations,
                tuple(o.gravity),
                mujoco.__version__,
            )
        ).encode()
    )
    return h.digest()


def save_npy(path: str | os.PathLike, array: np.ndarray) -> None:
    """`array` as a .npy file at `path`, atomically (`genjax.atomic.write_bytes`: temp file in
    the same directory + fsync + rename), so concurrent runs sharing a cache never read a
    torn memo. Load with `np.load(path, allow_pickle=False)`."""
    from genjax.atomic import write_bytes  # standard library only: no import cycle

    buf = io.BytesIO()
    np.save(buf, np.asarray(array), allow_pickle=False)
    write_bytes(path, buf.getvalue())


def save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    """`arrays` as an uncompressed .npz at `path`, atomically (see `save_npy`)."""
    from genjax.atomic import write_bytes

    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    write_bytes(path, buf.getvalue())
