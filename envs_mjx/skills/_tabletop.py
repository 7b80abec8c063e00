"""Host-side table-top scene builder shared by the ManipGen skills.

Builds one `mujoco.MjModel` (topology: robot, table, target object, clutter, obstacles) that
every world of a batch shares; per-episode variation (poses, presence) is traced state.

Collision filtering by contype/conaffinity bits keeps MJX's all-pairs collision cheap:
table (static plane) and obstacles (mocap boxes) only receive; the object collides with table,
obstacles and gripper; clutter with table, object and gripper (not with each other or the
obstacles); gripper geoms with everything. Arm links never collide (see robots/panda/model).
"""

from __future__ import annotations

import dataclasses

import mujoco

from envs_mjx.robots.panda.model import PandaSource, panda_spec

TABLE, OBSTACLE, OBJECT, CLUTTER, GRIPPER = 1, 2, 4, 8, 16
CONAFFINITY = {
    TABLE: 0,
    OBSTACLE: 0,
    OBJECT: TABLE | OBSTACLE,
    CLUTTER: TABLE | OBJECT,
    GRIPPER: TABLE | OBSTACLE | OBJECT | CLUTTER,
}
#: Where absent clutter/obstacles are parked (far from the workspace, on the table).
PARK_X = 5.0


@dataclasses.dataclass(frozen=True)
class SceneInfo:
    source: PandaSource
    num_clutter: int
    num_obstacles: int


def set_collision(geom, group: int) -> None:
    geom.contype, geom.conaffinity = group, CONAFFINITY[group]


def build_tabletop(
    add_target,
    num_clutter: int,
    clutter_radius: float,
    clutter_half_length: float,
    num_obstacles: int,
    obstacle_half_size: tuple[float, float, float],
    timestep: float,
    solver_iterations: int,
    ls_iterations: int,
    robot_source: str = "auto",
    max_contact_points: int = -1,
    max_geom_pairs: int = -1,
) -> tuple[mujoco.MjModel, SceneInfo]:
    """Panda at the origin on a table plane z=0, `add_target(spec)` adds the task's object.

    `max_geom_pairs` / `max_contact_points` (-1 = off) are MJX's broad-phase caps: per
    collision-function group only the nearest pairs (bounding spheres) are tested, and only
    the most penetrating contacts per condim group become constraints.
    """
    spec, source = panda_spec(robot_source)
    if max_contact_points > 0:
        spec.add_numeric(name="max_contact_points", data=[float(max_contact_points)])
    if max_geom_pairs > 0:
        spec.add_numeric(name="max_geom_pairs", data=[float(max_geom_pairs)])
    spec.option.timestep = timestep
    spec.option.iterations = solver_iterations
    spec.option.ls_iterations = ls_iterations
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    for g in spec.geoms:
        if g.name.endswith(("_pad0", "_pad1")) or g.name == "hand_capsule":
            set_collision(g, GRIPPER)
    wb = spec.worldbody
    wb.add_light(name="scene_light", pos=[0.5, 0, 2.0], dir=[0, 0, -1])
    table = wb.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2.0, 2.0, 0.05],
                        rgba=[0.6, 0.5, 0.4, 1.0])
    set_collision(table, TABLE)
    wb.add_geom(name="table_top_visual", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.45, 0.6, 0.02],
                pos=[0.5, 0.0, -0.021], rgba=[0.55, 0.45, 0.35, 1.0], contype=0, conaffinity=0)
    add_target(spec)
    for i in range(num_clutter):
        b = wb.add_body(name=f"clutter{i}", pos=[PARK_X, 1.0 + 0.2 * i, clutter_radius])
        b.add_freejoint(name=f"clutter{i}_joint")
        g = b.add_geom(name=f"clutter{i}_geom", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                       size=[clutter_radius, clutter_half_length, 0], quat=[0.7071068, 0, 0.7071068, 0],
                       density=500.0, rgba=[0.3, 0.6, 0.9, 1.0], condim=3)
        set_collision(g, CLUTTER)
    for i in range(num_obstacles):
        b = wb.add_body(name=f"obstacle{i}", mocap=True, pos=[PARK_X, -1.0 - 0.6 * i, obstacle_half_size[2]])
        g = b.add_geom(name=f"obstacle{i}_geom", type=mujoco.mjtGeom.mjGEOM_BOX,
                       size=list(obstacle_half_size), rgba=[0.5, 0.5, 0.5, 1.0])
        set_collision(g, OBSTACLE)
    model = spec.compile()
    return model, SceneInfo(source, num_clutter, num_obstacles)
