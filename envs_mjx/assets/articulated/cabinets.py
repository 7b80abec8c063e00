"""Cuboid doors (vertical hinge) and drawers (slide) carrying a procedural handle.

Host side `add_articulated(spec, handle, cfg)` adds the topology once: a mocap root body
`articulated_root` (its pose is per-episode traced state: distance to the robot base and
orientation), a `panel` body on joint `articulation` (hinge about the root's z for doors,
slide along its x for drawers) with one box geom `panel_geom`, and a `handle` body holding
the handle's primitive geoms (`add_articulated_set(spec, handles, cfg)`: the typed slot geoms
of a multi-handle batch instead, see `handle_set`). Root frame: origin at the centre of the
closed panel's front face, +x out of the face (towards the robot), +z up; positive joint
values open.

Continuous parameters are per-world traced (`make_randomization_fn`, for `VmapWrapper`):
panel width/height (geom size and position, body mass/inertia, handle position), hinge side
(joint axis sign), joint damping, friction loss and range, drawn from the thesis table
(ManipGen app. ch.6) held in `ArticulatedConfig`. `sample_placement` draws the root pose.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx.assets.articulated.handle_set import HandleSet, add_handle_slots
from envs_mjx.assets.articulated.handles import HandleAsset
from envs_mjx.core.config import ConfigError, field, validate

_GEOM = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
}
_PAIRS = (
    "door_width",
    "door_height",
    "door_damping",
    "door_friction",
    "door_range",
    "drawer_width",
    "drawer_height",
    "drawer_damping",
    "drawer_friction",
    "drawer_range",
    "distance",
    "orientation",
    "handle_height",
    "yaw_noise",
)


@dataclasses.dataclass(frozen=True)
class ArticulatedConfig:
    """Door/drawer randomisation (thesis table; units m, rad, N·m·s/rad or N·s/m, N·m or N)."""

    kind: str = field(
        "door",
        doc="articulation: 'door' (vertical hinge) or 'drawer' (slide)",
        choices=("door", "drawer"),
    )
    door_width: tuple[float, ...] = field((0.25, 0.40), doc="door panel width range (m)", low=0.05)
    door_height: tuple[float, ...] = field(
        (0.20, 0.50), doc="door panel height range (m)", low=0.05
    )
    door_damping: tuple[float, ...] = field(
        (0.01, 0.02), doc="door hinge damping range (N·m·s/rad)", low=0.0
    )
    door_friction: tuple[float, ...] = field(
        (0.025, 0.05), doc="door hinge friction-loss range (N·m)", low=0.0
    )
    door_range: tuple[float, ...] = field((0.0, 1.5707963), doc="door joint range (rad)")
    drawer_width: tuple[float, ...] = field(
        (0.25, 0.50), doc="drawer front width range (m)", low=0.05
    )
    drawer_height: tuple[float, ...] = field(
        (0.08, 0.25), doc="drawer front height range (m)", low=0.03
    )
    drawer_damping: tuple[float, ...] = field(
        (0.10, 0.20), doc="drawer slide damping range (N·s/m)", low=0.0
    )
    drawer_friction: tuple[float, ...] = field(
        (0.25, 0.50), doc="drawer slide friction-loss range (N)", low=0.0
    )
    drawer_range: tuple[float, ...] = field((0.0, 0.3), doc="drawer joint range (m)")
    distance: tuple[float, ...] = field(
        (0.65, 0.75), doc="robot base to closed panel centre, horizontal (m)"
    )
    orientation: tuple[float, ...] = field(
        (-1.5707963, 1.5707963),
        doc="bearing of the panel around the base (rad); the panel faces the base",
    )
    yaw_noise: tuple[float, ...] = field(
        (0.0, 0.0), doc="extra yaw of the panel about its facing direction (rad)"
    )
    handle_height: tuple[float, ...] = field(
        (0.25, 0.55), doc="handle mount height over the table (m)"
    )
    random_hinge_side: bool = field(True, doc="doors: hinge on the left or right edge, per world")
    door_thickness: float = field(0.02, doc="door panel thickness (m)", low=0.005)
    drawer_depth: float = field(0.35, doc="drawer box depth (m); > the slide range", low=0.05)
    door_density: float = field(500.0, doc="door panel density (kg/m^3)", low=1.0)
    drawer_density: float = field(
        150.0, doc="drawer box density (kg/m^3; a hollow drawer)", low=1.0
    )
    handle_edge_margin: float = field(
        0.05, doc="doors: handle distance from the free edge (m)", low=0.0
    )

    def __post_init__(self):
        for name in _PAIRS:
            v = getattr(self, name)
            if len(v) != 2 or v[0] > v[1]:
                raise ConfigError(f"{name}: expected (low, high) with low <= high, got {v!r}")

    # Convenience views of the active kind.
    def size_ranges(self):
        return (
            (self.door_width, self.door_height)
            if self.kind == "door"
            else (self.drawer_width, self.drawer_height)
        )

    def damping_range(self):
        return self.door_damping if self.kind == "door" else self.drawer_damping

    def friction_range(self):
        return self.door_friction if self.kind == "door" else self.drawer_friction

    def joint_range(self):
        return self.door_range if self.kind == "door" else self.drawer_range


@dataclasses.dataclass(frozen=True)
class ArticulatedIds:
    """Static indices of the articulated asset in the compiled model."""

    root_body: int
    mocap: int
    panel_body: int
    handle_body: int
    panel_geom: int
    handle_geoms: np.ndarray
    joint: int
    qadr: int
    dofadr: int


def _nominal(cfg: ArticulatedConfig) -> tuple[float, float]:
    (w0, w1), (h0, h1) = cfg.size_ranges()
    return (w0 + w1) / 2, (h0 + h1) / 2


def _panel_layout(cfg: ArticulatedConfig, w, h, side):
    """(panel body pos, panel geom pos, half sizes, handle body pos, mass, inertia [3]) for a
    panel of width w, height h, hinge side `side` (+1: hinge on the root's +y edge). Works on
    floats and traced arrays alike."""
    xp = jnp if isinstance(w, jax.Array) else np
    if cfg.kind == "door":
        t = cfg.door_thickness
        body = xp.stack([0.0 * w, side * w / 2, 0.0 * w])
        gpos = xp.stack([0.0 * w - t / 2, -side * w / 2, 0.0 * w])
        half = xp.stack([0.0 * w + t / 2, w / 2, h / 2])
        hpos = xp.stack([0.0 * w, -side * (w - cfg.handle_edge_margin), 0.0 * w])
        mass = cfg.door_density * t * w * h
    else:
        d = cfg.drawer_depth
        body = xp.stack([0.0 * w, 0.0 * w, 0.0 * w])
        gpos = xp.stack([0.0 * w - d / 2, 0.0 * w, 0.0 * w])
        half = xp.stack([0.0 * w + d / 2, w / 2, h / 2])
        hpos = xp.stack([0.0 * w, 0.0 * w, 0.0 * w])
        mass = cfg.drawer_density * d * w * h
    sx, sy, sz = 2 * half[0], 2 * half[1], 2 * half[2]
    inertia = mass / 12.0 * xp.stack([sy**2 + sz**2, sx**2 + sz**2, sx**2 + sy**2])
    return body, gpos, half, hpos, mass, inertia


def add_articulated(
    spec: mujoco.MjSpec,
    handle: HandleAsset,
    cfg: ArticulatedConfig,
    contype: int,
    conaffinity: int,
    root_pos=(0.7, 0.0, 0.4),
    root_quat=(0.0, 0.0, 0.0, 1.0),
) -> None:
    """Adds the nominal door/drawer (mean sizes, hinge on +y) with `handle` to `spec`."""
    hb = _add_panel(spec, handle, cfg, contype, conaffinity, root_pos, root_quat)
    for i, p in enumerate(handle.parts):
        if p.type not in _GEOM:
            raise ValueError(f"handle: part type {p.type!r} is not an MJX primitive")
        hb.add_geom(
            name=f"handle_geom{i}",
            type=_GEOM[p.type],
            size=list(p.size),
            pos=list(p.pos),
            quat=list(p.quat),
            contype=contype,
            conaffinity=conaffinity,
            rgba=[0.6, 0.1, 0.0, 1.0],
            condim=3,
            friction=[1.0, 0.005, 0.0001],
        )
    hb.add_site(name="handle_site", pos=[0, 0, 0], size=[0.004, 0, 0])


def add_articulated_set(
    spec: mujoco.MjSpec,
    handles: HandleSet,
    cfg: ArticulatedConfig,
    contype: int,
    conaffinity: int,
    root_pos=(0.7, 0.0, 0.4),
    root_quat=(0.0, 0.0, 0.0, 1.0),
) -> None:
    """`add_articulated` for a multi-handle batch: the handle body gets the set's typed slot
    geoms (filled with handle 0; see `handle_set`) and `userdata[0]` is reserved for the
    world's handle id."""
    spec.nuserdata = max(spec.nuserdata, 1)
    handle = handles.assets[0]
    hb = _add_panel(spec, handle, cfg, contype, conaffinity, root_pos, root_quat)
    add_handle_slots(hb, handle, handles.slot_types, contype, conaffinity)
    hb.add_site(name="handle_site", pos=[0, 0, 0], size=[0.004, 0, 0])


def _add_panel(spec, handle, cfg, contype, conaffinity, root_pos, root_quat):
    """The mocap root, the jointed panel and the (empty) handle body; returns the handle
    body."""
    cfg = validate(cfg)
    w, h = _nominal(cfg)
    body_pos, gpos, half, hpos, mass, inertia = _panel_layout(cfg, w, h, 1.0)
    root = spec.worldbody.add_body(
        name="articulated_root", mocap=True, pos=list(root_pos), quat=list(root_quat)
    )
    panel = root.add_body(name="panel", pos=body_pos.tolist())
    panel.explicitinertial = True
    panel.mass, panel.ipos, panel.inertia = float(mass), gpos.tolist(), inertia.tolist()
    lo, hi = cfg.joint_range()
    (d0, d1), (f0, f1) = cfg.damping_range(), cfg.friction_range()
    if cfg.kind == "door":
        panel.add_joint(
            name="articulation",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 0, 1],
            range=[lo, hi],
            limited=True,
            damping=[(d0 + d1) / 2, 0, 0],
            frictionloss=(f0 + f1) / 2,
            armature=0.01,
        )
    else:
        panel.add_joint(
            name="articulation",
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=[1, 0, 0],
            range=[lo, hi],
            limited=True,
            damping=[(d0 + d1) / 2, 0, 0],
            frictionloss=(f0 + f1) / 2,
            armature=0.01,
        )
    panel.add_geom(
        name="panel_geom",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=half.tolist(),
        pos=gpos.tolist(),
        contype=contype,
        conaffinity=conaffinity,
        rgba=[0.57, 0.71, 0.81, 1.0],
        condim=3,
    )
    hb = panel.add_body(name="handle", pos=hpos.tolist())
    hb.explicitinertial = True
    hb.mass, hb.ipos = float(handle.mass), np.asarray(handle.grip_centre).tolist()
    hb.inertia = [1e-5, 1e-5, 1e-5]
    return hb


