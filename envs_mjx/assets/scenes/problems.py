"""Neural MP planning problems: the JSON file format, a MuJoCo collision checker, a sampler.

A problem is a start and a goal joint configuration (7 arm joints, radians) of the Panda in
a scene of obstacles, optionally with an object held in the hand, everything in the robot
base frame (link0 at the origin). File format (`write_problems` / `load_problems`):

    {"problems": [{"name": str, "start": [7], "goal": [7],
                   "obstacles": [shape, ...], "in_hand": null | shape}]}

    shape = {"type": "box", "position": [3], "quaternion_wxyz": [4], "half_extents": [3]}
          | {"type": "cylinder", "position": [3], "quaternion_wxyz": [4], "radius": r,
             "half_length": h}
          | {"type": "sphere", "position": [3], "radius": r}
          | {"type": "mesh", "path": str, "position": [3], "quaternion_wxyz": [4],
             "scale": s | [3]}

Lengths in metres; the in-hand shape's pose is relative to the Panda `hand` body frame.
`CollisionChecker` compiles robot + obstacles in CPU MuJoCo and calls a configuration in
collision when any robot-obstacle contact has distance below `distance` (thesis: collision
checking distance 1 cm). Robot geometry: the Panda's visual meshes (MuJoCo collides their
convex hulls; menagerie `mjx_panda.xml` meshes when that source is used) plus the hand
capsule and finger pads; the in-hand object counts as robot (it is not checked against the
robot itself). Robot self-collision is checked by penetration. `sample_problems` draws
collision-free starts and goals (thesis table: tight space configuration ratio 50%, in hand
object ratio 0.5, in-hand size 3-30 cm, offset in [-5, 5] x [-5, 5] x [0, 5] cm about the
point between the fingers).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx.assets.scenes._boxes import OrientedBox, axis_quat
from envs_mjx.core.config import field, validate

SHAPE_KEYS: dict[str, tuple[str, ...]] = {
    "box": ("type", "position", "quaternion_wxyz", "half_extents"),
    "cylinder": ("type", "position", "quaternion_wxyz", "radius", "half_length"),
    "sphere": ("type", "position", "radius"),
    "mesh": ("type", "path", "position", "quaternion_wxyz", "scale"),
}
PROBLEM_KEYS = ("name", "start", "goal", "obstacles", "in_hand")


@dataclasses.dataclass(frozen=True)
class Problem:
    """One planning problem. start/goal: 7 floats, rad. obstacles: shape dicts (base frame).
    in_hand: a shape dict posed in the hand frame, or None."""

    name: str
    start: tuple[float, ...]
    goal: tuple[float, ...]
    obstacles: tuple[dict, ...]
    in_hand: dict | None = None

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "start": list(self.start),
            "goal": list(self.goal),
            "obstacles": [dict(o) for o in self.obstacles],
            "in_hand": None if self.in_hand is None else dict(self.in_hand),
        }


# ----------------------------------------------------------------------------- validation


class _Bad(Exception):
    def __init__(self, field_name: str, why: str):
        super().__init__(field_name)
        self.field_name, self.why = field_name, why


def _short(v) -> str:
    s = repr(v).replace("\n", " ")
    return s if len(s) <= 60 else s[:57] + "..."


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _vec(d: dict, key: str, n: int, where: str, positive: bool = False) -> list[float]:
    v = d[key]
    if not (isinstance(v, list) and len(v) == n and all(_num(x) for x in v)):
        raise _Bad(f"{where}{key}", f"expected {n} finite numbers, got {_short(v)}")
    if positive and not all(x > 0 for x in v):
        raise _Bad(f"{where}{key}", f"expected {n} positive numbers, got {_short(v)}")
    return [float(x) for x in v]


def _pos(d: dict, key: str, where: str) -> float:
    v = d[key]
    if not (_num(v) and v > 0):
        raise _Bad(f"{where}{key}", f"expected a positive number, got {_short(v)}")
    return float(v)


def _shape(d, where: str) -> dict:
    """A validated, normalised copy of one shape dict; `where` prefixes field names."""
    if not isinstance(d, dict):
        raise _Bad(where.rstrip("."), f"expected an object, got {_short(d)}")
    t = d.get("type")
    if t not in SHAPE_KEYS:
        raise _Bad(f"{where}type", f"must be one of {list(SHAPE_KEYS)}, got {_short(t)}")
    keys = SHAPE_KEYS[t]
    missing = [k for k in keys if k not in d]
    if missing:
        raise _Bad(f"{where}{missing[0]}", f"missing (required for type {t!r})")
    extra = sorted(set(d) - set(keys))
    if extra:
        raise _Bad(f"{where}{extra[0]}", f"unknown field for type {t!r}")
    out = {"type": t}
    if t == "mesh":
        if not (isinstance(d["path"], str) and d["path"]):
            raise _Bad(f"{where}path", f"expected a non-empty string, got {_short(d['path'])}")
        out["path"] = d["path"]
    out["position"] = _vec(d, "position", 3, where)
    if "quaternion_wxyz" in keys:
        q = _vec(d, "quaternion_wxyz", 4, where)
        if abs(math.sqrt(sum(x * x for x in q)) - 1.0) > 1e-3:
            raise _Bad(f"{where}quaternion_wxyz", f"must have unit norm, got {_short(q)}")
        out["quaternion_wxyz"] = q
    if t == "box":
        out["half_extents"] = _vec(d, "half_extents", 3, where, positive=True)
    if t in ("cylinder", "sphere"):
        out["radius"] = _pos(d, "radius", where)
    if t == "cylinder":
        out["half_length"] = _pos(d, "half_length", where)
    if t == "mesh":
        s = d["scale"]
        out["scale"] = (
            _vec(d, "scale", 3, where, positive=True)
            if isinstance(s, list)
            else _pos(d, "scale", where)
        )
    return out


def _joints(d: dict, key: str) -> tuple[float, ...]:
    return tuple(_vec(d, key, 7, ""))


def _problem(d) -> Problem:
    if not isinstance(d, dict):
        raise _Bad("problem", f"expected an object, got {_short(d)}")
    for k in PROBLEM_KEYS:
        if k not in d:
            raise _Bad(k, "missing")
    extra = sorted(set(d) - set(PROBLEM_KEYS))
    if extra:
        raise _Bad(extra[0], "unknown field")
    if not (isinstance(d["name"], str) and d["name"]):
        raise _Bad("name", f"expected a non-empty string, got {_short(d['name'])}")
    if not isinstance(d["obstacles"], list):
        raise _Bad("obstacles", f"expected a list, got {_short(d['obstacles'])}")
    obstacles = tuple(_shape(o, f"obstacles[{j}].") for j, o in enumerate(d["obstacles"]))
    in_hand = None if d["in_hand"] is None else _shape(d["in_hand"], "in_hand.")
    return Problem(d["name"], _joints(d, "start"), _joints(d, "goal"), obstacles, in_hand)


def validate_problem(p: Problem | dict, index: int = 0) -> Problem:
    """A normalised `Problem` from a Problem or its dict, or ValueError (one line) naming the
    problem's index and name and the bad field."""
    d = p.to_dict() if isinstance(p, Problem) else p
    try:
        return _problem(d)
    except _Bad as e:
        name = d.get("name") if isinstance(d, dict) else None
        raise ValueError(f"problem {index} ({name!r}): field {e.field_name!r}: {e.why}") from None


