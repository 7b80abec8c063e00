"""Many distinct handles in one compiled MJX batch: typed per-world geometry slots.

Handles are MJX primitives (box, capsule, sphere; `handles.py`). MJX (`impl="jax"`) groups
collision pairs by geom *type* at trace time and MuJoCo Warp fixes types and contype /
conaffinity at `put_model`, so a world cannot change how many boxes or capsules its handle
has. What both backends batch are the continuous geom rows. The mechanism (the handle
counterpart of `envs_mjx.assets.multi` for free objects):

* The `handle` body of the host-built door/drawer carries `S` *typed slot* geoms
  `handle_geom{k}`: for every primitive type, as many slots as the most parts of that type
  any handle of the set has (all six families: 3 boxes + 6 capsules + 1 sphere, S = 10).
* `HandleSet` holds, for each of `N` handles and slot, MuJoCo's compiled `geom_size`,
  `geom_pos`, `geom_quat`, `geom_rbound` and `geom_aabb` (centre, half size); a handle's
  parts of type T fill the type-T slots in order. Slots a handle does not use are *parked*:
  a 0.1 mm geom 1 m behind the panel face (`PARK_POS`, handle frame), beyond the Panda's
  reach from any door/drawer placement (>= 0.65 m away, panel facing the base) and never
  among the nearest pairs MJX keeps per collision group. Per handle it also holds the mass,
  the inertia position (grip centre), the 16 key-points and the grip centre.
* `HandleTable.apply(model, handle_id, layout)` gathers one handle's rows and returns the
  model with those leaves replaced (`geom_aabb` in either backend's layout: [ngeom, 6]
  jax, [ngeom, 2, 3] warp). Called inside the unbatched task with a per-world traced
  `handle_id` (kept in `data.userdata[0]`, as pick keeps its object id), `vmap` makes the
  replaced leaves per-world batched model fields on top of the door/drawer randomisation:
  every world collides with its own handle while the program is compiled once. Step cost
  grows with `S` (more candidate pairs), not with `N`.

Memory: the tables live on the device once (not per world). Per handle and slot the
geometry is 17 float32 (3 size + 3 pos + 4 quat + 1 rbound + 6 aabb) = 68 B, so 680 B for
S = 10, plus 16 key-points (192 B), grip centre, inertia position and mass (28 B): about
0.9 KiB per handle (`HandleTable.bytes_per_handle()`). The skills add their per-handle
pre-grasp table (num_grasps x 12 float32 = 3 KiB at 64) and, for open/close, the start
states (num_start_states x 29 float32 = 7.4 KiB at 64). `benchmarks/multi_handle_memory.py`
measures device memory for 100/500/1,000 handles. Rendering and ray sensors see the host
model's handle 0.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from envs_mjx.assets.articulated.handles import HANDLE_FAMILIES, HandleAsset, make_handle
from envs_mjx.core.config import ConfigError

__all__ = [
    "PARK_POS",
    "SLOT_TYPES",
    "HandleLayout",
    "HandleSet",
    "HandleTable",
    "add_handle_slots",
    "build_handle_set",
    "make_handle_set",
]

#: Slot type order of the handle body (every handle part is one of these).
SLOT_TYPES: tuple[str, ...] = ("box", "capsule", "sphere")
_GEOM = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
}
#: Where unused slots sit (handle frame, m): 1 m behind the panel face, out of reach.
PARK_POS = (-1.0, 0.0, 0.0)
_PARK_SIZE = 1e-4  # m, every size entry of a parked slot


def _slot_types(handles: Sequence[HandleAsset]) -> tuple[str, ...]:
    """Per slot, its geom type: for each type the most parts of it any handle has."""
    for h in handles:
        for p in h.parts:
            if p.type not in _GEOM:
                raise ValueError(f"handle {h.name!r}: part type {p.type!r} is not an MJX primitive")
    return tuple(
        t
        for t in SLOT_TYPES
        for _ in range(max(sum(p.type == t for p in h.parts) for h in handles))
    )


def _slot_rows(handle: HandleAsset, types: Sequence[str]) -> list[tuple]:
    """(type, size, pos, quat) per slot: the handle's parts of each type in order, the rest
    parked."""
    by_type = {t: [p for p in handle.parts if p.type == t] for t in SLOT_TYPES}
    rows = []
    for t in types:
        if by_type[t]:
            p = by_type[t].pop(0)
            rows.append((t, list(p.size), list(p.pos), list(p.quat)))
        else:
            rows.append((t, [_PARK_SIZE] * 3, list(PARK_POS), [1.0, 0.0, 0.0, 0.0]))
    return rows


def add_handle_slots(body, handle: HandleAsset, types: Sequence[str], contype, conaffinity):
    """Adds the slot geoms `handle_geom{k}` (typed `types`, filled with `handle`) to `body`."""
    for k, (t, size, pos, quat) in enumerate(_slot_rows(handle, types)):
        body.add_geom(
            name=f"handle_geom{k}",
            type=_GEOM[t],
            size=size,
            pos=pos,
            quat=quat,
            contype=contype,
            conaffinity=conaffinity,
            rgba=[0.6, 0.1, 0.0, 1.0],
            condim=3,
            friction=[1.0, 0.005, 0.0001],
        )


@dataclasses.dataclass(frozen=True, eq=False)
class HandleSet:
    """Host tables of `N` handles over `S` typed slots (numpy; see module docstring).

    slot_types: str per slot. geom_size [N, S, 3], geom_pos [N, S, 3], geom_quat [N, S, 4],
      geom_rbound [N, S], geom_aabb [N, S, 6] (centre, half size; m, handle frame), active
      bool [N, S] (False: parked). mass [N] kg, grip_centre [N, 3] m (also the inertia
      position), keypoints float32 [N, 16, 3] m.
    """

    assets: tuple[HandleAsset, ...]
    slot_types: tuple[str, ...]
    geom_size: np.ndarray
    geom_pos: np.ndarray
    geom_quat: np.ndarray
    geom_rbound: np.ndarray
    geom_aabb: np.ndarray
    active: np.ndarray
    mass: np.ndarray
    grip_centre: np.ndarray
    keypoints: np.ndarray

    def __len__(self) -> int:
        return len(self.assets)

    @property
    def slots(self) -> int:
        return len(self.slot_types)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.assets)

    def table(self) -> HandleTable:
        """The device-side tables (jax arrays) for `HandleTable.apply`."""
        f = jnp.float32
        return HandleTable(
            geom_size=jnp.asarray(self.geom_size, f),
            geom_pos=jnp.asarray(self.geom_pos, f),
            geom_quat=jnp.asarray(self.geom_quat, f),
            geom_rbound=jnp.asarray(self.geom_rbound, f),
            geom_aabb=jnp.asarray(self.geom_aabb, f),
            mass=jnp.asarray(self.mass, f),
            grip_centre=jnp.asarray(self.grip_centre, f),
            keypoints=jnp.asarray(self.keypoints, f),
        )


def build_handle_set(handles: Sequence[HandleAsset]) -> HandleSet:
    """Compiles each handle's slot rows in a one-body MuJoCo model (so sizes, normalised
    quats, bounding radii and boxes are exactly MuJoCo's) and stacks them."""
    if not handles:
        raise ValueError("handles: need at least one handle")
    types = _slot_types(handles)
    rows: dict[str, list] = {k: [] for k in ("size", "pos", "quat", "rbound", "aabb", "active")}
    for h in handles:
        spec = mujoco.MjSpec()
        body = spec.worldbody.add_body(name="handle")
        body.add_freejoint()
        add_handle_slots(body, h, types, 1, 1)
        m = spec.compile()
        g = [m.geom(f"handle_geom{k}").id for k in range(len(types))]
        rows["size"].append(m.geom_size[g].copy())
        rows["pos"].append(m.geom_pos[g].copy())
        rows["quat"].append(m.geom_quat[g].copy())
        rows["rbound"].append(m.geom_rbound[g].copy())
        rows["aabb"].append(m.geom_aabb[g].reshape(len(g), 6).copy())
        rows["active"].append(np.array([r[2] != list(PARK_POS) for r in _slot_rows(h, types)]))
    return HandleSet(
        assets=tuple(handles),
        slot_types=types,
        geom_size=np.stack(rows["size"]),
        geom_pos=np.stack(rows["pos"]),
        geom_quat=np.stack(rows["quat"]),
        geom_rbound=np.stack(rows["rbound"]),
        geom_aabb=np.stack(rows["aabb"]),
        active=np.stack(rows["active"]),
        mass=np.array([h.mass for h in handles]),
        grip_centre=np.stack([np.asarray(h.grip_centre, float) for h in handles]),
        keypoints=np.stack([np.asarray(h.keypoints, np.float32) for h in handles]),
    )


