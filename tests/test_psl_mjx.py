"""PSL in MJX (`envs_mjx.psl_tasks`): jit+vmap shapes, traced stage conditions (goldens and
agreement with the CPU `envs_mjx.core.stages`), the stage clock (advance on condition /
on timeout, episode end), IK sequencing (TCP at the pre-pose, a held cube carried along), and
a scripted solution of `psl_pick_place` with real MJX physics."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from envs_mjx.core.config import ConfigError
from envs_mjx.core.env import Wrapper, tree_where
from envs_mjx.core.stages import STAGE_TIMEOUT, GraspCondition, PlaceCondition
from envs_mjx.core.wrappers import EpisodeWrapper, VmapWrapper
from envs_mjx.psl_tasks import (
    GRASP,
    POSE_NOISE_CLEARANCE,
    PslTaskConfig,
    caged,
    grasp_condition,
    place_region,
)
from envs_mjx.raps_tasks import TCP_DOWN
from experiments.psl import EXPERIMENTS

G, P = GraspCondition(), PlaceCondition()
EYE = np.eye(3, dtype=np.float32)


@pytest.fixture(scope="module")
def pp():
    """psl_pick_place without pre-pose noise, its jitted reset and one reset state."""
    env = envs_mjx.make("psl_pick_place", approach_noise=0.0)
    reset = jax.jit(jax.vmap(env.reset))
    s = reset(jax.random.split(jax.random.PRNGKey(0), 2))
    return env, s


@pytest.fixture(scope="module")
def nut_env():
    return envs_mjx.make("psl_nut_peg", approach_noise=0.0)


@pytest.fixture(scope="module")
def nut(nut_env):
    """psl_nut_peg and a batch of two reset states (slow tests only: one more compile)."""
    return nut_env, jax.jit(jax.vmap(nut_env.reset))(jax.random.split(jax.random.PRNGKey(3), 2))


def _world(s, i=0):
    return jax.tree.map(lambda x: x[i], s)


def _cube_box_points(half=0.02, n=5):
    ax = np.linspace(-half, half, n)
    g = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    return g[np.any(np.isclose(np.abs(g), half), axis=1)].astype(np.float32)


# Traced conditions ------------------------------------------------------------------------


def test_thresholds_come_from_cpu_stages():
    cfg = PslTaskConfig()
    assert cfg.stage_timeout == STAGE_TIMEOUT == 25
    env_g, env_p = GraspCondition(), PlaceCondition()
    assert (env_g.lift, env_p.xy_radius) == (G.lift, P.xy_radius)


def test_grasp_condition_goldens():
    """Hand at the origin, identity frame: the cage box is |x| <= 0.012, |y| <= opening +
    0.005, |z - 0.09| <= 0.03. A 4 cm cube centred at hand z 0.10 with fingers at 0.013 per
    finger: the 3 x 3 point columns |x|, |y| <= 0.01 of its top and bottom faces are inside
    (18 >= 5) -> caged; lifted 3.5 cm -> grasp. Same cube 5 cm to the side -> not caged."""
    pts = _cube_box_points() + np.array([0.0, 0.0, 0.10], np.float32)
    start = jnp.array([0.0, 0.0, 0.065])
    obj = jnp.array([0.0, 0.0, 0.10])
    hp, hr = jnp.zeros(3), jnp.asarray(EYE)
    assert bool(caged(G, pts, hp, hr, jnp.asarray(0.013)))
    assert bool(grasp_condition(G, start, obj, pts, hp, hr, jnp.asarray(0.013)))
    # lifted only 2 cm (< lift 3 cm)
    assert not bool(grasp_condition(G, obj - jnp.array([0, 0, 0.02]), obj, pts, hp, hr, 0.013))
    # lifted but outside the fingers (5 cm along hand x)
    side = pts + np.array([0.05, 0.0, 0.0], np.float32)
    assert not bool(grasp_condition(G, start, obj + jnp.array([0.05, 0, 0]), side, hp, hr, 0.013))
    # fingers closed on nothing (opening < min_opening 2 mm)
    assert not bool(caged(G, pts, hp, hr, jnp.asarray(0.001)))


def test_traced_conditions_agree_with_cpu_stages():
    rng = np.random.default_rng(0)
    for _ in range(40):
        pts = rng.uniform(-0.05, 0.05, (60, 3)).astype(np.float32) + [0, 0, 0.09]
        hp = rng.uniform(-0.01, 0.01, 3).astype(np.float32)
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)) * 0.1 + np.eye(3))
        opening = float(rng.uniform(0.0, 0.04))
        ref = G.caged(pts, hp, q, opening)
        got = bool(
            caged(G, jnp.asarray(pts), jnp.asarray(hp), jnp.asarray(q, jnp.float32), opening)
        )
        assert got == ref
        obj = rng.uniform([-0.08, -0.08, -0.02], [0.08, 0.08, 0.08]).astype(np.float32)
        tgt = np.array([0.0, 0.0, 0.01], np.float32)
        assert bool(place_region(P, obj, tgt, 0.01)) == P(obj, tgt, 0.01)


def test_place_region_goldens():
    t = jnp.array([0.5, 0.15, 0.0])
    top = 0.01  # plate top
    assert bool(place_region(P, jnp.array([0.52, 0.16, 0.012]), t, top))  # on the plate
    assert not bool(place_region(P, jnp.array([0.57, 0.15, 0.012]), t, top))  # 7 cm off
    assert not bool(place_region(P, jnp.array([0.5, 0.15, 0.09]), t, top))  # 8 cm above


# Envs: shapes, constructed states ---------------------------------------------------------


@pytest.mark.slow
def test_pick_place_jit_vmap_step_shapes_finite(pp):
    env, s = pp
    assert env.observation_size == 26 and env.action_size == 7 and env.episode_length == 50
    assert s.obs.shape == (2, 26) and bool(jnp.all(jnp.isfinite(s.obs)))
    step = jax.jit(jax.vmap(env.step))
    a = jax.random.uniform(jax.random.PRNGKey(1), (2, 7), minval=-1, maxval=1)
    s2 = step(s, a)
    s2 = step(s2, a)
    assert s2.obs.shape == (2, 26)
    for x in (s2.obs, s2.reward, s2.data.qpos):
        assert bool(jnp.all(jnp.isfinite(x)))
    assert np.asarray(s2.info["stage_t"]).tolist() == [2, 2]
    assert {"reward/reach", "reward/carry", "reward/bonus", "success"} <= set(s2.metrics)
    # one-hot stage 0 is the last-but-one ... last entries of the observation
    np.testing.assert_array_equal(np.asarray(s2.obs[:, -2:]), [[1, 0], [1, 0]])


@pytest.mark.slow
def test_nut_reset_jit_vmap_shapes_finite(nut):
    nut, s = nut
    assert s.obs.shape == (2, nut.observation_size) == (2, 26)
    assert bool(jnp.all(jnp.isfinite(s.obs))) and bool(jnp.all(jnp.isfinite(s.data.qpos)))
    # sequenced to 6 cm above the handle, fingers open, gripper down
    tcp, r = jax.vmap(lambda q: nut.kin.fk(q[nut.kin.qpos_adr]))(s.data.qpos)
    g = jax.vmap(nut.grasp_point)(s.data)
    np.testing.assert_allclose(np.asarray(tcp - g), [[0, 0, 0.06]] * 2, atol=0.005)
    assert float(jnp.min(r[:, 2, 2])) < -0.99


def test_pick_place_reset_jit_vmap_shapes_finite(pp):
    env, s = pp
    assert env.observation_size == 26 and env.action_size == 7 and env.episode_length == 50
    assert s.obs.shape == (2, 26) and bool(jnp.all(jnp.isfinite(s.obs)))
    assert bool(jnp.all(jnp.isfinite(s.data.qpos)))
    np.testing.assert_array_equal(np.asarray(s.obs[:, -2:]), [[1, 0], [1, 0]])  # stage 0
    # sequenced to 6 cm above the cube, fingers open, gripper down
    tcp, r = jax.vmap(lambda q: env.kin.fk(q[env.kin.qpos_adr]))(s.data.qpos)
    g = jax.vmap(env.grasp_point)(s.data)
    np.testing.assert_allclose(np.asarray(tcp - g), [[0, 0, 0.06]] * 2, atol=0.005)
    assert float(jnp.min(r[:, 2, 2])) < -0.99
    np.testing.assert_allclose(np.asarray(s.data.qpos[:, env._finger_qadr]), 0.04)
    # per-world randomisation: the two worlds differ
    assert float(jnp.linalg.norm(s.info["stage_start"][0] - s.info["stage_start"][1])) > 1e-3


def _set_obj(env, data, pos, quat=(1.0, 0.0, 0.0, 0.0)):
    a = env._obj_qadr
    qpos = data.qpos.at[a : a + 3].set(jnp.asarray(pos)).at[a + 3 : a + 7].set(jnp.asarray(quat))
    return data.replace(qpos=qpos)


def test_env_conditions_on_constructed_states(pp):
    env, s = pp
    d = _world(s).data
    tcp, _ = env.kin.fk(d.qpos[env.kin.qpos_adr])
    # cube at the TCP (between the pads) with the fingers on it, 4 cm above its start
    start = jnp.asarray(_world(s).info["stage_start"])
    held = _set_obj(env, d, tcp).replace(
        qpos=_set_obj(env, d, tcp).qpos.at[env._finger_qadr].set(0.013)
    )
    assert bool(env.is_caged(held))
    assert bool(env.grasp_done(held, tcp - jnp.array([0.0, 0.0, 0.04])))
    assert not bool(env.grasp_done(held, tcp - jnp.array([0.0, 0.0, 0.01])))  # not lifted
    beside = _set_obj(env, held, tcp + jnp.array([0.06, 0.0, 0.0]))
    assert not bool(env.grasp_done(beside, start))  # lifted but outside the fingers
    # resting on the plate, hand far above -> placed; 8 cm beside the plate -> not
    t = env.target_pos(d)
    on = _set_obj(env, d, t + jnp.array([0.01, -0.01, 0.01 + env.HALF]))
    assert bool(env.place_done(on))
    off = _set_obj(env, d, t + jnp.array([0.08, 0.0, env.HALF]))
    assert not bool(env.place_done(off))


def test_nut_around_peg_condition(nut_env):
    nut = nut_env
    t = jnp.array([0.55, 0.12, 0.0])  # peg base on the table
    d0 = nut._make_data()
    d = d0.replace(mocap_pos=d0.mocap_pos.at[nut._target_mocap].set(t))
    # (the arm at qpos0 points straight up: nothing is in its fingers)
    down = t + jnp.array([0.004, -0.003, nut.RING_HALF_Z])  # nut on the table, peg in the hole
    assert bool(nut.place_done(_set_obj(nut, d, down)))
    beside = t + jnp.array([0.045, 0.0, nut.RING_HALF_Z])  # in the 5 cm region, not around it
    assert not bool(nut.place_done(_set_obj(nut, d, beside)))
    on_top = t + jnp.array([0.0, 0.0, 2 * nut.PEG_HALF_Z + 0.03])  # hovering over the peg top
    assert not bool(nut.place_done(_set_obj(nut, d, on_top)))


# Stage clock + sequencing -----------------------------------------------------------------


@pytest.fixture(scope="module")
def advance(pp):
    env, _ = pp
    return jax.jit(env.advance)


def test_timed_out_grasp_sequences_to_place_prepose_without_carry(pp, advance):
    env, s = pp
    w = _world(s)
    info = {**w.info, "stage_t": jnp.asarray(STAGE_TIMEOUT - 1, jnp.int32)}
    data, info, done, timed_out = advance(w.data, info, jnp.asarray(False))
    assert int(info["stage"]) == 1 and int(info["stage_t"]) == 0 and int(info["stages_met"]) == 0
    assert not bool(done) and bool(timed_out)
    # nothing held: TCP 6 cm above the place point (plate top + cube half), gripper down
    tcp, r = env.kin.fk(data.qpos[env.kin.qpos_adr])
    want = env._place_point(data) + jnp.array([0.0, 0.0, 0.06])
    assert float(jnp.linalg.norm(tcp - want)) < 0.004, (tcp, want)
    assert float(jnp.linalg.norm(r - jnp.asarray(TCP_DOWN))) < 0.02
    assert float(jnp.max(jnp.abs(data.qvel))) == 0.0
    # the cube stays where it was
    np.testing.assert_allclose(env.object_pose(data)[0], env.object_pose(w.data)[0], atol=1e-6)


def test_sequencing_carries_the_held_cube(pp, advance):
    env, s = pp
    w = _world(s)
    d = w.data
    tcp0, _ = env.kin.fk(d.qpos[env.kin.qpos_adr])
    d = _set_obj(env, d, tcp0 + jnp.array([0.0, 0.0, 0.003]))
    d = d.replace(qpos=d.qpos.at[env._finger_qadr].set(0.013))
    data, info, done, timed_out = advance(d, w.info, jnp.asarray(True))  # grasp met
    assert int(info["stage"]) == 1 and int(info["stage_t"]) == 0 and int(info["stages_met"]) == 1
    assert not bool(done) and not bool(timed_out)
    tcp1, _ = env.kin.fk(data.qpos[env.kin.qpos_adr])
    obj1, _ = env.object_pose(data)
    np.testing.assert_allclose(np.asarray(obj1 - tcp1), [0.0, 0.0, 0.003], atol=1e-3)
    want = env._place_point(data) + jnp.array([0.0, 0.0, 0.06])  # the held cube 6 cm above
    assert float(jnp.linalg.norm(obj1 - want)) < 0.005, (obj1, want)
    assert bool(env.is_caged(data))  # still between the fingers
    np.testing.assert_allclose(info["stage_start"], obj1, atol=1e-6)


def test_advance_on_timeout_and_episode_end(pp, advance):
    env, s = pp
    w = _world(s)
    info = {**w.info, "stage_t": jnp.asarray(STAGE_TIMEOUT - 2, jnp.int32)}
    _, i1, done, to = advance(w.data, info, jnp.asarray(False))
    assert int(i1["stage"]) == 0 and int(i1["stage_t"]) == STAGE_TIMEOUT - 1 and not bool(to)
    _, i2, done, to = advance(w.data, i1, jnp.asarray(False))
    assert int(i2["stage"]) == 1 and int(i2["stage_t"]) == 0 and bool(to) and not bool(done)
    assert int(i2["stages_met"]) == 0  # a timed-out stage counts as failed
    _, i3, done, to = advance(w.data, i2, jnp.asarray(True))  # last stage met -> episode ends
    assert bool(done) and not bool(to) and int(i3["stage"]) == 1


def test_pose_noise_prepose_distribution(pp, monkeypatch):
    """`pose_noise` sigma: the pre-pose moves by N(0, sigma^2) per axis, z kept
    `POSE_NOISE_CLEARANCE` over the stage target; sigma 0 keeps the uniform
    `approach_noise` draw exactly (same RNG stream as before the option)."""
    env, s = pp
    w = _world(s)
    keys = jax.random.split(jax.random.PRNGKey(5), 4000)
    stage, held = jnp.zeros((), jnp.int32), jnp.zeros((), bool)
    base, _ = env.prepose(w.data, stage, keys[0], held)  # approach_noise 0: noiseless

    def draw(**cfg):
        monkeypatch.setattr(env, "config", dataclasses.replace(env.config, **cfg))
        f = jax.jit(jax.vmap(lambda k: env.prepose(w.data, stage, k, held)[0]))
        return np.asarray(f(keys)) - np.asarray(base)

    sigma = 0.02
    d = draw(pose_noise=sigma, approach_noise=0.0)
    n = len(keys)
    np.testing.assert_allclose(d[:, :2].mean(0), 0.0, atol=4 * sigma / np.sqrt(n))
    np.testing.assert_allclose(d[:, :2].std(0), sigma, rtol=0.06)
    floor = POSE_NOISE_CLEARANCE - env.config.approach_height  # -2 cm
    assert d[:, 2].min() >= floor - 1e-6
    clipped = np.mean(d[:, 2] <= floor + 1e-6)  # P(N(0, 1) < -1) = 0.159
    assert 0.13 < clipped < 0.19, clipped
    high = np.mean(d[:, 2] > sigma)  # above the floor z is untouched: P(N(0, 1) > 1)
    assert 0.13 < high < 0.19, high
    u = draw(pose_noise=0.0, approach_noise=0.01)
    want = np.asarray(jax.vmap(lambda k: jax.random.uniform(k, (3,), minval=-0.01, maxval=0.01))(keys))
    np.testing.assert_allclose(u, want, atol=1e-6)


def test_config_validation_and_presets():
    with pytest.raises(ConfigError, match="stage_timeout"):
        envs_mjx.make("psl_pick_place", stage_timeout=0)
    with pytest.raises(ConfigError, match="pose_noise"):
        envs_mjx.make("psl_pick_place", pose_noise=-0.01)
    with pytest.raises(ConfigError, match="kp"):
        dataclasses.replace(PslTaskConfig(), kp=(1.0,))
    for name, mod in EXPERIMENTS.items():
        assert mod.ENV == name
        p = mod.presets()
        assert p["full"]["ppo"]["num_envs"] >= 2048 and p["quick"]["ppo"]["num_envs"] <= 64
        assert p["full"]["ppo"]["unroll_length"] == STAGE_TIMEOUT


# Scripted solution ------------------------------------------------------------------------


def run_scripted(env, lift_below, retract_above, gain, n, seed):
    act = jax.vmap(lambda s: env.expert_action(s, lift_below, retract_above, gain))
    step = jax.jit(lambda s: jax.vmap(env.step)(s, act(s)))
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(seed), n))
    done = np.zeros(n)
    succ, comp = np.zeros(n), np.zeros(n)
    for _ in range(env.episode_length):
        s = step(s)
        alive = 1.0 - done
        succ += alive * np.asarray(s.metrics["success"])
        comp += alive * np.asarray(s.metrics["stage_complete"])
        done = np.maximum(done, np.asarray(s.done))
    return succ, comp, done


@pytest.mark.slow
def test_scripted_pick_place_succeeds():
    env = envs_mjx.make("psl_pick_place")
    succ, comp, done = run_scripted(env, 0.017, 0.035, 2.0, 16, 1)
    assert done.all()  # every episode ended by its last stage within 2 x 25 steps
    assert succ.sum() >= 13, (succ, comp)  # measured 15/16
    assert (comp[succ > 0] == 2).all()


@pytest.mark.slow
def test_scripted_nut_peg_succeeds(nut):
    """Grasp the handle (4 cm wide, like the cube), lift, lower the ring over the peg."""
    env, _ = nut
    succ, comp, done = run_scripted(env, 0.017, 0.025, 5.0, 8, 1)  # 4/4 on a 4-world batch
    assert done.all()
    assert succ.sum() >= 6, (succ, comp)


@pytest.mark.slow
def test_nut_peg_jit_vmap_step_finite(nut):
    nut, s = nut
    step = jax.jit(jax.vmap(nut.step))
    a = jax.random.uniform(jax.random.PRNGKey(6), (2, 7), minval=-1, maxval=1)
    for _ in range(3):
        s = step(s, a)
    for x in (s.obs, s.reward, s.data.qpos):
        assert bool(jnp.all(jnp.isfinite(x)))
    assert s.obs.shape == (2, 26)


# Batch-guarded sequencing (issue 8) -------------------------------------------------------


class _AlwaysSequence(Wrapper):
    """The pre-guard step, kept verbatim as the reference: the Sequencing Module's IK move
    computed in every world on every step and kept where a non-last stage ended."""

    has_sequence_phase = False

    def policy_step(self, state, action):
        e, cfg, info = self.env, self.env.config, state.info
        data = e.apply_action(state.data, action)
        stage = info["stage"]
        cond = e.stage_condition(data, stage, info["stage_start"])
        terms = e._terms(data, stage, info["stage_start"], cond)
        success = cond & (stage == e.n_stages - 1) & (info["stages_met"] == e.n_stages - 1)
        t = info["stage_t"] + 1
        timed_out = (t >= cfg.stage_timeout) & ~cond
        ended = cond | timed_out
        last = stage == e.n_stages - 1
        nxt = jnp.where(ended & ~last, stage + 1, stage)
        key, k_seq = jax.random.split(info["rng"])
        grasped = cond & (jnp.asarray(e._stage_kind)[stage] == GRASP)
        data = tree_where(ended & ~last, e.sequence(data, nxt, k_seq, grasped), data)
        start, _ = e.object_pose(data)
        info = {
            **info,
            "rng": key,
            "t": info["t"] + 1,
            "stage": nxt,
            "stage_t": jnp.where(ended, 0, t),
            "stage_start": jnp.where(ended, start, info["stage_start"]),
            "stages_met": info["stages_met"] + cond.astype(jnp.int32),
        }
        obs = e._local_obs(data, nxt, info["stage_t"], info["stage_start"])
        diverged = ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(obs)))
        ok = (~diverged).astype(jnp.float32)
        metrics = {f"reward/{k}": ok * v for k, v in terms.items()}
        metrics.update(
            stage_complete=ok * cond.astype(jnp.float32),
            stage_timeout=ok * timed_out.astype(jnp.float32),
            success=ok * success.astype(jnp.float32),
        )
        return state.replace(
            data=data,
            obs=jnp.where(jnp.isfinite(obs), obs, 0.0),
            reward=jnp.where(diverged, 0.0, cfg.reward_scale * sum(terms.values())),
            done=((ended & last) | diverged).astype(jnp.float32),
            metrics=metrics,
            info=info,
        )


#: Keys of the deferred-move protocol, which the reference does not maintain.
_PHASE_KEYS = ("sequence_pending", "sequence_key", "sequence_held", "step_raw")
_GUARD_STEPS = 6


class _Given(Wrapper):
    """`reset(i)` = world i of a given batch: lets `EpisodeWrapper` add its keys to the `pp`
    states without tracing another MJX reset."""

    def __init__(self, env, batch):
        super().__init__(env)
        self.batch = batch

    def reset(self, i):
        return jax.tree.map(lambda x: x[i], self.batch)


@pytest.fixture(scope="module")
def guarded_vs_always(pp):
    """Four worlds stepped 6 times through the batch-guarded `VmapWrapper(EpisodeWrapper(
    task))` and through the same stack over the always-sequence reference, same start and
    actions; pre-pose noise on (1 cm) so the move's RNG matters. World 0's grasp times out
    at step 1, world 1's at step 4; world 2 holds the cube (caged, start 10 cm below) and
    holds still: grasp met at step 1, cube carried; world 3 is in the place stage with the
    cube on the plate: success, episode over at step 1 (last stage: no move). `env.sequence`
    is counted by a debug callback per step: steps 2, 3, 5, 6 advance no stage."""
    env, s2 = pp
    calls = []
    orig = env.sequence

    def counted(data, stage, key, held):
        jax.debug.callback(lambda: calls.append(1))
        return orig(data, stage, key, held)

    guarded = VmapWrapper(EpisodeWrapper(env, env.episode_length))
    always = VmapWrapper(EpisodeWrapper(_AlwaysSequence(env), env.episode_length))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(env, "sequence", counted)
        mp.setattr(env, "config", dataclasses.replace(env.config, approach_noise=0.01))
        s4 = jax.tree.map(lambda x: jnp.concatenate([x, x]), s2)
        s = jax.vmap(EpisodeWrapper(_Given(env, s4), env.episode_length).reset)(jnp.arange(4))
        qpos = s.data.qpos
        a = env._obj_qadr
        tcp, _ = jax.vmap(lambda q: env.kin.fk(q[env.kin.qpos_adr]))(qpos)
        t = s.data.mocap_pos[3, env._target_mocap]
        qpos = qpos.at[2, a : a + 3].set(tcp[2])  # the cube in world 2's open hand
        qpos = qpos.at[3, a : a + 3].set(t + jnp.array([0.01, 0.0, 0.011 + env.HALF]))
        info = dict(s.info)
        info["rng"] = jax.random.split(jax.random.PRNGKey(5), 4)
        info["stage_t"] = jnp.array([STAGE_TIMEOUT - 1, STAGE_TIMEOUT - 4, 0, 0], jnp.int32)
        info["stage_start"] = info["stage_start"].at[2].set(tcp[2] - jnp.array([0, 0, 0.1]))
        info["stage"] = info["stage"].at[3].set(1)
        info["stages_met"] = info["stages_met"].at[3].set(1)
        s0 = s.replace(data=s.data.replace(qpos=qpos), info=info)
        acts = jax.random.uniform(jax.random.PRNGKey(7), (_GUARD_STEPS, 4, 7), minval=-1)
        acts = acts.at[:, 2].set(jnp.array([0, 0, 0, 0, 0, 0, -1.0]))  # world 2 holds still
        out = {}
        for name, stack in (("guarded", guarded), ("always", always)):
            step, st, traj, counts = jax.jit(stack.step), s0, [], []
            for i in range(_GUARD_STEPS):
                n0 = len(calls)
                st = jax.block_until_ready(step(st, acts[i]))
                jax.effects_barrier()
                traj.append(st)
                counts.append(len(calls) - n0)
            out[name] = (traj, counts)
    return env, out, s0, acts


def test_guarded_sequencing_matches_always_sequence(guarded_vs_always):
    env, out, _, _ = guarded_vs_always
    (g, _), (r, _) = out["guarded"], out["always"]
    s1 = g[0]
    # the constructed events happened: advances in worlds 0 and 2 at step 1, world 3 done
    np.testing.assert_array_equal(np.asarray(s1.info["stage"]), [1, 0, 1, 1])
    np.testing.assert_array_equal(np.asarray(s1.info["stages_met"]), [0, 0, 1, 2])
    np.testing.assert_array_equal(np.asarray(s1.done), [0, 0, 0, 1])
    np.testing.assert_array_equal(np.asarray(s1.metrics["success"]), [0, 0, 0, 1])
    np.testing.assert_array_equal(np.asarray(g[3].info["stage"]), [1, 1, 1, 1])
    assert bool(env.is_caged(_world(s1.data, 2)))  # the cube went along with the hand
    _assert_same_trajectory(g, r)


def _assert_same_trajectory(got, ref, atol=0.0):
    """Equal data, obs, reward, done, metrics and info (but the deferred-move keys, which
    the reference lacks) at every step: bitwise, or within `atol` (then of `data` only qpos
    and qvel: rounding gets amplified in contact accelerations and forces)."""
    for i, (sg, sr) in enumerate(zip(got, ref, strict=True)):
        parts = {p: (getattr(sg, p), getattr(sr, p)) for p in ("obs", "reward", "done")}
        data = (
            (sg.data, sr.data)
            if atol == 0
            else ((sg.data.qpos, sg.data.qvel), (sr.data.qpos, sr.data.qvel))
        )
        parts.update(metrics=(sg.metrics, sr.metrics), data=data)
        keys = [k for k in sr.info if k not in _PHASE_KEYS]
        parts.update({f"info[{k}]": (sg.info[k], sr.info[k]) for k in keys})
        for name, (x, y) in parts.items():
            jax.tree.map(
                lambda a, b, n=name, i=i: np.testing.assert_allclose(
                    np.asarray(a), np.asarray(b), rtol=0, atol=atol, err_msg=f"step {i + 1} {n}"
                ),
                x,
                y,
            )


def test_guard_skips_sequencing_when_no_world_advances(guarded_vs_always):
    """The IK move runs only on steps 1 and 4 (a stage ended in some world); the reference,
    like the code before the guard, evaluates it in every world on every step."""
    _, out, _, _ = guarded_vs_always
    guarded, always = out["guarded"][1], out["always"][1]
    assert all(c > 0 for c in always), always
    assert [c > 0 for c in guarded] == [True, False, False, True, False, False], guarded


@pytest.mark.slow
def test_unwrapped_step_and_action_repeat_match_always_sequence(guarded_vs_always, monkeypatch):
    """The contract beyond `VmapWrapper`: the task's own `step` (its per-world `lax.cond`)
    under a bare `vmap`, and `EpisodeWrapper(action_repeat=2)` (the move inside the repeat
    loop), both step like the always-sequence reference from its previous state, to float
    rounding (the programs fuse differently): atol 1e-6 for one step (measured <= 2e-7);
    1e-3 for a 2-sub-step repeat, where the carried cube's rounding goes through one more
    contact sub-step (measured 1.9e-4 on its qvel; a move skipped between sub-steps would
    be off by cm)."""
    env, out, s0, acts = guarded_vs_always
    monkeypatch.setattr(env, "config", dataclasses.replace(env.config, approach_noise=0.01))

    def one_step_each(step, ref, repeat):
        prev = [s0] + ref[:-1]
        return [step(p, acts[i]) for i, p in enumerate(prev[:repeat])]

    ref = out["always"][0]
    step = jax.jit(jax.vmap(EpisodeWrapper(env, env.episode_length).step))
    _assert_same_trajectory(one_step_each(step, ref, _GUARD_STEPS), ref, atol=1e-6)
    assert not EpisodeWrapper(env, 50, action_repeat=2).has_sequence_phase
    trajs = {}
    for name, task in (("always", _AlwaysSequence(env)), ("guarded", env)):
        stack = VmapWrapper(EpisodeWrapper(task, env.episode_length, action_repeat=2))
        step, st, trajs[name] = jax.jit(stack.step), s0, []
        for i in range(3):
            st = step(st, acts[i])
            trajs[name].append(st)
    ref = trajs["always"]
    np.testing.assert_array_equal(np.asarray(ref[1].info["stage"]), [1, 1, 1, 1])
    got = one_step_each(jax.jit(stack.step), ref, 3)
    _assert_same_trajectory(got, ref, atol=1e-3)


@pytest.mark.slow  # warp's LLVM kernel compile on a cold CPU
def test_pick_place_on_warp_matches_mjx_jax():
    """`impl="warp"` (MuJoCo Warp, here on warp's CPU device) steps the PSL task as MJX-jax
    does under jit+vmap, its data made in the traced reset with a contact buffer for the
    whole batch (its default holds one world's): same keys and actions, same states."""
    b = 4
    keys = jax.random.split(jax.random.PRNGKey(1), b)
    act = jnp.tile(jnp.array([0.0, 0.0, -0.5, 0.0, 0.0, 0.0, 1.0]), (b, 1))
    out = {}
    for impl in ("jax", "warp"):
        env = envs_mjx.make("psl_pick_place", impl=impl, naconmax=48 * b)
        s = jax.jit(jax.vmap(env.reset))(keys)
        step = jax.jit(jax.vmap(env.step))
        states = [s]
        for _ in range(3):
            states.append(step(states[-1], act))
        out[impl] = states
    shared = [x.shape for x in jax.tree.leaves(out["warp"][0].data) if x.ndim and x.shape[0] != b]
    assert shared  # the contact buffer over all worlds
    np.testing.assert_allclose(out["warp"][0].obs, out["jax"][0].obs, atol=1e-5)
    w, j = out["warp"][-1], out["jax"][-1]
    assert np.all(np.isfinite(w.obs)) and np.all(np.isfinite(w.reward))
    assert float(jnp.abs(w.data.qpos - out["warp"][0].data.qpos).max()) > 1e-3  # it moved
    np.testing.assert_allclose(w.data.qpos, j.data.qpos, atol=1e-4)
    np.testing.assert_allclose(w.obs, j.obs, atol=1e-4)
    np.testing.assert_allclose(w.reward, j.reward, atol=1e-4)