def write_problems(path: str | Path, problems: Sequence[Problem]) -> None:
    """Validates `problems` and writes them as problem JSON, atomically (`genjax.atomic`)."""
    from genjax.atomic import write_json  # standard library only: no import cycle

    body = {"problems": [validate_problem(p, i).to_dict() for i, p in enumerate(problems)]}
    write_json(path, body, indent=1)


def load_problems(path: str | Path) -> list[Problem]:
    """Reads and validates a problem JSON file; malformed input raises a one-line ValueError
    naming the file, the problem (index and name) and the field."""
    path = Path(path)
    try:
        body = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: unreadable problem file ({str(e).splitlines()[0]})") from None
    if not isinstance(body, dict) or not isinstance(body.get("problems"), list):
        raise ValueError(f"{path}: top level must be an object with a 'problems' list")
    extra = sorted(set(body) - {"problems"})
    if extra:
        raise ValueError(f"{path}: unknown top-level field {extra[0]!r}")
    out = []
    for i, d in enumerate(body["problems"]):
        try:
            out.append(validate_problem(d, i))
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None
    return out


# ----------------------------------------------------------------------------- collisions

_ROBOT_BODIES = frozenset([f"link{i}" for i in range(8)] + ["hand", "left_finger", "right_finger"])
_CHAIN = [f"link{i}" for i in range(8)] + ["hand"]
#: Body pairs never self-collision-checked: neighbours on the chain (their meshes touch at
#: the joints) and the fingers with the hand, link6, link7 and each other.
_SELF_EXCLUDE = tuple(
    [(a, b) for i, a in enumerate(_CHAIN) for b in _CHAIN[i + 1 : i + 3]]
    + [(b, f) for f in ("left_finger", "right_finger") for b in ("hand", "link7", "link6")]
    + [("left_finger", "right_finger")]
)


