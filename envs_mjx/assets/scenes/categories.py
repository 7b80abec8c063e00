"""The Neural MP parametric asset categories, each a frozen config plus a seeded builder.

Every range below is a row of the thesis table "Data Generation Hyper-parameters" (app. ch.5,
`tab:datagen params`); field docs name the row. A builder draws every parameter from its
config with a numpy Generator and returns an `Asset`: a list of oriented boxes in the robot
base frame (Panda link0 at the origin, +x forward, +z up) plus its task-relevant regions
(boxes of free space where objects and tight-space goals go). Assets stand on the floor
plane z = `floor` (the top of the support table, "table height range"). Local frames: the
asset's opening faces local -x (towards the robot at yaw 0), its footprint centre is the
local origin. Interpretations of the table, where it is ambiguous, are stated per config.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from envs_mjx.assets.scenes._boxes import IDENTITY, OrientedBox, axis_quat, yaw_quat
from envs_mjx.core.config import field, validate

Range = tuple[float, float]
IntRange = tuple[int, int]

CATEGORIES: tuple[str, ...] = (
    "table", "shelf", "open_box", "cubby", "microwave", "dishwasher", "cabinet")


@dataclasses.dataclass(frozen=True, eq=False)
class Asset:
    """One placed parametric asset.

    name: unique in its scene (category + index). category: one of `CATEGORIES` or "support".
    boxes: the solid cuboids, base frame. regions: free-space boxes (task-relevant sampling
    locations), base frame; their local +z is up and local +x points into the asset (the
    approach direction). params: every sampled parameter, keyed like the config field
    without its `_range` suffix (units of the table: m, rad, counts).
    """

    name: str
    category: str
    boxes: tuple[OrientedBox, ...]
    regions: tuple[OrientedBox, ...]
    params: dict

    def shifted(self, delta) -> Asset:
        """The same asset translated by `delta` [3] m."""
        return dataclasses.replace(
            self, boxes=tuple(b.shifted(delta) for b in self.boxes),
            regions=tuple(r.shifted(delta) for r in self.regions))


# ----------------------------------------------------------------------------- configs

@dataclasses.dataclass(frozen=True)
class SupportConfig:
    """The slab the scene stands on (table "General Obstacle Parameters").

    Interpretation: "table dim ranges" are the slab's (x, y, thickness) extents and "table
    height range" is the z of its top surface relative to the robot base; every asset stands
    on that surface. The slab's near edge sits at x = `near_edge` (in front of the base).
    """

    dims_x_range: Range = field((0.6, 1.0), low=0.0, doc="x extent, m (table dim ranges [0.6, 1])")
    dims_y_range: Range = field((1.0, 1.5), low=0.0, doc="y extent, m (table dim ranges [1.0, 1.5])")
    dims_z_range: Range = field((0.05, 0.15), low=0.0,
                                doc="thickness, m (table dim ranges [0.05, 0.15])")
    height_range: Range = field((-0.3, 0.3), doc="top surface z, m (table height range [-0.3, 0.3])")
    near_edge: float = field(0.22, low=0.0, doc="x of the slab edge nearest the robot, m (ours)")


@dataclasses.dataclass(frozen=True)
class TableConfig:
    """A legged table (table "Table Parameters"); width along local y, depth along local x."""

    width_range: Range = field((0.8, 1.2), low=0.0, doc="m (Table: width range [0.8, 1.2])")
    depth_range: Range = field((0.4, 0.6), low=0.0, doc="m (Table: depth range [0.4, 0.6])")
    height_range: Range = field((0.35, 0.5), low=0.0, doc="m (Table: height range [0.35, 0.5])")
    thickness_range: Range = field((0.03, 0.07), low=0.0,
                                   doc="top thickness, m (Table: thickness range [0.03, 0.07])")
    leg_thickness_range: Range = field((0.03, 0.07), low=0.0,
                                       doc="m (Table: leg thickness range [0.03, 0.07])")
    leg_margin_range: Range = field((0.05, 0.15), low=0.0,
                                    doc="leg inset from the top's edges, m (Table: leg margin range)")
    x_range: Range = field((0.0, 0.8), doc="centre x, m (Table: position range [0, 0.8])")
    y_range: Range = field((-0.6, 0.6), doc="centre y, m (Table: position range [-0.6, 0.6])")
    yaw_range: Range = field((0.0, 3.14), doc="rad (Table: z axis rotation range [0, 3.14])")
    region_height: float = field(0.3, low=0.0, doc="height of the free region above the top, m (ours)")


@dataclasses.dataclass(frozen=True)
class ShelfConfig:
    """Shelf ("Shelf Parameters"): horizontal boards, optional back, dividers, corner columns."""

    width_range: Range = field((0.5, 1.0), low=0.0, doc="m (Shelf: width range [0.5, 1])")
    depth_range: Range = field((0.2, 0.5), low=0.0, doc="m (Shelf: depth range [0.2, 0.5])")
    height_range: Range = field((0.5, 1.2), low=0.0, doc="m (Shelf: height range [0.5, 1.2])")
    num_boards_range: IntRange = field((3, 5), low=2, doc="(Shelf: num boards range [3, 5])")
    board_thickness_range: Range = field((0.02, 0.05), low=0.0,
                                         doc="m (Shelf: board thickness range [0.02, 0.05])")
    backboard_thickness_range: Range = field(
        (0.0, 0.05), low=0.0, doc="m, below 5 mm means no backboard (Shelf: backboard thickness range)")
    num_vertical_boards_range: IntRange = field((0, 3), low=0,
                                                doc="(Shelf: num vertical boards range [0, 3])")
    num_side_columns_range: IntRange = field((0, 4), low=0, high=4,
                                             doc="corner posts (Shelf: num side columns range [0, 4])")
    column_thickness_range: Range = field((0.02, 0.05), low=0.0,
                                          doc="m (Shelf: column thickness range [0.02, 0.05])")
    x_range: Range = field((0.0, 0.8), doc="centre x, m (Shelf: position range [0, 0.8])")
    y_range: Range = field((-0.6, 0.6), doc="centre y, m (Shelf: position range [-0.6, 0.6])")
    yaw_range: Range = field((-1.57, 0.0), doc="rad (Shelf: z axis rotation range [-1.57, 0])")


@dataclasses.dataclass(frozen=True)
class OpenBoxConfig:
    """Open box ("Open Box Parameters"): floor, four walls, the front wall lowered by a scale."""

    width_range: Range = field((0.2, 0.7), low=0.0, doc="m (Open Box: width range [0.2, 0.7])")
    depth_range: Range = field((0.2, 0.7), low=0.0, doc="m (Open Box: depth range [0.2, 0.7])")
    height_range: Range = field((0.3, 0.5), low=0.0, doc="m (Open Box: height range [0.3, 0.5])")
    thickness_range: Range = field((0.02, 0.06), low=0.0,
                                   doc="m (Open Box: thickness range [0.02, 0.06])")
    front_scale_range: Range = field((0.6, 1.0), low=0.0, high=1.0,
                                     doc="front wall height / height (Open Box: front scale range)")
    x_range: Range = field((0.0, 0.8), doc="centre x, m (Open Box: position range [0.0, 0.8])")
    y_range: Range = field((-0.6, 0.6), doc="centre y, m (Open Box: position range [-0.6, 0.6])")
    yaw_range: Range = field((-1.57, 0.0), doc="rad (Open Box: z axis rotation range [-1.57, 0.0])")


@dataclasses.dataclass(frozen=True)
class CubbyConfig:
    """Cubby ("Cubby Parameters", M-πNets style).

    Interpretation: the table gives these rows as [nominal, spread] (e.g. "cubby left range
    [0.4, 0.1]"), so each range here is nominal ± spread. left/right are the side walls' y,
    top/bottom the z of the top/bottom boards above the floor, front the x of the open face,
    "cubby width" the depth along x. num shelves counts all horizontal boards (bottom and top
    included); interior boards are evenly spaced, then shifted by (z shift - 0.45). The
    cubby turns by the external rotation about the robot's z axis and by the internal one
    about its own centre.
    """

    left_range: Range = field((0.3, 0.5), doc="m (Cubby: cubby left range [0.4, 0.1])")
    right_range: Range = field((-0.5, -0.3), doc="m (Cubby: cubby right range [-0.4, 0.1])")
    top_range: Range = field((0.5, 1.2), doc="m (Cubby: cubby top range [0.85, 0.35])")
    bottom_range: Range = field((-0.1, 0.1), doc="m (Cubby: cubby bottom range [0.0, 0.1])")
    front_range: Range = field((0.7, 0.9), doc="m (Cubby: cubby front range [0.8, 0.1])")
    depth_range: Range = field((0.15, 0.55), low=0.0, doc="m (Cubby: cubby width range [0.35, 0.2])")
    middle_z_shift_range: Range = field(
        (0.35, 0.55), doc="m (Cubby: horizontal middle board z axis shift range [0.45, 0.1])")
    middle_y_shift_range: Range = field(
        (-0.1, 0.1), doc="m (Cubby: vertical middle board y axis shift range [0.0, 0.1])")
    board_thickness_range: Range = field((0.01, 0.03), low=0.0,
                                         doc="m (Cubby: board thickness range [0.02, 0.01])")
    external_yaw_range: Range = field((0.0, 1.57), doc="rad (Cubby: external rotation range [0, 1.57])")
    internal_yaw_range: Range = field((0.0, 0.5), doc="rad (Cubby: internal rotation range [0, 0.5])")
    num_shelves_range: IntRange = field((3, 5), low=2, doc="(Cubby: num shelves range [3, 5])")


_POLAR_DOC = ("Interpretation: the asset's footprint centre is at `distance` from the base "
              "at polar angle external + pi/2 (the thesis code's robot faces -y; ours +x), "
              "its opening turned towards the base, then yawed by internal.")


@dataclasses.dataclass(frozen=True)
class MicrowaveConfig:
    """Microwave ("Microwave Parameters"): box shell, display panel on the right, hinged door.

    The table has no microwave opening angle; `opening_angle_range` is ours. """ + _POLAR_DOC

    width_range: Range = field((0.3, 0.6), low=0.0, doc="m (Microwave: width range [0.3, 0.6])")
    depth_range: Range = field((0.3, 0.6), low=0.0, doc="m (Microwave: depth range [0.3, 0.6])")
    height_range: Range = field((0.3, 0.6), low=0.0, doc="m (Microwave: height range [0.3, 0.6])")
    thickness_range: Range = field((0.01, 0.02), low=0.0,
                                   doc="m (Microwave: thickness range [0.01, 0.02])")
    display_panel_width_range: Range = field(
        (0.05, 0.15), low=0.0, doc="m (Microwave: display panel width range [0.05, 0.15])")
    opening_angle_range: Range = field((0.5, 1.57), low=0.0,
                                       doc="door angle, rad (not in the table; ours)")
    distance_range: Range = field((0.5, 0.8), low=0.0, doc="m (Microwave: distance range [0.5, 0.8])")
    external_yaw_range: Range = field((-2.36, -0.79),
                                      doc="rad (Microwave: external z axis rotation range)")
    internal_yaw_range: Range = field((-0.15, 0.15),
                                      doc="rad (Microwave: internal z axis rotation range)")


@dataclasses.dataclass(frozen=True)
class DishwasherConfig:
    """Dishwasher ("Dishwasher Parameters"): shell, top control and bottom foot panels, a door
    hinged at the bottom of the opening, and `num_racks` rack boards. """ + _POLAR_DOC

    width_range: Range = field((0.4, 0.6), low=0.0, doc="m (Dishwasher: width range [0.4, 0.6])")
    depth_range: Range = field((0.3, 0.4), low=0.0, doc="m (Dishwasher: depth range [0.3, 0.4])")
    height_range: Range = field((0.5, 0.7), low=0.0, doc="m (Dishwasher: height range [0.5, 0.7])")
    control_panel_height_range: Range = field(
        (0.1, 0.2), low=0.0, doc="m (Dishwasher: control panel height range [0.1, 0.2])")
    foot_panel_height_range: Range = field(
        (0.1, 0.2), low=0.0, doc="m (Dishwasher: foot panel height range [0.1, 0.2])")
    wall_thickness_range: Range = field((0.01, 0.02), low=0.0,
                                        doc="m (Dishwasher: wall thickness range [0.01, 0.02])")
    opening_angle_range: Range = field((0.5, 1.57), low=0.0,
                                       doc="rad (Dishwasher: opening angle range [0.5, 1.57])")
    distance_range: Range = field((0.6, 1.0), low=0.0, doc="m (Dishwasher: distance range [0.6, 1.0])")
    external_yaw_range: Range = field((-2.36, -0.79),
                                      doc="rad (Dishwasher: external z axis rotation range)")
    internal_yaw_range: Range = field((-0.15, 0.15),
                                      doc="rad (Dishwasher: internal z axis rotation range)")
    num_racks: int = field(1, low=0, high=4, doc="rack boards inside (not in the table; ours)")


@dataclasses.dataclass(frozen=True)
class CabinetConfig:
    """Cabinet ("Cabinet Parameters"): shell with left and right doors hinged at the outer
    edges (left = +y as seen from the robot). """ + _POLAR_DOC

    width_range: Range = field((0.5, 0.8), low=0.0, doc="m (Cabinet: width range [0.5, 0.8])")
    depth_range: Range = field((0.25, 0.4), low=0.0, doc="m (Cabinet: depth range [0.25, 0.4])")
    height_range: Range = field((0.6, 1.0), low=0.0, doc="m (Cabinet: height range [0.6, 1.0])")
    wall_thickness_range: Range = field((0.01, 0.02), low=0.0,
                                        doc="m (Cabinet: wall thickness range [0.01, 0.02])")
    left_opening_angle_range: Range = field(
        (0.7, 1.57), low=0.0, doc="rad (Cabinet: left opening angle range [0.7, 1.57])")
    right_opening_angle_range: Range = field(
        (0.7, 1.57), low=0.0, doc="rad (Cabinet: right opening angle range [0.7, 1.57])")
    distance_range: Range = field((0.6, 1.0), low=0.0, doc="m (Cabinet: distance range [0.6, 1.0])")
    external_yaw_range: Range = field((-2.36, -0.79),
                                      doc="rad (Cabinet: external z axis rotation range)")
    internal_yaw_range: Range = field((-0.15, 0.15),
                                      doc="rad (Cabinet: internal z axis rotation range)")


# ----------------------------------------------------------------------------- helpers

def _u(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r[0], r[1]))


def _i(rng: np.random.Generator, r: IntRange) -> int:
    return int(rng.integers(r[0], r[1] + 1))


def _box(center, half, quat=IDENTITY) -> OrientedBox:
    return OrientedBox.make(center, half, quat)


def _region(x0, x1, y0, y1, z0, z1) -> OrientedBox | None:
    """Axis-aligned local free box from its bounds (None when degenerate)."""
    if x1 - x0 < 0.02 or y1 - y0 < 0.02 or z1 - z0 < 0.02:
        return None
    return _box([(x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2],
                [(x1 - x0) / 2, (y1 - y0) / 2, (z1 - z0) / 2])


def _pose(name: str, category: str, boxes, regions, xy, yaw: float, z: float, params) -> Asset:
    """Local boxes -> base frame: rotate by `yaw` about z, translate to (xy, z)."""
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.array([xy[0], xy[1], z])
    return Asset(name, category, tuple(b.transformed(rot, t) for b in boxes),
                 tuple(r.transformed(rot, t) for r in regions if r is not None), dict(params))


def _shell(w: float, d: float, h: float, t: float) -> list[OrientedBox]:
    """Bottom, top, two sides and back of a box open at local -x (outer size d x w x h)."""
    return [
        _box([0, 0, t / 2], [d / 2, w / 2, t / 2]),
        _box([0, 0, h - t / 2], [d / 2, w / 2, t / 2]),
        _box([0, -w / 2 + t / 2, h / 2], [d / 2, t / 2, h / 2]),
        _box([0, w / 2 - t / 2, h / 2], [d / 2, t / 2, h / 2]),
        _box([d / 2 - t / 2, 0, h / 2], [t / 2, w / 2, h / 2]),
    ]


def _vertical_door(hinge_y: float, front_x: float, width: float, h: float, z0: float, t: float,
                   angle: float, sign: float) -> OrientedBox:
    """A door hinged on a vertical edge at (front_x, hinge_y), swung outwards (-x) by `angle`.

    sign +1: the door extends towards +y from the hinge when closed, -1 towards -y.
    """
    yaw = sign * angle
    c, s = np.cos(yaw), np.sin(yaw)
    off = np.array([-t / 2, sign * width / 2])
    v = np.array([c * off[0] - s * off[1], s * off[0] + c * off[1]])
    return _box([front_x + v[0], hinge_y + v[1], z0 + h / 2], [t / 2, width / 2, h / 2],
                yaw_quat(yaw))


def _polar(rng, cfg) -> tuple[np.ndarray, float, dict]:
    dist, ext, inn = _u(rng, cfg.distance_range), _u(rng, cfg.external_yaw_range), _u(
        rng, cfg.internal_yaw_range)
    phi = ext + np.pi / 2
    xy = dist * np.array([np.cos(phi), np.sin(phi)])
    # Opening (local -x) towards the base: local +x along the outward radial direction.
    return xy, phi + inn, {"distance": dist, "external_yaw": ext, "internal_yaw": inn}


# ----------------------------------------------------------------------------- builders

def make_support(rng: np.random.Generator, cfg: SupportConfig, name: str = "support") -> Asset:
    """The support slab; its top is the scene's floor (params["height"])."""
    dx, dy, dz = _u(rng, cfg.dims_x_range), _u(rng, cfg.dims_y_range), _u(rng, cfg.dims_z_range)
    h = _u(rng, cfg.height_range)
    box = _box([cfg.near_edge + dx / 2, 0.0, h - dz / 2], [dx / 2, dy / 2, dz / 2])
    region = _box([cfg.near_edge + dx / 2, 0.0, h + 0.15], [dx / 2, dy / 2, 0.15])
    return Asset(name, "support", (box,), (region,),
                 {"dims_x": dx, "dims_y": dy, "dims_z": dz, "height": h})


def make_table(rng: np.random.Generator, cfg: TableConfig, floor: float, name: str = "table") -> Asset:
    w, d, h = _u(rng, cfg.width_range), _u(rng, cfg.depth_range), _u(rng, cfg.height_range)
    t, lt, lm = _u(rng, cfg.thickness_range), _u(rng, cfg.leg_thickness_range), _u(
        rng, cfg.leg_margin_range)
    x, y, yaw = _u(rng, cfg.x_range), _u(rng, cfg.y_range), _u(rng, cfg.yaw_range)
    boxes = [_box([0, 0, h - t / 2], [d / 2, w / 2, t / 2])]
    leg_h = h - t
    for sx in (-1, 1):
        for sy in (-1, 1):
            boxes.append(_box([sx * (d / 2 - lm), sy * (w / 2 - lm), leg_h / 2],
                              [lt / 2, lt / 2, leg_h / 2]))
    regions = [_region(-d / 2, d / 2, -w / 2, w / 2, h, h + cfg.region_height)]
    params = dict(width=w, depth=d, height=h, thickness=t, leg_thickness=lt, leg_margin=lm,
                  x=x, y=y, yaw=yaw)
    return _pose(name, "table", boxes, regions, (x, y), yaw, floor, params)


def make_shelf(rng: np.random.Generator, cfg: ShelfConfig, floor: float, name: str = "shelf") -> Asset:
    w, d, h = _u(rng, cfg.width_range), _u(rng, cfg.depth_range), _u(rng, cfg.height_range)
    nb, bt = _i(rng, cfg.num_boards_range), _u(rng, cfg.board_thickness_range)
    back = _u(rng, cfg.backboard_thickness_range)
    nv, nc = _i(rng, cfg.num_vertical_boards_range), _i(rng, cfg.num_side_columns_range)
    ct = _u(rng, cfg.column_thickness_range)
    x, y, yaw = _u(rng, cfg.x_range), _u(rng, cfg.y_range), _u(rng, cfg.yaw_range)
    zs = np.linspace(bt / 2, h - bt / 2, nb)
    boxes = [_box([0, 0, z], [d / 2, w / 2, bt / 2]) for z in zs]
    if back >= 0.005:
        boxes.append(_box([d / 2 + back / 2, 0, h / 2], [back / 2, w / 2, h / 2]))
    ys = [-w / 2 + w * (j + 1) / (nv + 1) for j in range(nv)]
    boxes += [_box([0, yj, h / 2], [d / 2, bt / 2, h / 2]) for yj in ys]
    corners = [(-1, -1), (-1, 1), (1, -1), (1, 1)][:nc]
    boxes += [_box([sx * (d / 2 + ct / 2), sy * (w / 2 + ct / 2), h / 2], [ct / 2, ct / 2, h / 2])
              for sx, sy in corners]
    edges = [(-w / 2, 0.0)] + [(yj, bt / 2) for yj in ys] + [(w / 2, 0.0)]
    regions = []
    for z0, z1 in zip(zs[:-1], zs[1:], strict=True):
        for (y0, t0), (y1, t1) in zip(edges[:-1], edges[1:], strict=True):
            regions.append(_region(-d / 2, d / 2, y0 + t0, y1 - t1, z0 + bt / 2, z1 - bt / 2))
    params = dict(width=w, depth=d, height=h, num_boards=nb, board_thickness=bt,
                  backboard_thickness=back, num_vertical_boards=nv, num_side_columns=nc,
                  column_thickness=ct, x=x, y=y, yaw=yaw)
    return _pose(name, "shelf", boxes, regions, (x, y), yaw, floor, params)


def make_open_box(rng: np.random.Generator, cfg: OpenBoxConfig, floor: float,
                  name: str = "open_box") -> Asset:
    w, d, h = _u(rng, cfg.width_range), _u(rng, cfg.depth_range), _u(rng, cfg.height_range)
    t, fs = _u(rng, cfg.thickness_range), _u(rng, cfg.front_scale_range)
    x, y, yaw = _u(rng, cfg.x_range), _u(rng, cfg.y_range), _u(rng, cfg.yaw_range)
    fh = fs * h
    boxes = [
        _box([0, 0, t / 2], [d / 2, w / 2, t / 2]),
        _box([d / 2 - t / 2, 0, h / 2], [t / 2, w / 2, h / 2]),
        _box([0, -w / 2 + t / 2, h / 2], [d / 2 - t, t / 2, h / 2]),
        _box([0, w / 2 - t / 2, h / 2], [d / 2 - t, t / 2, h / 2]),
        _box([-d / 2 + t / 2, 0, fh / 2], [t / 2, w / 2 - t, fh / 2]),
    ]
    regions = [_region(-d / 2 + t, d / 2 - t, -w / 2 + t, w / 2 - t, t, h)]
    params = dict(width=w, depth=d, height=h, thickness=t, front_scale=fs, x=x, y=y, yaw=yaw)
    return _pose(name, "open_box", boxes, regions, (x, y), yaw, floor, params)


def make_cubby(rng: np.random.Generator, cfg: CubbyConfig, floor: float, name: str = "cubby") -> Asset:
    left, right = _u(rng, cfg.left_range), _u(rng, cfg.right_range)
    top, bottom = _u(rng, cfg.top_range), _u(rng, cfg.bottom_range)
    front, d = _u(rng, cfg.front_range), _u(rng, cfg.depth_range)
    zsh, ysh = _u(rng, cfg.middle_z_shift_range), _u(rng, cfg.middle_y_shift_range)
    t = _u(rng, cfg.board_thickness_range)
    ext, inn = _u(rng, cfg.external_yaw_range), _u(rng, cfg.internal_yaw_range)
    ns = _i(rng, cfg.num_shelves_range)
    w, h, yc = left - right, top - bottom, (left + right) / 2
    boxes = _shell(w, d, h, t)
    inner = np.linspace(t / 2, h - t / 2, ns)[1:-1] + (zsh - 0.45)
    gap = 2 * t + 0.02
    inner = np.clip(inner, t / 2 + gap, h - t / 2 - gap)
    boxes += [_box([0, 0, z], [d / 2 - t / 2, w / 2 - t, t / 2]) for z in inner]
    ym = ysh  # vertical middle board, relative to the cubby centre
    boxes.append(_box([0, ym, h / 2], [d / 2 - t / 2, t / 2, h / 2 - t]))
    zb = [t] + [z for zi in inner for z in (zi - t / 2, zi + t / 2)] + [h - t]
    regions = []
    for k in range(0, len(zb), 2):
        z0, z1 = zb[k], zb[k + 1]
        regions.append(_region(-d / 2, d / 2 - t, -w / 2 + t, ym - t / 2, z0, z1))
        regions.append(_region(-d / 2, d / 2 - t, ym + t / 2, w / 2 - t, z0, z1))
    # Centre in the base frame before the external turn, then turn it about the base's z.
    c0 = np.array([front + d / 2, yc])
    ce, se = np.cos(ext), np.sin(ext)
    xy = np.array([ce * c0[0] - se * c0[1], se * c0[0] + ce * c0[1]])
    params = dict(left=left, right=right, top=top, bottom=bottom, front=front, depth=d,
                  middle_z_shift=zsh, middle_y_shift=ysh, board_thickness=t,
                  external_yaw=ext, internal_yaw=inn, num_shelves=ns)
    return _pose(name, "cubby", boxes, regions, xy, ext + inn, floor + bottom, params)


def make_microwave(rng: np.random.Generator, cfg: MicrowaveConfig, floor: float,
                   name: str = "microwave") -> Asset:
    w, d, h = _u(rng, cfg.width_range), _u(rng, cfg.depth_range), _u(rng, cfg.height_range)
    t, pw = _u(rng, cfg.thickness_range), _u(rng, cfg.display_panel_width_range)
    angle = _u(rng, cfg.opening_angle_range)
    xy, yaw, polar = _polar(rng, cfg)
    boxes = _shell(w, d, h, t)
    # Display panel (front face, right = -y as seen from the robot) and the wall behind it.
    boxes.append(_box([-d / 2 + t / 2, -w / 2 + pw / 2, h / 2], [t / 2, pw / 2, h / 2 - t]))
    boxes.append(_box([0, -w / 2 + pw + t / 2, h / 2], [d / 2 - t, t / 2, h / 2 - t]))
    dw = w - pw
    boxes.append(_vertical_door(w / 2, -d / 2, dw, h, 0.0, t, angle, -1.0))
    regions = [_region(-d / 2, d / 2 - t, -w / 2 + pw + t, w / 2 - t, t, h - t)]
    params = dict(width=w, depth=d, height=h, thickness=t, display_panel_width=pw,
                  opening_angle=angle, **polar)
    return _pose(name, "microwave", boxes, regions, xy, yaw, floor, params)


def make_dishwasher(rng: np.random.Generator, cfg: DishwasherConfig, floor: float,
                    name: str = "dishwasher") -> Asset:
    w, d, h = _u(rng, cfg.width_range), _u(rng, cfg.depth_range), _u(rng, cfg.height_range)
    ch, fh = _u(rng, cfg.control_panel_height_range), _u(rng, cfg.foot_panel_height_range)
    t, angle = _u(rng, cfg.wall_thickness_range), _u(rng, cfg.opening_angle_range)
    xy, yaw, polar = _polar(rng, cfg)
    boxes = _shell(w, d, h, t)
    boxes.append(_box([-d / 2 + t / 2, 0, h - ch / 2], [t / 2, w / 2 - t, ch / 2]))
    boxes.append(_box([-d / 2 + t / 2, 0, fh / 2], [t / 2, w / 2 - t, fh / 2]))
    dh = h - ch - fh
    # Door hinged on the bottom edge of the opening at (x=-d/2, z=fh), top swung towards -x.
    rot = axis_quat([0, 1, 0], -angle)
    off = np.array([-t / 2, 0.0, dh / 2])
    c, s = np.cos(-angle), np.sin(-angle)
    v = np.array([c * off[0] + s * off[2], 0.0, -s * off[0] + c * off[2]])
    boxes.append(_box(np.array([-d / 2, 0.0, fh]) + v, [t / 2, w / 2, dh / 2], rot))
    zr = [fh + dh * (k + 1) / (cfg.num_racks + 1) for k in range(cfg.num_racks)]
    boxes += [_box([t / 2, 0, z], [d / 2 - t, w / 2 - t, t / 2]) for z in zr]
    zb = [t] + [z for zi in zr for z in (zi - t / 2, zi + t / 2)] + [h - t]
    regions = [_region(-d / 2 + t, d / 2 - t, -w / 2 + t, w / 2 - t, zb[k], zb[k + 1])
               for k in range(0, len(zb), 2)]
    params = dict(width=w, depth=d, height=h, control_panel_height=ch, foot_panel_height=fh,
                  wall_thickness=t, opening_angle=angle, **polar)
    return _pose(name, "dishwasher", boxes, regions, xy, yaw, floor, params)


def make_cabinet(rng: np.random.Generator, cfg: CabinetConfig, floor: float,
                 name: str = "cabinet") -> Asset:
    w, d, h = _u(rng, cfg.width_range), _u(rng, cfg.depth_range), _u(rng, cfg.height_range)
    t = _u(rng, cfg.wall_thickness_range)
    al, ar = _u(rng, cfg.left_opening_angle_range), _u(rng, cfg.right_opening_angle_range)
    xy, yaw, polar = _polar(rng, cfg)
    boxes = _shell(w, d, h, t)
    boxes.append(_vertical_door(w / 2, -d / 2, w / 2, h, 0.0, t, al, -1.0))
    boxes.append(_vertical_door(-w / 2, -d / 2, w / 2, h, 0.0, t, ar, 1.0))
    regions = [_region(-d / 2, d / 2 - t, -w / 2 + t, w / 2 - t, t, h - t)]
    params = dict(width=w, depth=d, height=h, wall_thickness=t, left_opening_angle=al,
                  right_opening_angle=ar, **polar)
    return _pose(name, "cabinet", boxes, regions, xy, yaw, floor, params)


BUILDERS: dict[str, Callable[..., Asset]] = {
    "table": make_table, "shelf": make_shelf, "open_box": make_open_box, "cubby": make_cubby,
    "microwave": make_microwave, "dishwasher": make_dishwasher, "cabinet": make_cabinet,
}
CONFIGS: dict[str, type] = {
    "table": TableConfig, "shelf": ShelfConfig, "open_box": OpenBoxConfig, "cubby": CubbyConfig,
    "microwave": MicrowaveConfig, "dishwasher": DishwasherConfig, "cabinet": CabinetConfig,
}


def make_asset(category: str, rng: np.random.Generator, cfg=None, floor: float = 0.0,
               name: str | None = None) -> Asset:
    """One asset of `category` (a key of `BUILDERS`) standing on z = `floor`."""
    if category not in BUILDERS:
        raise ValueError(f"category: must be one of {list(BUILDERS)}, got {category!r}")
    cfg = validate(cfg if cfg is not None else CONFIGS[category]())
    return BUILDERS[category](rng, cfg, floor, name=name or category)
