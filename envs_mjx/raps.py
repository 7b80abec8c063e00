"""RAPS parameterised action primitives (thesis ch.2 + appendix table) as a JAX env wrapper.

A primitive is a short list of *phases*; each phase computes a target end-effector state
from the state at the phase start plus the primitive's arguments (`s* = s_args + args`) and
drives the error to zero with the end-effector controller for a fixed number of low-level
steps. Phases are data, not code: per primitive and phase a position map `[3, MAX_ARGS]`
(args -> metres of TCP translation), a rotation axis with the index of its angle argument, a
gripper argument index and a step count. One table-driven `lax.scan` over the longest
primitive horizon therefore runs *any* primitive in every world of a batch without
`lax.switch` (whose vmapped form would execute every branch): worlds whose primitive is
shorter are frozen for the remaining steps.

Hybrid action (float32 [K + A]): a one-hot/logit block over the K primitives of the chosen
subset, then the arguments of all of them (A = sum of their arg counts); `argmax` picks the
primitive and its slice of arguments is used. Arguments arrive in [-1, 1] and are clipped to
the primitive's search space of the appendix table (e.g. lift z in [0, 1]); positions are
scaled by `pos_scale` (m per unit), angles by pi (rad), gripper amounts are unitless. The
wrapper returns the last observation, the reward summed over the executed low-level steps and
`success` latched if it was reached at any of them.

Low-level protocol (what a wrapped env provides): `policy_step(state, a)` with a =
`[dpos (3), drot (3), gripper (1)]` in [-1, 1] (gripper +1 open, -1 closed),
`pos_action_scale` / `rot_action_scale` (m, rad per unit action per step), and
`ee_pose(state) -> (pos [3], rot [3, 3])` in the world frame. The same implementation runs
under MJX and, through `genjax.deploy.adapter.CpuEnv`, on CPU MuJoCo.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.core.config import ConfigError, field, validate
from envs_mjx.core.env import Env, State, Wrapper, tree_where
from envs_mjx.robots.panda.kinematics import axis_angle_to_mat, orientation_error

MAX_ARGS = 4
MAX_PHASES = 3
_POS, _ANG, _GRIP = 0, 1, 2  # argument kinds: metres (x pos_scale), radians (x pi), gripper


@dataclasses.dataclass(frozen=True)
class Phase:
    """One controller segment: translate by `move @ args`, rotate about world `axis` by the
    angle argument `angle_arg`, set the gripper to `-args[grip_arg]`; -1 = none."""

    move: tuple[tuple[float, ...], ...] = ((0.0,) * MAX_ARGS,) * 3
    axis: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angle_arg: int = -1
    grip_arg: int = -1
    fraction: float = 1.0  # share of the primitive's horizon


@dataclasses.dataclass(frozen=True)
class Primitive:
    """A library entry: argument names, kinds and search space (normalised units)."""

    name: str
    args: tuple[str, ...]
    kinds: tuple[int, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    phases: tuple[Phase, ...]


def _move(*cols: tuple[int, int]) -> tuple[tuple[float, ...], ...]:
    """Position map with `m[axis][arg] = 1` for each (axis, arg)."""
    m = [[0.0] * MAX_ARGS for _ in range(3)]
    for axis, arg in cols:
        m[axis][arg] = 1.0
    return tuple(tuple(r) for r in m)


#: The full RAPS library (thesis appendix table "Description of skill parameters").
LIBRARY: dict[str, Primitive] = {
    p.name: p
    for p in (
        Primitive("grasp", ("d",), (_GRIP,), (0.0,), (1.0,), (Phase(grip_arg=0),)),
        Primitive("release", ("d",), (_GRIP,), (-1.0,), (0.0,), (Phase(grip_arg=0),)),
        Primitive("lift", ("z",), (_POS,), (0.0,), (1.0,), (Phase(move=_move((2, 0))),)),
        Primitive("drop", ("z",), (_POS,), (-1.0,), (0.0,), (Phase(move=_move((2, 0))),)),
        Primitive("push", ("y",), (_POS,), (0.0,), (1.0,), (Phase(move=_move((1, 0))),)),
        Primitive("pull", ("y",), (_POS,), (-1.0,), (0.0,), (Phase(move=_move((1, 0))),)),
        Primitive("shift_right", ("x",), (_POS,), (0.0,), (1.0,), (Phase(move=_move((0, 0))),)),
        Primitive("shift_left", ("x",), (_POS,), (-1.0,), (0.0,), (Phase(move=_move((0, 0))),)),
        Primitive(
            "goto_pose",
            ("x", "y", "z"),
            (_POS,) * 3,
            (-1.0,) * 3,
            (1.0,) * 3,
            (Phase(move=_move((0, 0), (1, 1), (2, 2))),),
        ),
        Primitive(
            "x_twist",
            ("theta",),
            (_ANG,),
            (-1.0,),
            (1.0,),
            (Phase(axis=(1.0, 0.0, 0.0), angle_arg=0),),
        ),
        Primitive(
            "y_twist",
            ("theta",),
            (_ANG,),
            (-1.0,),
            (1.0,),
            (Phase(axis=(0.0, 1.0, 0.0), angle_arg=0),),
        ),
        # Rotate about x, move in the xy plane, close: the kitchen's most used primitive.
        Primitive(
            "angled_forward_grasp",
            ("theta", "x", "y", "d"),
            (_ANG, _POS, _POS, _GRIP),
            (-1.0, -1.0, -1.0, 0.0),
            (1.0, 1.0, 1.0, 1.0),
            (
                Phase(axis=(1.0, 0.0, 0.0), angle_arg=0, fraction=0.3),
                Phase(move=_move((0, 1), (1, 2)), fraction=0.4),
                Phase(grip_arg=3, fraction=0.3),
            ),
        ),
        Primitive(
            "top_z_grasp",
            ("z", "d"),
            (_POS, _GRIP),
            (-1.0, 0.0),
            (0.0, 1.0),
            (Phase(move=_move((2, 0)), fraction=0.6), Phase(grip_arg=1, fraction=0.4)),
        ),
        Primitive(
            "top_grasp",
            ("x", "y", "z", "d"),
            (_POS, _POS, _POS, _GRIP),
            (-1.0, -1.0, -1.0, 0.0),
            (1.0, 1.0, 0.0, 1.0),
            (
                Phase(move=_move((0, 0), (1, 1)), fraction=0.35),
                Phase(move=_move((2, 2)), fraction=0.35),
                Phase(grip_arg=3, fraction=0.3),
            ),
        ),
    )
}

#: Per-suite subsets (appendix table "Environments" column; Metaworld/Robosuite: no rotation).
SUITES: dict[str, tuple[str, ...]] = {
    "kitchen": (
        "angled_forward_grasp",
        "goto_pose",
        "y_twist",
        "lift",
        "drop",
        "shift_left",
        "shift_right",
        "push",
        "pull",
        "release",
        "grasp",
        "x_twist",
    ),
    "metaworld": (
        "goto_pose",
        "top_grasp",
        "lift",
        "drop",
        "shift_left",
        "shift_right",
        "push",
        "pull",
        "release",
        "grasp",
    ),
    "robosuite": (
        "goto_pose",
        "top_z_grasp",
        "lift",
        "drop",
        "shift_left",
        "shift_right",
        "push",
        "pull",
        "release",
        "grasp",
    ),
}


def _tuple2(name: str, v) -> None:
    if len(v) != 3:
        raise ConfigError(f"{name}: expected 3 values, got {v!r}")


@dataclasses.dataclass(frozen=True)
class RapsConfig:
    """Primitive subset, horizons and workspace of a RAPS action space (units: m, rad)."""

    primitives: tuple[str, ...] = field(SUITES["robosuite"], doc="primitive names, in action order")
    horizon: int = field(
        5, doc="primitives per episode (thesis single-task: 5; discount 1 - 1/H)", low=1
    )
    steps: tuple[int, ...] = field(
        (), doc="low-level steps per primitive (empty = default_steps for all)"
    )
    default_steps: int = field(
        20, doc="low-level steps of a primitive without an entry in steps", low=1
    )
    pos_scale: float = field(1.0, doc="metres per unit positional argument", low=0.0)
    workspace_low: tuple[float, ...] = field(
        (0.2, -0.4, 0.005), doc="TCP target lower bound (m, world)"
    )
    workspace_high: tuple[float, ...] = field(
        (0.8, 0.4, 0.6), doc="TCP target upper bound (m, world)"
    )
    gain: float = field(
        1.0, doc="controller gain: action = gain * error / action_scale, clipped", low=0.0
    )

    def __post_init__(self):
        bad = [p for p in self.primitives if p not in LIBRARY]
        if bad or not self.primitives:
            raise ConfigError(f"primitives: unknown {bad!r} (library: {sorted(LIBRARY)})")
        if self.steps and len(self.steps) != len(self.primitives):
            raise ConfigError(
                f"steps: expected {len(self.primitives)} values, got {len(self.steps)}"
            )
        _tuple2("workspace_low", self.workspace_low)
        _tuple2("workspace_high", self.workspace_high)

    @property
    def num_primitives(self) -> int:
        return len(self.primitives)

    @property
    def num_args(self) -> int:
        return sum(len(LIBRARY[p].args) for p in self.primitives)

    @property
    def action_size(self) -> int:
        return self.num_primitives + self.num_args

    def primitive_steps(self) -> tuple[int, ...]:
        return tuple(self.steps) if self.steps else (self.default_steps,) * self.num_primitives

    def arg_slices(self) -> dict[str, slice]:
        """Each primitive's slice of the full hybrid action vector."""
        out, off = {}, self.num_primitives
        for p in self.primitives:
            n = len(LIBRARY[p].args)
            out[p] = slice(off, off + n)
            off += n
        return out