def add_shape(
    parent,
    spec: mujoco.MjSpec,
    shape: dict,
    name: str,
    contype: int = 1,
    conaffinity: int = 1,
    margin: float = 0.0,
    base_dir: Path | None = None,
):
    """Adds one shape dict as a geom of `parent` (an MjsBody); mesh paths resolve against
    `base_dir` when relative. Returns the geom."""
    g = parent.add_geom(
        name=name,
        pos=shape["position"],
        contype=contype,
        conaffinity=conaffinity,
        margin=margin,
        rgba=[0.6, 0.6, 0.6, 1.0],
    )
    if "quaternion_wxyz" in shape:
        g.quat = shape["quaternion_wxyz"]
    t = shape["type"]
    if t == "box":
        g.type, g.size = mujoco.mjtGeom.mjGEOM_BOX, shape["half_extents"]
    elif t == "sphere":
        g.type, g.size = mujoco.mjtGeom.mjGEOM_SPHERE, [shape["radius"], 0, 0]
    elif t == "cylinder":
        g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
        g.size = [shape["radius"], shape["half_length"], 0]
    else:
        p = Path(shape["path"])
        if not p.is_absolute() and base_dir is not None:
            p = base_dir / p
        s = shape["scale"]
        m = spec.add_mesh(
            name=f"{name}_mesh", file=str(p), scale=list(s) if isinstance(s, list) else [s, s, s]
        )
        g.type, g.meshname = mujoco.mjtGeom.mjGEOM_MESH, m.name
    return g


