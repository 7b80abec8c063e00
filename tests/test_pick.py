"""The pick skill: jit+vmap shapes/finiteness, initial-state distribution, reward-term golden
values, success detector golden cases (scripted close+lift)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from envs_mjx.skills.pick import REWARD_TERMS, _reward_grasp_keypoint, multi_scale

B = 4


@pytest.fixture(scope="module")
def rollout(pick_env):
    benv = envs_mjx.wrap_for_training(pick_env)
    s0 = jax.jit(benv.reset)(jax.random.split(jax.random.PRNGKey(0), B))
    a = jax.random.uniform(jax.random.PRNGKey(1), (B, 6), minval=-1, maxval=1)
    step = jax.jit(benv.step)
    s1 = step(s0, a)
    return s0, s1, step, a


def test_shapes_match_observation_size(pick_env, rollout):
    s0, s1, _, _ = rollout
    n = pick_env.observation_size
    # 3+4+6+3+4+48+2+2 + 2 clutter*2 + 1 obstacle*5 + 5 reward terms + 1 last-step flag
    # + the nearest pre-grasp (9) + the arm joints (7), on by default
    assert n == 3 + 4 + 6 + 3 + 4 + 48 + 2 + 2 + 4 + 5 + 5 + 1 + 9 + 7
    shape = jax.eval_shape(pick_env.reset, jax.random.PRNGKey(0)).obs.shape
    assert shape == (n,)
    assert s0.obs.shape == s1.obs.shape == (B, n)
    assert pick_env.action_size == 6
    for s in (s0, s1):
        assert np.all(np.isfinite(s.obs)) and np.all(np.isfinite(s.reward))
        assert np.all(np.isfinite(s.data.qpos)) and np.all(np.isfinite(s.data.qvel))
    assert set(f"reward/{k}" for k in REWARD_TERMS) <= set(s1.metrics)


def test_initial_state_distribution(pick_env, rollout):
    s0, _, _, _ = rollout
    cfg = pick_env.config
    obj = np.asarray(s0.obs[:, 13:16])
    tcp = np.asarray(s0.obs[:, 0:3])
    assert np.all((obj[:, 0] >= cfg.object_x[0]) & (obj[:, 0] <= cfg.object_x[1]))
    assert np.all((obj[:, 1] >= cfg.object_y[0]) & (obj[:, 1] <= cfg.object_y[1]))
    top = obj + np.array([0.0, 0.0, pick_env._top_height])
    dist = np.linalg.norm(tcp - top, axis=-1)
    ik_err = np.asarray(s0.info["ik_error"])
    ok = ik_err < 1e-2
    assert ok.all()  # reachable starts (PickEnv._reachable_start)
    lo, hi = cfg.init_radius, cfg.init_radius + cfg.init_tolerance
    assert np.all((dist[ok] >= lo - 0.01) & (dist[ok] <= hi + 0.01))
    assert np.all(tcp[:, 2] > top[:, 2])  # above the object (half-sphere)
    # Gripper z axis points at the object: recover it from the TCP quaternion.
    from envs_mjx.robots.panda.kinematics import quat_to_mat

    z = np.asarray(jax.vmap(quat_to_mat)(s0.obs[:, 3:7]))[:, :, 2]
    to_obj = (obj - tcp) / np.linalg.norm(obj - tcp, axis=-1, keepdims=True)
    assert np.all(np.sum(z * to_obj, -1)[ok] > 0.98)
    np.testing.assert_allclose(s0.data.qpos[:, 7:9], 0.04, rtol=1e-6)  # fingers open


def test_multi_scale_and_reward_golden():
    # ms(-1, 0.01) = mean(e^-0.01, e^-0.1, e^-1, e^-10) = (0.990050+0.904837+0.367879+0.0000454)/4
    assert float(multi_scale(-1.0, jnp.array(0.01))) == pytest.approx(0.565703, abs=1e-6)
    # Gripper exactly at a pre-grasp pose -> distance 0; 1 cm along x -> 0.01 for every key-point.
    rot = jnp.eye(3)
    grasps_p, grasps_r = jnp.array([[0.5, 0.0, 0.1], [0.0, 0.0, 1.0]]), jnp.stack([rot, rot])
    assert float(_reward_grasp_keypoint(jnp.array([0.5, 0.0, 0.1]), rot, grasps_p, grasps_r)) == pytest.approx(0.0, abs=1e-7)
    assert float(_reward_grasp_keypoint(jnp.array([0.51, 0.0, 0.1]), rot, grasps_p, grasps_r)) == pytest.approx(0.01, abs=1e-6)


def test_reward_weighted_sum_golden(pick_env):
    terms = {"grasp_keypoint": jnp.array(0.01), "object_moved": jnp.array(0.1),
             "finger_offset": jnp.array(0.005), "dir_change": jnp.array(0.02),
             "contact_force": jnp.array(11.0)}
    # 0.565703 * e^-0.3 * e^-0.1 - 5*0.02 - 0.01*(11-1) = 0.379202 - 0.1 - 0.1
    assert float(pick_env._reward(terms)) == pytest.approx(0.379202 - 0.2, abs=1e-5)
    terms["contact_force"] = jnp.array(0.5)  # forces under 1 N are free
    assert float(pick_env._reward(terms)) == pytest.approx(0.379202 - 0.1, abs=1e-5)


def test_success_detector_golden(pick_env):
    """A top-down grasp across the object's narrow side lifts it (success); the same grasp
    15 cm above the object closes on air (no success)."""
    ext = np.asarray(pick_env.asset.extents)
    # Close along the object's shorter horizontal axis: the gripper y axis is that axis.
    y = np.array([1.0, 0.0, 0.0]) if ext[0] < ext[1] else np.array([0.0, 1.0, 0.0])
    z = np.array([0.0, 0.0, -1.0])
    x = np.cross(y, z)
    rot = jnp.asarray(np.stack([x, y, z], axis=1), jnp.float32)
    # The keyed check (as used to filter grasps) puts the object at a random workspace pose
    # and yaw and perturbs the hand (3 mm, 0.05 rad). The centred grasp lifts the object in
    # most trials (the check reaches either half-turn twin of the grasp, so a yaw that puts one
    # twin's wrist past its joint limit no longer fails it); the grasp 15 cm up never does.
    check = jax.jit(jax.vmap(lambda p, r, k: pick_env.scripted_grasp_success(p, r, None, k)))
    pos = jnp.array([[0.0, 0.0, 0.0]] * 4 + [[0.0, 0.0, 0.15]] * 2, jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(7), 6)
    twin = rot * jnp.array([-1.0, -1.0, 1.0])  # half turn about the approach axis
    ok = np.asarray(check(jnp.concatenate([pos, pos]), jnp.stack([rot] * 6 + [twin] * 6),
                          jnp.concatenate([keys, keys])))
    assert ok[:4].sum() >= 3 and not ok[4:6].any(), ok.tolist()
    # Either twin names the same grasp: same answer trial by trial.
    np.testing.assert_array_equal(ok[6:], ok[:6])


def test_grasp_check_reaches_the_half_turn_twin(pick_env):
    """A top-down grasp across the block's narrow side, yawed 260 deg in the world: its own
    rotation puts the wrist past the joint limit (IK error 2.7 cm measured, the only miss on
    a 10-deg grid), its half-turn twin (80 deg) is reachable, and the check counts it."""
    from envs_mjx.skills.pick import _yaw_quat

    th = np.radians(260.0)
    rot = jnp.array([[np.cos(th), np.sin(th), 0.0], [np.sin(th), -np.cos(th), 0.0],
                     [0.0, 0.0, -1.0]], jnp.float32)  # fmt: skip
    obj = jnp.array([0.5, 0.0, pick_env._rest_height + 0.001])

    def ik_error(r):  # compose as `scripted_grasp_success(key=None)` does, one rotation
        far = jnp.stack([jnp.full((2,), 2.0), jnp.array([1.0, 1.2])], -1)
        s = pick_env.compose(jax.random.PRNGKey(0), obj, _yaw_quat(jnp.zeros(())), obj, r,
                             far, jnp.zeros(2), jnp.zeros((1, 2)), jnp.zeros(1), jnp.zeros(1, bool))  # fmt: skip
        return s.info["ik_error"]

    twin = rot * jnp.array([-1.0, -1.0, 1.0])
    errs = np.asarray(jax.jit(jax.vmap(ik_error))(jnp.stack([rot, twin])))
    assert errs[0] > 0.01 and errs[1] < 0.001, errs.tolist()  # the case discriminates
    ok = jax.jit(lambda r: pick_env.scripted_grasp_success(jnp.zeros(3), r))(rot)
    assert bool(ok)


def test_reset_start_poses_are_reached(pick_env):
    """reset's start sampler keeps a pose the arm reaches: over 256 object placements every
    chosen start has IK error < init_ik_tolerance, lies in the shell above the object and aims
    at it; the sampler alone (`init_ik_tries=0`) misses > 5 % (17 % measured on 1024 resets)."""
    import copy
    import dataclasses

    cfg = pick_env.config
    plain = copy.copy(pick_env)  # the same env with the retry off: _reachable_start reads config
    plain.config = dataclasses.replace(cfg, init_ik_tries=0)
    keys = jax.random.split(jax.random.PRNGKey(7), 256)

    def one(k):
        kx, ky, ks = jax.random.split(k, 3)
        obj = jnp.array([jax.random.uniform(kx, (), minval=cfg.object_x[0], maxval=cfg.object_x[1]),
                         jax.random.uniform(ky, (), minval=cfg.object_y[0], maxval=cfg.object_y[1]),
                         pick_env._rest_height + 0.001])  # fmt: skip
        top = obj + jnp.array([0.0, 0.0, pick_env._top_height])
        sk = jax.random.split(ks, 4)
        pos, rot = pick_env._reachable_start(sk, obj, top)
        err = pick_env.kin.ik(pick_env.q_home, pos, rot)[1]
        err0 = pick_env.kin.ik(pick_env.q_home, *plain._reachable_start(sk, obj, top))[1]
        return obj, top, pos, rot, err, err0

    obj, top, pos, rot, err, err0 = map(np.asarray, jax.jit(jax.vmap(one))(keys))
    assert np.all(err < cfg.init_ik_tolerance), np.sort(err)[-5:]
    assert np.mean(err0 > cfg.init_ik_tolerance) > 0.05  # the retry is what reaches them
    r = np.linalg.norm(pos - top, axis=-1)
    assert np.all((r >= cfg.init_radius - 1e-5) & (r <= cfg.init_radius + cfg.init_tolerance + 1e-5))
    assert np.all(pos[:, 2] > top[:, 2])
    to_obj = (obj - pos) / np.linalg.norm(obj - pos, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.sum(rot[:, :, 2] * to_obj, -1), 1.0, atol=1e-5)


def test_pick_scene_builds_with_either_franka_source():
    """The PyPI fallback Franka drops into the same scene with the same observation layout
    and a home posture whose TCP matches the menagerie home pose."""
    from conftest import SOURCES

    for source in SOURCES:
        env = envs_mjx.make("pick", robot_source=source, grasp_check=False, grasp_candidates=32)
        assert env.scene.source.name == source
        assert env.observation_size == 98 + 9 + 7 and env.action_size == 6  # + grasp target, arm joints
        p, r = env.kin.fk(env.q_home)
        np.testing.assert_allclose(p, [0.5545, 0.0, 0.5245], atol=2e-3)
        np.testing.assert_allclose(r[:, 2], [0.0, 0.0, -1.0], atol=2e-3)


def test_domain_randomization_fields_per_world():
    import dataclasses

    from mujoco import mjx

    env = envs_mjx.make("pick", grasp_check=False, grasp_candidates=32, num_clutter=0,
                        num_obstacles=0, domain_randomization=True)
    fn = env.randomization_fn()
    model, axes = fn(env.mjx_model, jax.random.split(jax.random.PRNGKey(0), 5))
    m = env.mj_model
    obj = m.body("object").id
    mass = np.asarray(model.body_mass[:, obj])
    assert mass.shape == (5,) and len(np.unique(mass)) == 5
    assert np.all((mass >= 0.8 * m.body_mass[obj] - 1e-6) & (mass <= 1.2 * m.body_mass[obj] + 1e-6))
    pad = m.geom("left_finger_pad1").id
    f = np.asarray(model.geom_friction[:, pad, 0])
    from envs_mjx.robots.panda.model import PAD_FRICTION

    assert np.all((f >= 0.8 * PAD_FRICTION) & (f <= 1.2 * PAD_FRICTION)) and len(np.unique(f)) == 5
    assert axes.body_mass == 0 and axes.geom_friction == 0 and axes.geom_size is None
    # The batched model runs under vmap with these in_axes (one jitted program: op-by-op
    # eager vmap of mjx.forward cost ~100 s on a 2-core CPU).
    d = mjx.make_data(env.mjx_model)
    out = jax.jit(jax.vmap(lambda mm: mjx.forward(mm, d), in_axes=(axes,)))(model)
    assert out.qpos.shape == (5, m.nq) and np.all(np.isfinite(np.asarray(out.qacc)))
    assert not dataclasses.is_dataclass(fn)


def test_diverged_world_ends_and_is_reset(rollout):
    """A world whose state went non-finite terminates with zero reward, is flagged in
    `metrics['diverged']`, and comes back from the auto-reset finite; the others go on."""
    s0, _, step, a = rollout
    bad = s0.replace(data=s0.data.replace(qvel=s0.data.qvel.at[0, 0].set(jnp.nan)))
    s = step(bad, a)
    assert float(s.done[0]) == 1.0 and float(s.metrics["diverged"][0]) == 1.0
    assert float(s.reward[0]) == 0.0
    np.testing.assert_array_equal(s.done[1:], 0.0)
    np.testing.assert_array_equal(s.metrics["diverged"][1:], 0.0)
    assert np.all(np.isfinite(s.data.qpos)) and np.all(np.isfinite(s.data.qvel))
    assert np.all(np.isfinite(s.obs))


def test_grasp_check_results_are_cached_on_disk(pick_env, tmp_path, monkeypatch):
    monkeypatch.setenv("GENJAX_CACHE", str(tmp_path))
    pos = np.asarray(pick_env.grasps.pos[:2], np.float32)
    rot = np.asarray(pick_env.grasps.rot[:2], np.float32)
    first = pick_env._cached_grasp_check(pos, rot)
    assert first.shape == (2,) and first.dtype == bool
    assert len(list((tmp_path / "grasp_checks").glob("*.npy"))) == 1

    def no_compile(*_a, **_k):
        raise AssertionError("cache miss: the grasp check was recompiled")

    monkeypatch.setattr(jax, "jit", no_compile)
    np.testing.assert_array_equal(pick_env._cached_grasp_check(pos, rot), first)


def test_warp_backend_matches_mjx_jax(pick_env, rollout):
    """`impl="warp"` (MuJoCo Warp; here on warp's CPU device) runs the same training stack
    under jit+vmap (its contact buffers are shared across worlds, with no world axis) and
    steps the same worlds as MJX `impl="jax"`: same keys, same actions, three steps."""
    cfg = pick_env.config
    env = envs_mjx.make("pick", grasp_check=False, num_clutter=cfg.num_clutter,
                        num_obstacles=cfg.num_obstacles, obstacle_prob=cfg.obstacle_prob,
                        grasp_candidates=cfg.grasp_candidates, impl="warp",
                        naconmax=48 * B)  # fmt: skip
    benv = envs_mjx.wrap_for_training(env)
    s0, s1, step, a = rollout
    w0 = jax.jit(benv.reset)(jax.random.split(jax.random.PRNGKey(0), B))
    shared = [x.shape for x in jax.tree.leaves(w0.data) if x.ndim and x.shape[0] != B]
    assert shared  # e.g. the contact buffer over all worlds, the contact count
    wstep = jax.jit(benv.step)
    w, j = w0, s0
    np.testing.assert_allclose(w0.obs, s0.obs, atol=1e-5)
    for _ in range(3):
        w, j = wstep(w, a), step(j, a)
    assert np.all(np.isfinite(w.obs)) and np.all(np.isfinite(w.reward))
    assert float(jnp.abs(w.data.qpos - s0.data.qpos).max()) > 1e-3  # the worlds did move
    np.testing.assert_allclose(w.data.qpos, j.data.qpos, atol=1e-4)
    np.testing.assert_allclose(w.obs, j.obs, atol=1e-4)
    np.testing.assert_allclose(w.reward, j.reward, atol=1e-4)


@pytest.mark.slow  # ~4 min on a cold 2-core CI machine (warp's LLVM kernel compile)
def test_warp_grasp_check_agrees_with_mjx_jax(pick_env, tmp_path, monkeypatch):
    """The grasp check under `impl="warp"`: its nested vmap (candidates x trials) merges the
    twin rotations' `mjx.Data` inside `vmap` (Warp's world-shared buffers stay unbatched)
    and sizes Warp's one contact buffer to the whole chunk of worlds, not to the training
    batch (`naconmax` 8 here: far too small for 4 x 6 worlds). It keeps the grasps the
    jax check keeps."""
    monkeypatch.setenv("GENJAX_CACHE", str(tmp_path))
    cfg = pick_env.config
    env = envs_mjx.make("pick", grasp_check=False, num_clutter=cfg.num_clutter,
                        num_obstacles=cfg.num_obstacles, obstacle_prob=cfg.obstacle_prob,
                        grasp_candidates=cfg.grasp_candidates, impl="warp",
                        naconmax=8)  # fmt: skip
    # 8 candidates: a borderline grasp can flip with the vmap width (XLA's CPU numerics), so
    # the case asks for kept and rejected ones on jax and agreement on 6 of 8, not all.
    pos = np.asarray(pick_env.grasps.pos[:8], np.float32)
    rot = np.asarray(pick_env.grasps.rot[:8], np.float32)
    ok_jax = pick_env._cached_grasp_check(pos, rot)
    ok_warp = env._cached_grasp_check(pos, rot)
    assert 3 <= ok_jax.sum() <= 6, ok_jax  # the case discriminates: some lift, some do not
    assert (ok_warp == ok_jax).sum() >= 6, (ok_warp, ok_jax)
    assert env._make_data.kwargs["naconmax"] == 8  # the training buffer is restored


def test_grasp_target_obs_golden():
    # The pre-grasp in the TCP frame: at the TCP itself it is (0, 0, 0 | closing y | approach z);
    # a target 2 cm along the TCP's own x axis, turned a quarter about z, reads (0.02, 0, 0 |
    # -x | z) whatever the TCP's world orientation.
    from envs_mjx.robots.panda.kinematics import axis_angle_to_mat
    from envs_mjx.skills.pick import _nearest_pick_grasp, grasp_target_obs

    p = jnp.array([0.4, -0.1, 0.3])
    r = axis_angle_to_mat(jnp.array([0.3, -1.1, 2.0]))
    np.testing.assert_allclose(grasp_target_obs(p, r, p, r), [0, 0, 0, 0, 1, 0, 0, 0, 1], atol=1e-6)
    quarter = axis_angle_to_mat(jnp.array([0.0, 0.0, np.pi / 2]))
    got = grasp_target_obs(p, r, p + 0.02 * r[:, 0], r @ quarter)
    np.testing.assert_allclose(got, [0.02, 0, 0, -1, 0, 0, 0, 0, 1], atol=1e-6)
    # the nearest by the reward's key-points, and its distance is the reward term
    gp = jnp.stack([p + jnp.array([0.0, 0.0, 0.1]), p + 0.01 * r[:, 0], p - 0.05])
    gr = jnp.stack([r, r, r])
    d, tp, trot = _nearest_pick_grasp(p, r, gp, gr)
    np.testing.assert_allclose(tp, gp[1], atol=1e-7)
    np.testing.assert_allclose(d, 0.01, atol=1e-6)
    np.testing.assert_allclose(_reward_grasp_keypoint(p, r, gp, gr), d)


def test_place_refuses_the_pick_observation_inputs():
    from envs_mjx.core.config import ConfigError

    for name in ("obs_grasp_target", "obs_arm_joints"):
        with pytest.raises(ConfigError, match=f"^{name}: "):
            envs_mjx.make("place", **{name: True})


@pytest.mark.slow
def test_pick_optional_observations():
    # obs_grasp_target appends the reward's nearest pre-grasp in the TCP frame (9) and
    # obs_arm_joints the arm joints scaled over their limits (7): the target's key-point
    # distance from the TCP is the grasp_keypoint term the same observation reports.
    from envs_mjx.skills.pick import _GRIPPER_KEYPOINTS

    env = envs_mjx.make("pick", grasp_check=False, num_clutter=2, num_obstacles=1,
                        obstacle_prob=1.0, grasp_candidates=128, obs_grasp_target=True,
                        obs_arm_joints=True)
    assert env.observation_size == 3 + 4 + 6 + 3 + 4 + 48 + 2 + 2 + 4 + 5 + 5 + 1 + 9 + 7
    benv = envs_mjx.wrap_for_training(env)
    s = jax.jit(benv.step)(jax.jit(benv.reset)(jax.random.split(jax.random.PRNGKey(0), B)),
                           jnp.zeros((B, 6)))
    obs = np.asarray(s.obs)
    t, y, z, q = obs[:, -16:-13], obs[:, -13:-10], obs[:, -10:-7], obs[:, -7:]
    r = np.stack([np.cross(y, z), y, z], axis=-1)
    kp = np.asarray(_GRIPPER_KEYPOINTS)
    d = np.linalg.norm(t[:, None] + kp @ r.transpose(0, 2, 1) - kp[None], axis=-1).mean(-1)
    np.testing.assert_allclose(d, np.asarray(s.metrics["reward/grasp_keypoint"]), atol=2e-5)
    lo, hi = np.asarray(env.kin.lower), np.asarray(env.kin.upper)
    qa = np.asarray(s.data.qpos[:, env.kin.qpos_adr])
    np.testing.assert_allclose(q, 2 * (qa - lo) / (hi - lo) - 1, atol=1e-5)
    # The step hands `_obs` the nearest pre-grasp its reward found; searching again from the
    # same state gives the same observation.
    terms = {k: s.metrics[f"reward/{k}"] for k in REWARD_TERMS}
    again = jax.vmap(lambda d, i, tm: env._obs(d, i, tm, jnp.zeros(())))(s.data, s.info, terms)
    np.testing.assert_allclose(np.asarray(again), obs, atol=1e-6)


@pytest.mark.slow
def test_pick_grasp_check_builds_with_the_grasp_target_observed(tmp_path, monkeypatch):
    # The scripted grasp check runs at construction, before the kept pre-grasps exist, and
    # builds states (observation included) through `compose`: with `obs_grasp_target` on (the
    # default) that raised AttributeError on the first GPU run of 2026-12-24.
    monkeypatch.setenv("GENJAX_CACHE", str(tmp_path))  # no cached verdicts: the check runs
    env = envs_mjx.make("pick", grasp_candidates=4, grasp_check_trials=1, num_clutter=0,
                        num_obstacles=0)
    assert env.config.obs_grasp_target and env.observation_size == 3 + 4 + 6 + 3 + 4 + 48 + 2 + 2 + 5 + 1 + 9 + 7
    assert len(env.grasp_keep) <= 4