def articulated_ids(m: mujoco.MjModel) -> ArticulatedIds:
    j = m.joint("articulation").id
    hbody = m.body("handle").id
    return ArticulatedIds(
        root_body=m.body("articulated_root").id,
        mocap=int(m.body_mocapid[m.body("articulated_root").id]),
        panel_body=m.body("panel").id,
        handle_body=hbody,
        panel_geom=m.geom("panel_geom").id,
        handle_geoms=np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] == hbody]),
        joint=j,
        qadr=int(m.jnt_qposadr[j]),
        dofadr=int(m.jnt_dofadr[j]),
    )


def sample_world_params(key: jax.Array, cfg: ArticulatedConfig) -> dict[str, jax.Array]:
    """Per-world continuous parameters: width, height (m), side (+-1), damping, friction,
    range [2]. Traced; `make_randomization_fn` writes them into the model."""
    k = jax.random.split(key, 5)
    (w0, w1), (h0, h1) = cfg.size_ranges()
    side = 1.0
    if cfg.kind == "door" and cfg.random_hinge_side:
        side = jnp.where(jax.random.bernoulli(k[2]), 1.0, -1.0)
    d, f = cfg.damping_range(), cfg.friction_range()
    return {
        "width": jax.random.uniform(k[0], (), minval=w0, maxval=w1),
        "height": jax.random.uniform(k[1], (), minval=h0, maxval=h1),
        "side": jnp.asarray(side, jnp.float32),
        "damping": jax.random.uniform(k[3], (), minval=d[0], maxval=d[1]),
        "friction": jax.random.uniform(k[4], (), minval=f[0], maxval=f[1]),
        "range": jnp.asarray(cfg.joint_range(), jnp.float32),
    }