def make_handle_set(n: int, seed: int, vertical: bool, families: Sequence[str] = ()) -> HandleSet:
    """`n` procedural handles, families in turn (`families`, empty = all of
    `HANDLE_FAMILIES`), handle seeds drawn from `seed`; deterministic in its arguments."""
    fams = tuple(families) or HANDLE_FAMILIES
    bad = [f for f in fams if f not in HANDLE_FAMILIES]
    if bad:
        raise ConfigError(f"handle_families: unknown {bad}, choose from {list(HANDLE_FAMILIES)}")
    seeds = np.random.SeedSequence(seed).generate_state(n, dtype=np.uint32)
    return build_handle_set(
        [make_handle(fams[i % len(fams)], int(s), vertical=vertical) for i, s in enumerate(seeds)]
    )


@dataclasses.dataclass(frozen=True)
class HandleLayout:
    """Static indices of the handle body in a host model: body, slot geoms (in slot order),
    the body's ancestors (their subtree masses include the handle) and its host mass."""

    body: int
    geoms: tuple[int, ...]
    ancestors: tuple[int, ...]
    base_mass: float

    @staticmethod
    def from_model(m: mujoco.MjModel, slots: int) -> HandleLayout:
        b = m.body("handle").id
        chain, p = [], int(m.body_parentid[b])
        while p != 0:
            chain.append(p)
            p = int(m.body_parentid[p])
        return HandleLayout(
            body=b,
            geoms=tuple(m.geom(f"handle_geom{k}").id for k in range(slots)),
            ancestors=tuple(chain + [0]),
            base_mass=float(m.body_mass[b]),
        )


