"""Env contract and wrappers on a tiny pure-JAX env: truncation vs termination, auto-reset
with fresh randomness, batched terminal phase, config errors, registry."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from envs_mjx.core import AutoResetWrapper, EpisodeWrapper, State, VmapWrapper, wrap_for_training
from envs_mjx.core.config import (
    ConfigError,
    apply_overrides,
    field,
    from_dict,
    parse_assignments,
    to_dict,
)
from envs_mjx.core.env import Env


class Counter(Env):
    """x starts at a random value in [0, 1); each step adds the action; the task terminates
    at x > 10 and, with `horizon`, runs a terminal phase (x *= 100) at t == horizon."""

    def __init__(self, horizon: int | None = None):
        self.horizon = horizon
        self.has_terminal_phase = horizon is not None
        self.mjx_model = jnp.ones(())  # stands in for the model (randomisation test)

    def reset(self, key):
        key, sub = jax.random.split(key)
        x = jax.random.uniform(sub) * self.mjx_model
        info = {"rng": key, "t": jnp.zeros((), jnp.int32), "terminal_pending": jnp.zeros((), bool),
                "terminal_calls": jnp.zeros((), jnp.int32), "truncation": jnp.zeros(())}
        return State(data={"x": x}, obs=jnp.stack([x]), reward=jnp.zeros(()), done=jnp.zeros(()),
                     metrics={"x": x}, info=info)

    def policy_step(self, state, action):
        x = state.data["x"] + action[0]
        t = state.info["t"] + 1
        pending = (t == self.horizon) if self.horizon else jnp.zeros((), bool)
        done = jnp.where((x > 10) | pending, 1.0, 0.0)
        info = {**state.info, "t": t, "terminal_pending": pending}
        return state.replace(data={"x": x}, obs=jnp.stack([x]), reward=action[0], done=done,
                             metrics={"x": x}, info=info)

    def terminal_phase(self, state):
        info = {**state.info, "terminal_pending": jnp.zeros((), bool),
                "terminal_calls": state.info["terminal_calls"] + 1}
        return state.replace(reward=state.reward + 100.0, info=info)

    @property
    def action_size(self):
        return 1


def test_episode_wrapper_truncation_vs_termination():
    env = EpisodeWrapper(Counter(), episode_length=3)
    s = env.reset(jax.random.PRNGKey(0))
    for _ in range(3):
        s = env.step(s, jnp.array([1.0]))
    assert float(s.done) == 1.0 and float(s.info["truncation"]) == 1.0  # time limit
    s = env.reset(jax.random.PRNGKey(0))
    s = env.step(s, jnp.array([20.0]))
    assert float(s.done) == 1.0 and float(s.info["truncation"]) == 0.0  # terminal state
    assert float(s.info["episode_metrics"]["sum_reward"]) == 20.0


def test_auto_reset_draws_fresh_states_and_keeps_final_step():
    env = wrap_for_training(Counter(), episode_length=2)
    keys = jax.random.split(jax.random.PRNGKey(1), 4)
    s0 = jax.jit(env.reset)(keys)
    step = jax.jit(env.step)
    s1 = step(s0, jnp.ones((4, 1)))
    s2 = step(s1, jnp.ones((4, 1)))
    np.testing.assert_array_equal(s2.done, 1.0)
    np.testing.assert_array_equal(s2.info["truncation"], 1.0)
    # final_obs holds the pre-reset observation: x0 + 2; obs is a fresh start in [0, 1).
    np.testing.assert_allclose(s2.info["final_obs"][:, 0], s0.obs[:, 0] + 2.0, rtol=1e-6)
    assert np.all(np.asarray(s2.obs[:, 0]) < 1.0)
    assert not np.allclose(s2.obs, s0.obs)  # new randomness, not the first state again
    np.testing.assert_allclose(s2.info["episode_metrics"]["sum_reward"], 2.0)
    assert np.all(np.asarray(s2.info["steps"]) == 0)  # the reset world starts a new episode
    s3 = step(s2, jnp.ones((4, 1)))
    assert np.all(np.asarray(s3.info["steps"]) == 1)
    np.testing.assert_allclose(s3.info["episode_metrics"]["sum_reward"], 1.0)


def test_batched_terminal_phase_runs_once_per_episode():
    env = wrap_for_training(Counter(horizon=3), episode_length=3)
    s = env.reset(jax.random.split(jax.random.PRNGKey(2), 3))
    step = jax.jit(env.step)
    rewards = []
    for _ in range(3):
        s = step(s, jnp.ones((3, 1)))
        rewards.append(np.asarray(s.reward))
    np.testing.assert_allclose(rewards[0], 1.0)
    np.testing.assert_allclose(rewards[2], 101.0)  # success bonus added by the terminal phase
    np.testing.assert_allclose(s.info["episode_metrics"]["sum_reward"], 103.0)
    np.testing.assert_array_equal(s.info["truncation"], 0.0)  # the task terminated itself


def test_unbatched_step_runs_terminal_phase():
    env = Counter(horizon=2)
    s = env.reset(jax.random.PRNGKey(0))
    s = jax.jit(env.step)(s, jnp.array([1.0]))
    assert int(s.info["terminal_calls"]) == 0
    s = jax.jit(env.step)(s, jnp.array([1.0]))
    assert int(s.info["terminal_calls"]) == 1 and float(s.reward) == 101.0


def test_vmap_wrapper_per_world_randomisation():
    def randomize(model, keys):
        scale = jax.vmap(lambda k: 1.0 + jax.random.uniform(k) * 0.0 + 0.0)(keys)
        scale = scale * jnp.arange(1, keys.shape[0] + 1)
        return scale, 0

    env = VmapWrapper(Counter(), randomization_fn=randomize, num_worlds=3)
    s = env.reset(jax.random.split(jax.random.PRNGKey(0), 3))
    s_plain = VmapWrapper(Counter()).reset(jax.random.split(jax.random.PRNGKey(0), 3))
    np.testing.assert_allclose(s.obs[:, 0], s_plain.obs[:, 0] * jnp.array([1.0, 2.0, 3.0]), rtol=1e-6)
    with pytest.raises(ValueError, match="num_worlds"):
        VmapWrapper(Counter(), randomization_fn=randomize)


def test_autoreset_observation_size_and_action_size_forwarded():
    env = AutoResetWrapper(VmapWrapper(EpisodeWrapper(Counter(), 5)))
    assert env.observation_size == 1 and env.action_size == 1
    assert env.episode_length == 5 and isinstance(env.unwrapped, Counter)


@dataclasses.dataclass(frozen=True)
class _Cfg:
    n: int = field(3, doc="a count", low=1)
    mode: str = field("a", doc="a mode", choices=("a", "b"))
    xs: tuple[float, ...] = field((0.1, 0.2), doc="a range")


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match=r"^n: must be >= 1"):
        apply_overrides(_Cfg(), {"n": 0})
    with pytest.raises(ConfigError, match=r"^n: expected an integer"):
        apply_overrides(_Cfg(), {"n": "three"})
    with pytest.raises(ConfigError, match=r"^mode: must be one of"):
        apply_overrides(_Cfg(), {"mode": "c"})
    with pytest.raises(ConfigError, match=r"^bogus: unknown field"):
        apply_overrides(_Cfg(), {"bogus": 1})
    # --set FIELD=VALUE items: the value keeps any later '='; a bad item names the flag.
    sets = parse_assignments(["n=2", "mode=b", "asset.kind=a=b"])
    assert sets == {"n": "2", "mode": "b", "asset.kind": "a=b"}
    assert apply_overrides(_Cfg(), {"n": sets["n"], "mode": sets["mode"]}).n == 2
    with pytest.raises(ConfigError, match=r"^--set: expected FIELD=VALUE, got 'n'$"):
        parse_assignments(["n"])
    with pytest.raises(ConfigError, match=r"^--env: expected FIELD=VALUE, got '=3'$"):
        parse_assignments(["=3"], flag="--env")
    cfg = apply_overrides(_Cfg(), {"n": "7", "xs": "0.5,0.6"})
    assert cfg.n == 7 and cfg.xs == (0.5, 0.6)
    assert from_dict(_Cfg, to_dict(cfg)) == cfg


def test_registry_and_make_errors():
    assert "pick" in envs_mjx.registered()
    with pytest.raises(ConfigError, match=r"^env: unknown env 'nope'"):
        envs_mjx.make("nope")
    with pytest.raises(ConfigError, match=r"^object_x: "):
        envs_mjx.make("pick", object_x=(0.7, 0.3))
    with pytest.raises(ConfigError, match=r"^impl: must be one of"):
        envs_mjx.make("pick", impl="cuda")


def test_bench_env_reports_throughput_and_writes_json(tmp_path):
    from genjax.bench import bench_env, write_json

    class Timed(Counter):
        episode_length = 3  # the task's own horizon, as ManipGen skills have

    res = bench_env("counter", num_envs=8, steps=5, repeats=2, env=Timed(horizon=3))
    assert res["num_envs"] == 8 and res["steps_per_call"] == 5 and len(res["rollout_s"]) == 2
    assert res["env_steps_per_s"] > 0 and res["finite_reward"]
    path = tmp_path / "b.json"
    write_json(res, str(path))
    import json

    assert json.loads(path.read_text())["env"] == "counter"


def test_warp_graph_mode_reaches_the_mujoco_warp_model():
    """`warp_graph_mode` is the graph mode MuJoCo Warp's FFI calls run under; `auto` keeps
    MJX's own choice (JAX on warp's CPU device) and a bad name is refused naming the field."""
    pytest.importorskip("mujoco_warp")
    import mujoco
    import warp as wp

    from envs_mjx.core.backend import put_model
    from envs_mjx.core.config import ConfigError

    m = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><freejoint/><geom size='.1'/></body></worldbody></mujoco>"
    )
    modes = wp.JaxCallableGraphMode
    assert put_model(m, "warp", "auto").opt._impl.graph_mode == modes.JAX  # CPU here
    assert put_model(m, "warp", "none").opt._impl.graph_mode == modes.NONE
    assert put_model(m, "warp", "warp_staged").opt._impl.graph_mode == modes.WARP_STAGED
    assert put_model(m, "jax", "none").impl.value == "jax"  # ignored for MJX-jax
    with pytest.raises(ConfigError, match="warp_graph_mode"):
        put_model(m, "warp", "cuda")


class _WarpTask(Env):
    """A one-body task holding a MuJoCo Warp model (graph mode JAX on warp's CPU device)."""

    def __init__(self, impl: str = "warp"):
        import mujoco

        from envs_mjx.core.backend import put_model

        m = mujoco.MjModel.from_xml_string(
            "<mujoco><worldbody><body><freejoint/><geom size='.1'/></body></worldbody></mujoco>"
        )
        self.mjx_model = put_model(m, impl, "auto")
        self.table = np.arange(3)

    def reset(self, key):
        raise NotImplementedError

    def policy_step(self, state, action):
        raise NotImplementedError

    @property
    def action_size(self) -> int:
        return 1


def test_with_warp_graph_mode_copies_the_task_under_another_mode():
    """`with_warp_graph_mode` gives the unwrapped task again with only the graph mode
    changed (static model data, so a separate program); the original keeps its mode."""
    pytest.importorskip("mujoco_warp")
    import warp as wp

    from envs_mjx.core.backend import with_warp_graph_mode

    modes = wp.JaxCallableGraphMode
    task = _WarpTask()
    other = with_warp_graph_mode(EpisodeWrapper(task, 5), "none")
    assert other is not task and type(other) is _WarpTask and other.table is task.table
    assert other.mjx_model.opt._impl.graph_mode == modes.NONE
    assert task.mjx_model.opt._impl.graph_mode == modes.JAX
    assert jax.tree_util.tree_structure(other.mjx_model) != jax.tree_util.tree_structure(
        task.mjx_model
    )
    np.testing.assert_array_equal(other.mjx_model.body_mass, task.mjx_model.body_mass)

    def heavier(model, keys):  # per-world randomisation builds on the model it is given
        mass = model.body_mass[None] * (1.0 + jnp.arange(len(keys)))[:, None]
        in_axes = jax.tree.map(lambda _: None, model).tree_replace({"body_mass": 0})
        return model.tree_replace({"body_mass": mass}), in_axes

    batched = VmapWrapper(other, heavier, num_worlds=2)  # e.g. the evaluator's worlds
    assert batched._model_v.opt._impl.graph_mode == modes.NONE
    assert with_warp_graph_mode(task, "auto") is task
    mjx_task = _WarpTask("jax")
    assert with_warp_graph_mode(mjx_task, "none") is mjx_task  # MJX-jax has no graphs
    with pytest.raises(ConfigError, match="^warp_graph_mode:"):
        with_warp_graph_mode(task, "graphs")


def test_warp_stream_refcount_keeps_a_stream_registered_while_a_wrapper_lives():
    """Counted registration: two wrappers of one stream register it once, and it stays
    registered until the last of them goes (a stale wrapper freed first no longer removes
    the stream a newer one is capturing on); installing twice keeps one layer of counts."""
    from envs_mjx.core import warp_streams as mod

    class Core:  # warp's native map: no reference count
        def __init__(self):
            self.registered, self.calls = set(), []

        def wp_cuda_stream_register(self, ctx, stream):
            self.calls.append(("register", stream))
            self.registered.add((ctx, stream))

        def wp_cuda_stream_unregister(self, ctx, stream):
            self.calls.append(("unregister", stream))
            self.registered.discard((ctx, stream))

    core = Core()
    counts = mod.install(core)
    assert mod.install(core) is counts  # idempotent: no second layer
    core.wp_cuda_stream_register(7, 0xABC)  # stale wrapper
    core.wp_cuda_stream_register(7, 0xABC)  # the current callback's wrapper
    core.wp_cuda_stream_register(7, 0xDEF)  # another stream
    core.wp_cuda_stream_unregister(7, 0xABC)  # the stale one is freed late
    assert (7, 0xABC) in core.registered and counts[(7, 0xABC)] == 1
    core.wp_cuda_stream_unregister(7, 0xABC)
    assert (7, 0xABC) not in core.registered and (7, 0xDEF) in core.registered
    assert core.calls == [("register", 0xABC), ("register", 0xDEF), ("unregister", 0xABC)]
    core.wp_cuda_stream_unregister(7, 0x123)  # not registered through the counts: passed on
    assert core.calls[-1] == ("unregister", 0x123) and not counts.get((7, 0x123))




def test_warp_models_get_counted_streams_unless_switched_off(monkeypatch):
    """`put_model(impl="warp")` installs the counts in this process's real warp runtime
    (once), and `GENJAX_WARP_STREAM_REFCOUNT=0` leaves warp as it is."""
    pytest.importorskip("mujoco_warp")
    import warp as wp

    from envs_mjx.core import warp_streams

    _WarpTask()
    core = wp._src.context.runtime.core
    assert warp_streams.active() and core.wp_cuda_stream_register.__name__ == "counted_register"
    first = core.wp_cuda_stream_register
    assert warp_streams.ensure() and core.wp_cuda_stream_register is first  # installed once
    monkeypatch.setattr(warp_streams, "_counts", None)
    monkeypatch.setenv("GENJAX_WARP_STREAM_REFCOUNT", "0")
    assert not warp_streams.ensure() and not warp_streams.active()


def test_follow_mocap_places_a_mocap_bodys_children_as_c_mujoco_does():
    # MJX impl="jax" lays out the body tree from body_pos/body_quat and only then sets the
    # mocap bodies' own poses: a door hinged on a mocap root stayed where the model put it
    # (every grasp_handle handle at 0.4 m while its root moved). follow_mocap places the
    # root first, so the children match C MuJoCo's mj_kinematics.
    import mujoco
    from mujoco import mjx

    from envs_mjx.core.backend import follow_mocap, mocap_parents

    xml = """<mujoco><worldbody>
      <body name="plain" mocap="true" pos="0 1 0"><geom size=".01"/></body>
      <body name="root" mocap="true" pos="0.5 0 0.4">
        <body name="panel" pos="0 0.1 0"><joint type="hinge" axis="0 0 1"/>
          <geom type="box" size=".01 .1 .1"/>
          <body name="handle" pos="-0.03 0.15 0"><geom size=".01"/></body></body></body>
    </worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    bodies, mids = mocap_parents(m)
    assert bodies == (m.body("root").id,) and mids == (int(m.body_mocapid[m.body("root").id]),)
    d = mujoco.MjData(m)
    d.qpos[:] = 0.7
    d.mocap_pos[mids[0]] = [0.6, -0.2, 0.3]
    d.mocap_quat[mids[0]] = [np.cos(0.4), 0.0, 0.0, np.sin(0.4)]
    mujoco.mj_kinematics(m, d)
    mx = mjx.put_model(m, impl="jax")
    dx = mjx.make_data(m, impl="jax").replace(
        qpos=jnp.asarray(d.qpos), mocap_pos=jnp.asarray(d.mocap_pos),
        mocap_quat=jnp.asarray(d.mocap_quat))  # fmt: skip
    kin = jax.jit(mjx.kinematics)
    got = kin(follow_mocap(mx, dx, bodies, mids), dx)
    np.testing.assert_allclose(got.xpos, d.xpos, atol=1e-6)
    np.testing.assert_allclose(got.geom_xpos, d.geom_xpos, atol=1e-6)
    h = m.body("handle").id
    # without it MJX-jax leaves the handle behind (if MJX ever places them itself, this
    # assertion fails and follow_mocap is redundant)
    assert np.linalg.norm(np.asarray(kin(mx, dx).xpos[h]) - d.xpos[h]) > 0.1
    assert follow_mocap(mx, dx, (), ()) is mx