def suite_config(suite: str, **overrides) -> RapsConfig:
    """The primitive subset of a suite ('kitchen' | 'metaworld' | 'robosuite')."""
    if suite not in SUITES:
        raise ConfigError(f"suite: unknown {suite!r} (known: {sorted(SUITES)})")
    return validate(RapsConfig(primitives=SUITES[suite], **overrides))


@dataclasses.dataclass(frozen=True)
class Tables:
    """Numpy phase tables of a `RapsConfig` (K primitives, P = MAX_PHASES, A = MAX_ARGS)."""

    offsets: np.ndarray  # int [K]   first argument index in the action's argument block
    nargs: np.ndarray  # int [K]
    low: np.ndarray  # [K, A] normalised search space (padding: 0)
    high: np.ndarray  # [K, A]
    unit: np.ndarray  # [K, A] physical unit per normalised argument
    move: np.ndarray  # [K, P, 3, A]
    axis: np.ndarray  # [K, P, 3]
    angle_arg: np.ndarray  # int [K, P] (-1 none)
    grip_arg: np.ndarray  # int [K, P] (-1 none)
    starts: np.ndarray  # int [K, P] first low-level step of each phase (>= steps: unused)
    steps: np.ndarray  # int [K] total low-level steps
    max_steps: int


def make_tables(cfg: RapsConfig) -> Tables:
    k = cfg.num_primitives
    offsets, nargs = np.zeros(k, np.int32), np.zeros(k, np.int32)
    low, high, unit = (np.zeros((k, MAX_ARGS), np.float32) for _ in range(3))
    move = np.zeros((k, MAX_PHASES, 3, MAX_ARGS), np.float32)
    axis = np.zeros((k, MAX_PHASES, 3), np.float32)
    angle_arg = np.full((k, MAX_PHASES), -1, np.int32)
    grip_arg = np.full((k, MAX_PHASES), -1, np.int32)
    steps = np.asarray(cfg.primitive_steps(), np.int32)
    starts = np.full((k, MAX_PHASES), np.iinfo(np.int32).max // 2, np.int32)
    off = 0
    for i, name in enumerate(cfg.primitives):
        p = LIBRARY[name]
        n = len(p.args)
        offsets[i], nargs[i] = off, n
        off += n
        low[i, :n], high[i, :n] = p.low, p.high
        unit[i, :n] = [
            cfg.pos_scale if kd == _POS else (math.pi if kd == _ANG else 1.0) for kd in p.kinds
        ]
        t = 0
        for j, ph in enumerate(p.phases):
            move[i, j] = np.asarray(ph.move, np.float32)
            axis[i, j] = ph.axis
            angle_arg[i, j], grip_arg[i, j] = ph.angle_arg, ph.grip_arg
            starts[i, j] = t
            t += int(round(ph.fraction * steps[i])) if j < len(p.phases) - 1 else 0
    return Tables(
        offsets,
        nargs,
        low,
        high,
        unit,
        move,
        axis,
        angle_arg,
        grip_arg,
        starts,
        steps,
        int(steps.max()),
    )


def parse_action(cfg: RapsConfig, action: jax.Array, tables: Tables | None = None):
    """Hybrid action [K + A] -> (primitive index int [], physical args float32 [MAX_ARGS]).

    argmax over the one-hot block; the chosen primitive's argument slice is clipped to its
    search space and scaled to metres / radians / gripper units (padding entries are 0).
    """
    t = make_tables(cfg) if tables is None else tables
    k = cfg.num_primitives
    action = jnp.asarray(action, jnp.float32)
    idx = jnp.argmax(action[:k])
    block = jnp.concatenate([action[k:], jnp.zeros((MAX_ARGS,), jnp.float32)])
    raw = jax.lax.dynamic_slice(block, (jnp.asarray(t.offsets)[idx],), (MAX_ARGS,))
    valid = jnp.arange(MAX_ARGS) < jnp.asarray(t.nargs)[idx]
    args = (
        jnp.clip(raw, jnp.asarray(t.low)[idx], jnp.asarray(t.high)[idx]) * jnp.asarray(t.unit)[idx]
    )
    return idx, jnp.where(valid, args, 0.0)


def phase_target(tables: Tables, cfg: RapsConfig, idx, phase, args, pos, rot, grip):
    """Target (pos [3], rot [3, 3], gripper command []) of `phase` of primitive `idx` from the
    TCP pose at the phase start; positions are clipped to the workspace."""
    move = jnp.asarray(tables.move)[idx, phase]
    tgt = jnp.clip(
        pos + move @ args, jnp.asarray(cfg.workspace_low), jnp.asarray(cfg.workspace_high)
    )
    a_i = jnp.asarray(tables.angle_arg)[idx, phase]
    angle = jnp.where(a_i >= 0, args[jnp.maximum(a_i, 0)], 0.0)
    trot = axis_angle_to_mat(jnp.asarray(tables.axis)[idx, phase] * angle) @ rot
    g_i = jnp.asarray(tables.grip_arg)[idx, phase]
    g = jnp.where(g_i >= 0, -args[jnp.maximum(g_i, 0)], grip)
    return tgt, trot, jnp.clip(g, -1.0, 1.0)


class RapsWrapper(Wrapper):
    """Unbatched: one env step = one primitive (see module docstring).

    `info['raps_grip']` carries the gripper command between primitives; metrics gain
    `raps/primitive` (index) and `raps/low_level_steps`; `success` is latched.
    """

    has_terminal_phase = False

    def __init__(self, env: Env, config: RapsConfig = RapsConfig()):
        super().__init__(env)
        for attr in ("ee_pose", "pos_action_scale", "rot_action_scale"):
            if not hasattr(env, attr):
                raise ConfigError(
                    f"env: {type(env.unwrapped).__name__} lacks RAPS low-level {attr!r}"
                )
        self.config = validate(config)
        self.tables = make_tables(self.config)

    @property
    def action_size(self) -> int:
        return self.config.action_size

    @property
    def episode_length(self) -> int:
        return self.config.horizon

    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def discount(self) -> float:
        """The thesis' primitive-level discount 1 - 1/H."""
        return 1.0 - 1.0 / self.config.horizon

    def reset(self, key: jax.Array) -> State:
        state = self.env.reset(key)
        metrics = {
            **state.metrics,
            "raps/primitive": jnp.zeros(()),
            "raps/low_level_steps": jnp.zeros(()),
        }
        metrics.setdefault("success", jnp.zeros(()))
        return state.replace(info={**state.info, "raps_grip": jnp.ones(())}, metrics=metrics)

    def _low_level_action(self, state, tgt_pos, tgt_rot, grip):
        pos, rot = self.env.ee_pose(state)
        c = self.config
        dp = c.gain * (tgt_pos - pos) / self.env.pos_action_scale
        dr = c.gain * orientation_error(tgt_rot, rot) / self.env.rot_action_scale
        return jnp.concatenate([jnp.clip(dp, -1, 1), jnp.clip(dr, -1, 1), jnp.reshape(grip, (1,))])

    def policy_step(self, state: State, action: jax.Array) -> State:
        t = self.tables
        idx, args = parse_action(self.config, action, t)
        starts = jnp.asarray(t.starts)[idx]
        n_steps = jnp.asarray(t.steps)[idx]
        pos0, rot0 = self.env.ee_pose(state)
        grip0 = state.info["raps_grip"]

        def body(carry, i):
            s, tp, tr, g, rsum, succ, done = carry
            phase = jnp.sum(i >= starts) - 1
            at_start = jnp.any(i == starts)
            pos, rot = self.env.ee_pose(s)
            ntp, ntr, ng = phase_target(t, self.config, idx, phase, args, pos, rot, g)
            tp, tr, g = (
                jnp.where(at_start, ntp, tp),
                jnp.where(at_start, ntr, tr),
                jnp.where(at_start, ng, g),
            )
            ns = self.env.policy_step(s, self._low_level_action(s, tp, tr, g))
            ns = ns.replace(metrics={**s.metrics, **ns.metrics}, info={**s.info, **ns.info})
            active = (i < n_steps) & ~done
            s = tree_where(active, ns, s)
            rsum = rsum + jnp.where(active, ns.reward, 0.0)
            succ = jnp.maximum(succ, jnp.where(active, ns.metrics.get("success", 0.0), 0.0))
            done = done | (active & (ns.done > 0))
            return (s, tp, tr, g, rsum, succ, done), None

        init = (state, pos0, rot0, grip0, jnp.zeros(()), jnp.zeros(()), jnp.zeros((), bool))
        (s, _, _, g, rsum, succ, done), _ = jax.lax.scan(body, init, jnp.arange(t.max_steps))
        metrics = {
            **s.metrics,
            "success": succ,
            "raps/primitive": idx.astype(jnp.float32),
            "raps/low_level_steps": n_steps.astype(jnp.float32),
        }
        return s.replace(
            reward=rsum,
            done=done.astype(jnp.float32),
            metrics=metrics,
            info={**s.info, "raps_grip": g},
        )


def arg_bounds(cfg: RapsConfig) -> tuple[np.ndarray, np.ndarray]:
    """Search space (normalised) of the whole argument block, float32 [A] each."""
    low = [v for p in cfg.primitives for v in LIBRARY[p].low]
    high = [v for p in cfg.primitives for v in LIBRARY[p].high]
    return np.asarray(low, np.float32), np.asarray(high, np.float32)


def random_action(key: jax.Array, cfg: RapsConfig) -> jax.Array:
    """Uniformly random primitive, arguments uniform over each search space (the thesis'
    random-exploration baseline); float32 [K + A]."""
    k1, k2 = jax.random.split(key)
    onehot = jax.nn.one_hot(jax.random.randint(k1, (), 0, cfg.num_primitives), cfg.num_primitives)
    low, high = arg_bounds(cfg)
    return jnp.concatenate([onehot, jax.random.uniform(k2, low.shape, minval=low, maxval=high)])