class CollisionChecker:
    """CPU MuJoCo collision checks of Panda arm configurations against obstacle shapes.

    Robot geoms (visual meshes, hand capsule, finger pads) have contype 1|4 / conaffinity
    2|4, the in-hand object 1 / 2 and obstacles 2 / 1: robot-obstacle and in-hand-obstacle
    pairs are tested with margin `distance` (contacts closer than it count), robot-robot
    pairs (`self_collision`) by penetration, except bodies at most two links apart on the
    chain and the fingers with hand/link6/link7/each other; the held object never collides
    with the robot. Fingers are held open (0.04 m each). Compiling costs about a second (MuJoCo builds the robot meshes'
    convex hulls), so one checker serves many problems of a scene: `set_in_hand` swaps the
    held primitive in place (one hidden box, cylinder and sphere geom on the hand).
    """

    def __init__(
        self,
        obstacles: Sequence[dict],
        in_hand: dict | None = None,
        distance: float = 0.01,
        robot_source: str = "auto",
        base_dir: str | Path | None = None,
        self_collision: bool = True,
    ):
        from envs_mjx.robots.panda.model import ARM_JOINTS, FINGER_JOINTS, FINGER_MAX, panda_spec

        spec, self.source = panda_spec(robot_source)
        n_mesh = 0
        for g in spec.geoms:
            if g.parent.name in _ROBOT_BODIES:
                if g.type == mujoco.mjtGeom.mjGEOM_MESH:
                    n_mesh += 1
                g.contype, g.conaffinity = (5, 6) if self_collision else (1, 2)
        for a, b in _SELF_EXCLUDE:
            spec.add_exclude(bodyname1=a, bodyname2=b)
        self.robot_meshes = n_mesh  # 0 means primitives only (hand capsule and pads)
        bd = None if base_dir is None else Path(base_dir)
        for i, o in enumerate(obstacles):
            add_shape(spec.worldbody, spec, o, f"obstacle{i}", 2, 1, distance, bd)
        hand = spec.body("hand")
        self._fixed_in_hand = in_hand is not None and in_hand["type"] == "mesh"
        if self._fixed_in_hand:
            add_shape(hand, spec, in_hand, "in_hand", 1, 2, 0.0, bd)
        for t, size in (
            ("box", [0.01] * 3),
            ("cylinder", [0.01, 0.01, 0]),
            ("sphere", [0.01, 0, 0]),
        ):
            shape = {
                "type": t,
                "position": [0.0, 0.0, 0.0],
                "quaternion_wxyz": [1.0, 0, 0, 0],
                "half_extents": size,
                "radius": 0.01,
                "half_length": 0.01,
            }
            add_shape(hand, spec, {k: shape[k] for k in SHAPE_KEYS[t]}, f"in_hand_{t}", 0, 0)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.distance = distance
        m = self.model
        self._slots = {t: m.geom(f"in_hand_{t}").id for t in ("box", "cylinder", "sphere")}
        robot_bodies = {m.body(b).id for b in _ROBOT_BODIES}
        self._robot_geom = np.array(
            [
                int(m.geom_bodyid[g]) in robot_bodies
                and g not in self._slots.values()
                and m.geom(g).name != "in_hand"
                for g in range(m.ngeom)
            ]
        )
        self.qpos_adr = np.array([m.jnt_qposadr[m.joint(n).id] for n in ARM_JOINTS])
        self.finger_adr = np.array([m.jnt_qposadr[m.joint(n).id] for n in FINGER_JOINTS])
        self.finger_open = FINGER_MAX
        jids = [m.joint(n).id for n in ARM_JOINTS]
        self.lower, self.upper = m.jnt_range[jids, 0].copy(), m.jnt_range[jids, 1].copy()
        if in_hand is not None and not self._fixed_in_hand:
            self.set_in_hand(in_hand)

    def set_in_hand(self, shape: dict | None) -> None:
        """Holds primitive `shape` (hand frame; box, cylinder or sphere) or nothing."""
        m = self.model
        for g in self._slots.values():
            m.geom_contype[g], m.geom_conaffinity[g] = 0, 0
        if shape is None:
            return
        t = shape["type"]
        if t not in self._slots:
            raise ValueError(f"in_hand.type: set_in_hand takes box/cylinder/sphere, got {t!r}")
        g = self._slots[t]
        if t == "box":
            size = np.asarray(shape["half_extents"], float)
            half = size
        elif t == "cylinder":
            r, h = shape["radius"], shape["half_length"]
            size, half = np.array([r, h, 0.0]), np.array([r, r, h])
        else:
            r = shape["radius"]
            size, half = np.array([r, 0.0, 0.0]), np.array([r, r, r])
        m.geom_size[g] = size
        m.geom_aabb[g] = np.concatenate([np.zeros(3), half])
        m.geom_rbound[g] = float(np.linalg.norm(half)) if t != "sphere" else r
        m.geom_pos[g] = shape["position"]
        m.geom_quat[g] = shape.get("quaternion_wxyz", [1.0, 0.0, 0.0, 0.0])
        m.geom_contype[g], m.geom_conaffinity[g] = 1, 2

    def in_collision(self, q) -> bool:
        """Whether arm joints `q` [7] (rad) bring the robot within `distance` of an obstacle."""
        d = self.data
        d.qpos[:] = 0.0
        d.qpos[self.qpos_adr] = np.asarray(q, float)
        d.qpos[self.finger_adr] = self.finger_open
        mujoco.mj_forward(self.model, d)
        if not d.ncon:
            return False
        c = d.contact
        dist, g1, g2 = c.dist[: d.ncon], c.geom1[: d.ncon], c.geom2[: d.ncon]
        own = self._robot_geom[g1] & self._robot_geom[g2]
        return bool(np.any(np.where(own, dist < 0.0, dist < self.distance)))

    def within_limits(self, q) -> bool:
        q = np.asarray(q, float)
        return bool(np.all(q >= self.lower) and np.all(q <= self.upper))


# ----------------------------------------------------------------------------- sampling