def make_randomization_fn(mj_model: mujoco.MjModel, cfg: ArticulatedConfig):
    """`fn(mjx_model, keys[B]) -> (batched model, in_axes)`: each world its own door/drawer
    (see `sample_world_params`); topology (the handle mesh) is the host model's."""
    cfg = validate(cfg)
    ids = articulated_ids(mj_model)

    def one(model, key):
        p = sample_world_params(key, cfg)
        body, gpos, half, hpos, mass, inertia = _panel_layout(
            cfg, p["width"], p["height"], p["side"]
        )
        g, b, j, dof = ids.panel_geom, ids.panel_body, ids.joint, ids.dofadr
        axis = (
            jnp.array([0.0, 0.0, 1.0]) * p["side"]
            if cfg.kind == "door"
            else jnp.array([1.0, 0.0, 0.0])
        )
        body_pos = model.body_pos.at[b].set(body).at[ids.handle_body].set(hpos)
        return {
            "body_pos": body_pos,
            "body_ipos": model.body_ipos.at[b].set(gpos),
            "body_mass": model.body_mass.at[b].set(mass),
            "body_inertia": model.body_inertia.at[b].set(inertia),
            "geom_size": model.geom_size.at[g].set(half),
            "geom_pos": model.geom_pos.at[g].set(gpos),
            "geom_rbound": model.geom_rbound.at[g].set(jnp.linalg.norm(half)),
            # (centre, half-size): [6] per geom in MJX-jax, [2, 3] in MJX-warp
            "geom_aabb": model.geom_aabb.at[g].set(
                jnp.concatenate([jnp.zeros(3), half]).reshape(model.geom_aabb.shape[1:])
            ),
            "jnt_axis": model.jnt_axis.at[j].set(axis),
            "jnt_range": model.jnt_range.at[j].set(p["range"]),
            "dof_damping": model.dof_damping.at[dof].set(p["damping"]),
            "dof_frictionloss": model.dof_frictionloss.at[dof].set(p["friction"]),
        }

    def fn(model, keys):
        fields = jax.vmap(lambda k: one(model, k))(keys)
        batched = model.tree_replace(fields)
        in_axes = jax.tree.map(lambda _: None, model).tree_replace({k: 0 for k in fields})
        return batched, in_axes

    return fn