@struct.dataclass
class HandleTable:
    """Device tables of a `HandleSet` (leading dim N); `apply` selects one handle."""

    geom_size: jax.Array
    geom_pos: jax.Array
    geom_quat: jax.Array
    geom_rbound: jax.Array
    geom_aabb: jax.Array
    mass: jax.Array
    grip_centre: jax.Array
    keypoints: jax.Array

    def bytes_per_handle(self) -> int:
        """Device bytes of one handle's rows over every table."""
        return int(sum(x.nbytes // x.shape[0] for x in jax.tree.leaves(self)))

    def apply(self, model, handle_id: jax.Array, layout: HandleLayout):
        """`model` (an `mjx.Model`, jax or warp, possibly randomised) with handle
        `handle_id`'s slot geometry, mass and inertia position; `handle_id` int32 [] may be
        traced."""
        g, b = np.asarray(layout.geoms), layout.body
        aabb = self.geom_aabb[handle_id].reshape((len(g),) + model.geom_aabb.shape[1:])
        mass = self.mass[handle_id]
        chain = np.asarray(layout.ancestors)
        return model.replace(
            geom_size=model.geom_size.at[g].set(self.geom_size[handle_id]),
            geom_pos=model.geom_pos.at[g].set(self.geom_pos[handle_id]),
            geom_quat=model.geom_quat.at[g].set(self.geom_quat[handle_id]),
            geom_rbound=model.geom_rbound.at[g].set(self.geom_rbound[handle_id]),
            geom_aabb=model.geom_aabb.at[g].set(aabb),
            body_mass=model.body_mass.at[b].set(mass),
            body_subtreemass=model.body_subtreemass.at[b]
            .set(mass)
            .at[chain]
            .add(mass - layout.base_mass),
            body_ipos=model.body_ipos.at[b].set(self.grip_centre[handle_id]),
        )