@dataclasses.dataclass(frozen=True)
class ProblemConfig:
    """Problem sampling (thesis table "General Motion Planning / Obstacle Parameters")."""

    tight_space_ratio: float = field(
        0.5, low=0.0, high=1.0, doc="share of goals inside task regions (tight space ratio 50%)"
    )
    in_hand_ratio: float = field(0.5, low=0.0, high=1.0, doc="(in hand object ratio 0.5)")
    in_hand_shapes: tuple[str, ...] = field(
        ("box", "cylinder", "sphere"), doc="in-hand primitive types"
    )
    in_hand_size_range: tuple[float, float] = field(
        (0.03, 0.3), low=0.0, doc="side / diameter / length, m (in hand object size range)"
    )
    in_hand_offset_low: tuple[float, float, float] = field(
        (-0.05, -0.05, 0.0), doc="offset from the finger midpoint, hand frame, m (xyz range)"
    )
    in_hand_offset_high: tuple[float, float, float] = field(
        (0.05, 0.05, 0.05), doc="offset from the finger midpoint, hand frame, m (xyz range)"
    )
    collision_distance: float = field(0.01, low=0.0, doc="m (collision checking distance 1cm)")
    max_tries: int = field(500, low=1, doc="configuration draws per start or goal")
    tight_tries: int = field(40, low=1, doc="target poses tried per tight-space goal draw")
    resample_tries: int = field(
        4, low=1, doc="draws of a problem of its decided type before it is skipped"
    )
    ik_seeds: int = field(64, low=1, doc="random IK seeds per tight-space target pose")
    ik_tolerance: float = field(0.01, low=0.0, doc="max IK error (m + rad) accepted")
    region_margin: float = field(0.03, low=0.0, doc="targets keep this far inside regions, m")
    reach: float = field(
        0.9,
        low=0.0,
        doc="targets farther than this from the shoulder (link1 joint) are not tried, m",
    )
    hand_clearance: float = field(
        0.045, low=0.0, doc="targets keep this far from a region's floor and ceiling (hand), m"
    )
    min_region_half_height: float = field(
        0.06, low=0.0, doc="regions lower or narrower than twice this get no goals (hand size), m"
    )


@functools.lru_cache(maxsize=4)
def _ik(source: str):
    from envs_mjx.robots.panda.kinematics import PandaKinematics
    from envs_mjx.robots.panda.model import panda_spec

    kin = PandaKinematics.from_model(panda_spec(source)[0].compile())
    return kin, jax.jit(jax.vmap(kin.ik, in_axes=(0, None, None)))


def _in_hand(rng: np.random.Generator, cfg: ProblemConfig) -> dict:
    from envs_mjx.robots.panda.model import TCP_IN_HAND

    t = cfg.in_hand_shapes[int(rng.integers(len(cfg.in_hand_shapes)))]
    lo, hi = cfg.in_hand_size_range
    pos = np.asarray(TCP_IN_HAND) + rng.uniform(cfg.in_hand_offset_low, cfg.in_hand_offset_high)
    q = axis_quat([0, 0, 1], float(rng.uniform(-np.pi, np.pi)))
    pos = [float(v) for v in pos]
    quat = [float(v) for v in q]
    if t == "sphere":
        return {"type": "sphere", "position": pos, "radius": float(rng.uniform(lo, hi)) / 2}
    if t == "cylinder":
        return {
            "type": "cylinder",
            "position": pos,
            "quaternion_wxyz": quat,
            "radius": float(rng.uniform(lo, hi)) / 2,
            "half_length": float(rng.uniform(lo, hi)) / 2,
        }
    return {
        "type": "box",
        "position": pos,
        "quaternion_wxyz": quat,
        "half_extents": [float(v) / 2 for v in rng.uniform(lo, hi, 3)],
    }


#: Extra validity test of configurations: (qs [N, 7] rad, in-hand shape or None) -> bool [N].
Accept = Callable[[np.ndarray, "dict | None"], np.ndarray]


def _valid(checker: CollisionChecker, q: np.ndarray, ok) -> bool:
    return not checker.in_collision(q) and (ok is None or bool(ok(q[None])[0]))


def _free_config(rng, checker: CollisionChecker, cfg: ProblemConfig, ok=None) -> np.ndarray | None:
    for _ in range(cfg.max_tries):
        q = rng.uniform(checker.lower, checker.upper)
        if _valid(checker, q, ok):
            return q
    return None