def sample_placement(key: jax.Array, cfg: ArticulatedConfig, half_height: jax.Array):
    """Root pose of one episode: (pos [3] m, quat [4] wxyz, distance, bearing, yaw).

    The panel centre sits at `distance` from the base at bearing `orientation`, facing the
    base (+ yaw noise); the handle (at the root's height) at `handle_height`, raised so the
    panel's lower edge (`half_height` below) stays above the table."""
    k = jax.random.split(key, 4)
    d = jax.random.uniform(k[0], (), minval=cfg.distance[0], maxval=cfg.distance[1])
    phi = jax.random.uniform(k[1], (), minval=cfg.orientation[0], maxval=cfg.orientation[1])
    z = jax.random.uniform(k[2], (), minval=cfg.handle_height[0], maxval=cfg.handle_height[1])
    z = jnp.maximum(z, half_height + 0.01)
    yaw = (
        phi
        + jnp.pi
        + jax.random.uniform(k[3], (), minval=cfg.yaw_noise[0], maxval=cfg.yaw_noise[1])
    )
    pos = jnp.stack([d * jnp.cos(phi), d * jnp.sin(phi), z])
    quat = jnp.stack([jnp.cos(yaw / 2), 0.0 * yaw, 0.0 * yaw, jnp.sin(yaw / 2)])
    return pos, quat, d, phi, yaw