def _target_rotation(rng, region: OrientedBox, category: str) -> np.ndarray:
    """TCP rotation: z (approach) into the region (top-down for boxes and tables)."""
    if category in ("open_box", "table", "support"):
        z = np.array([0.0, 0.0, -1.0])
    else:
        z = region.rotation[:, 0]
    x = np.cross(z, [0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    # Horizontal approach: finger-opening axis (TCP y) horizontal, the hand's wide side
    # along the region's width; top-down: any roll.
    roll = (
        float(rng.choice([-1.0, 1.0])) * np.pi / 2 + float(rng.uniform(-0.3, 0.3))
        if abs(z[2]) < 0.9
        else float(rng.uniform(-np.pi, np.pi))
    )
    x = np.cos(roll) * x + np.sin(roll) * np.cross(z, x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def goal_regions(scene, cfg: ProblemConfig | None = None) -> list[tuple[str, OrientedBox]]:
    """(asset category, region) of every task region of `scene` that takes tight-space
    goals: at least twice `min_region_half_height` high and wide (the hand fits), with a
    point within `reach` of the shoulder."""
    cfg = cfg or ProblemConfig()
    return [
        (a.category, r)
        for a in scene.assets
        for r in a.regions
        if r.half_extents[2] >= cfg.min_region_half_height
        and r.half_extents[1] >= cfg.min_region_half_height
        and np.linalg.norm(_closest(r, _SHOULDER) - _SHOULDER) <= cfg.reach
    ]


#: The Panda's shoulder (joint 2 axis) in the base frame, m: the centre of its reach.
_SHOULDER = np.array([0.0, 0.0, 0.333])


def _closest(r: OrientedBox, p: np.ndarray) -> np.ndarray:
    local = np.clip(r.rotation.T @ (p - r.position), -r.half_extents, r.half_extents)
    return r.position + r.rotation @ local


def _target(rng, cat: str, reg: OrientedBox, cfg: ProblemConfig, draws: int = 8) -> np.ndarray:
    """A TCP target inside `reg` (kept `region_margin` from its sides, `hand_clearance` from
    floor and ceiling, in the front half unless entered from above), preferring one within
    `reach` (the first of `draws` draws that is)."""
    room = np.maximum(reg.half_extents - cfg.region_margin, 0.0)
    room[2] = max(reg.half_extents[2] - max(cfg.hand_clearance, cfg.region_margin), 0.0)
    for _ in range(draws):
        local = rng.uniform(-room, room)
        if cat not in ("open_box", "table"):  # front half: the hand enters from local -x
            local[0] = rng.uniform(-room[0], 0.0)
        p = reg.position + reg.rotation @ local
        if np.linalg.norm(p - _SHOULDER) <= cfg.reach:
            break
    return p


def _tight_config(
    rng, regions, checker: CollisionChecker, cfg: ProblemConfig, robot_source: str, ok=None
) -> np.ndarray | None:
    """A collision-free IK solution (passing `ok` too) for a TCP pose in one of `regions`:
    up to `tight_tries` target poses, `ik_seeds` IK seeds each; None when all fail."""
    if not regions:
        return None
    kin, ik = _ik(robot_source)
    for _ in range(cfg.tight_tries):
        cat, reg = regions[int(rng.integers(len(regions)))]
        p = _target(rng, cat, reg, cfg)
        rot = _target_rotation(rng, reg, cat)
        seeds = rng.uniform(checker.lower, checker.upper, (cfg.ik_seeds, 7))
        # Half the seeds turn the base towards the target: far more reach it collision-free.
        half = cfg.ik_seeds // 2
        seeds[:half, 0] = np.arctan2(p[1], p[0]) + rng.normal(0.0, 0.2, half)
        seeds = np.clip(seeds, checker.lower, checker.upper).astype(np.float32)
        qs, errs = ik(
            jnp.asarray(seeds), jnp.asarray(p, jnp.float32), jnp.asarray(rot, jnp.float32)
        )
        qs, errs = np.asarray(qs, float), np.asarray(errs)
        order = [k for k in np.argsort(errs, kind="stable") if errs[k] <= cfg.ik_tolerance]
        if not order:
            continue
        cands = np.clip(qs[order], checker.lower, checker.upper)
        # The extra test (the expert's sphere model) is batched over all IK candidates.
        passed = np.ones(len(cands), bool) if ok is None else np.asarray(ok(cands), bool)
        for q in cands[passed]:
            if not checker.in_collision(q):
                return q
    return None


def problem_types(n: int, seed: int, cfg: ProblemConfig | None = None) -> np.ndarray:
    """Types of the `n` problems `sample_problems(..., seed)` draws: bool [n, 2] (tight-space
    goal, object in hand), independent Bernoulli(`tight_space_ratio`, `in_hand_ratio`) draws
    from their own stream of `seed`, so retries never change them and the first k of n are
    the types of n = k."""
    cfg = cfg or ProblemConfig()
    u = np.random.default_rng([int(seed), 0]).uniform(size=(n, 2))
    return u < np.array([cfg.tight_space_ratio, cfg.in_hand_ratio])


def problem_type(p: Problem) -> str:
    """ "free" | "tight", + "_inhand": the type of a `sample_problems` problem (its name)."""
    return ("tight" if "_tight" in p.name else "free") + ("_inhand" if p.in_hand else "")


PROBLEM_TYPES = ("free", "free_inhand", "tight", "tight_inhand")


def type_from_name(name: str) -> str:
    """The type a `sample_problems` name ends with (`unit3_0001_tight_inhand` ->
    "tight_inhand"), for results that keep only the name; "other" for foreign names."""
    for t in sorted(PROBLEM_TYPES, key=len, reverse=True):  # `free` also ends `free_inhand`
        if name.endswith("_" + t):
            return t
    return "other"


def sample_problems(
    scene,
    n: int,
    seed: int,
    cfg: ProblemConfig | None = None,
    robot_source: str = "auto",
    name: str | None = None,
    mesh_dir: str | Path | None = None,
    accept: Accept | None = None,
    types: np.ndarray | None = None,
) -> list[Problem]:
    """`n` problems in `scene` (a `Scene`), deterministic in `seed`.

    Each problem's type is decided first (`problem_types`): tight-space goal with
    `tight_space_ratio`, object in hand with `in_hand_ratio`, independently. Problem i then
    draws from its own stream of (`seed`, i): the in-hand primitive if its type has one, a
    start uniform in the joint limits, and a goal that is an IK solution
    (`PandaKinematics.ik`) for a TCP pose inside a task region (`goal_regions`) if tight,
    else drawn like the start. Every configuration is collision-free (MuJoCo, with the
    held object) and passes `accept(qs, in_hand)` when given (e.g. the planner's checker, so
    no problem is rejected later). A draw whose start or goal is not found within the tries
    is replaced by a new draw of the same type, up to `resample_tries` draws; only then is
    problem i skipped (a tight one always in a scene without `goal_regions`). `types`
    (bool [n, 2]) overrides the decided types. Problems are named
    f"{name}_{i:04d}_{tight|free}[_inhand]" (`problem_type`).
    """
    cfg = validate(cfg or ProblemConfig())
    obstacles = scene.obstacles(mesh_dir)
    name = name or f"scene{scene.seed}"
    regions = goal_regions(scene, cfg)
    checker = CollisionChecker(obstacles, None, cfg.collision_distance, robot_source)
    out = []
    types = problem_types(n, seed, cfg) if types is None else np.asarray(types, bool)
    for i, (tight, held) in enumerate(types):
        if tight and not regions:
            continue
        rng = np.random.default_rng([int(seed), 1, i])
        for _ in range(cfg.resample_tries):
            in_hand = _in_hand(rng, cfg) if held else None
            checker.set_in_hand(in_hand)
            ok = None if accept is None else functools.partial(_call, accept, in_hand)
            start = _free_config(rng, checker, cfg, ok)
            if start is None:
                continue
            goal = (
                _tight_config(rng, regions, checker, cfg, robot_source, ok)
                if tight
                else _free_config(rng, checker, cfg, ok)
            )
            if goal is None:
                continue
            label = f"{name}_{i:04d}_{'tight' if tight else 'free'}" + ("_inhand" if held else "")
            out.append(
                Problem(
                    label,
                    tuple(float(v) for v in start),
                    tuple(float(v) for v in goal),
                    tuple(obstacles),
                    in_hand,
                )
            )
            break
    return out


def _call(accept: Accept, in_hand: dict | None, qs: np.ndarray) -> np.ndarray:
    return np.asarray(accept(np.asarray(qs, float).reshape(-1, 7), in_hand), bool)


__all__ = [
    "Accept",
    "CollisionChecker",
    "Problem",
    "ProblemConfig",
    "add_shape",
    "goal_regions",
    "load_problems",
    "problem_type",
    "problem_types",
    "sample_problems",
    "validate_problem",
    "write_problems",
]
