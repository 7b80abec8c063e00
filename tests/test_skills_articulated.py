"""grasp_handle / open / close: reward-term and success golden values (default), and under
`-m slow` (MJX compiles) jit+vmap shapes/finiteness, the handle grasp filter and grasped
start states in simulation."""

from __future__ import annotations

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from envs_mjx.skills.articulate import ArticulateConfig, ArticulateEnv, dof_ratio, joint_target
from envs_mjx.skills.grasp_handle import (
    _GRIPPER_KEYPOINTS_6DOF,
    GraspHandleConfig,
    GraspHandleEnv,
    _direction_factor,
    _nearest_grasp,
    _reward_grasp_keypoint,
)

B = 2


def test_skills_registered_with_presets():
    from experiments.manipgen import SKILLS

    for name in ("grasp_handle", "open", "close"):
        assert name in envs_mjx.registered() and name in SKILLS
        for preset in ("quick", "full"):
            exp = SKILLS[name].presets()[preset]
            from envs_mjx.core.config import apply_overrides

            apply_overrides(envs_mjx.default_config(name), exp["env"])  # valid overrides
    assert (
        envs_mjx.default_config("open").task == "open"
        and envs_mjx.default_config("close").task == "close"
    )


def test_keypoint_and_direction_golden():
    rot = jnp.eye(3)
    gp, gr = jnp.array([[0.5, 0.0, 0.3], [0.0, 0.0, 1.0]]), jnp.stack([rot, rot])
    # At a pre-grasp: 0. 1 cm along x: every key-point is 1 cm off -> 0.01.
    assert float(_reward_grasp_keypoint(jnp.array([0.5, 0.0, 0.3]), rot, gp, gr)) == pytest.approx(
        0.0, abs=1e-7
    )
    assert float(_reward_grasp_keypoint(jnp.array([0.51, 0.0, 0.3]), rot, gp, gr)) == pytest.approx(
        0.01, abs=1e-6
    )
    # Rotating 90 deg about the closing axis (y) is free (5-dof key-points) ...
    ry = jnp.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    assert float(_reward_grasp_keypoint(jnp.array([0.5, 0.0, 0.3]), ry, gp, gr)) == pytest.approx(
        0.0, abs=1e-6
    )
    # ... about z it is not: y -> -x moves the +-0.5 m points by 0.5*sqrt(2) each -> mean 0.4714.
    rz = jnp.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert float(_reward_grasp_keypoint(jnp.array([0.5, 0.0, 0.3]), rz, gp, gr)) == pytest.approx(
        2 * 0.5 * 2**0.5 / 3, abs=1e-5
    )
    # ... nor a quarter turn about x (the approach axis z -> y): y -> z moves each by 0.5*sqrt(2).
    rx = jnp.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    assert float(_reward_grasp_keypoint(jnp.array([0.5, 0.0, 0.3]), rx, gp, gr)) == pytest.approx(
        2 * 0.5 * 2**0.5 / 3, abs=1e-5
    )
    # A half turn about the approach axis swaps the fingers: the same grasp (its twin) -> 0,
    # where pairing the key-points in order would give 2 * 1.0 / 3.
    rz2 = jnp.diag(jnp.array([-1.0, -1.0, 1.0]))
    assert float(_reward_grasp_keypoint(jnp.array([0.5, 0.0, 0.3]), rz2, gp, gr)) == pytest.approx(
        0.0, abs=1e-6
    )
    # The reach mask [G, 2] (pre-grasp, twin): with grasp 0 out of reach the nearest is grasp
    # 1, 0.01 m further along x from (0.51, 0, 0.3) ... 1 m away -> |(0.51, 0, -0.7)|.
    at = jnp.array([0.51, 0.0, 0.3])
    only1 = jnp.array([[False, False], [True, True]])
    assert float(_reward_grasp_keypoint(at, rot, gp, gr, only1)) == pytest.approx(
        float(jnp.linalg.norm(at - gp[1])), abs=1e-5
    )
    # ... grasp 0's twin alone: the half-turned gripper counts, the upright one does not.
    twin0 = jnp.array([[False, True], [False, False]])
    assert float(_reward_grasp_keypoint(jnp.array([0.5, 0.0, 0.3]), rz2, gp, gr, twin0)) == (
        pytest.approx(0.0, abs=1e-6)
    )
    assert float(_reward_grasp_keypoint(jnp.array([0.5, 0.0, 0.3]), rot, gp, gr, twin0)) == (
        pytest.approx(2 * 1.0 / 3, abs=1e-5)
    )
    # ... none reachable: every grasp counts again.
    none = jnp.zeros((2, 2), bool)
    assert float(_reward_grasp_keypoint(at, rot, gp, gr, none)) == pytest.approx(0.01, abs=1e-6)
    # exp(0.5 * min(-g_x - 0.8, 0)): pointing into the face (-g_x = 1) -> 1; sideways -> e^-0.4.
    assert float(_direction_factor(jnp.array(1.0), 0.5, 0.8)) == pytest.approx(1.0)
    assert float(_direction_factor(jnp.array(0.0), 0.5, 0.8)) == pytest.approx(
        np.exp(-0.4), abs=1e-6
    )


def test_nearest_grasp_golden():
    # The pose the key-point reward measures to (obs_grasp_target): the nearest scored pre-grasp,
    # or its half-turn twin where the half-turned gripper is the nearer.
    rot = jnp.eye(3)
    gp, gr = jnp.array([[0.5, 0.0, 0.3], [0.0, 0.0, 1.0]]), jnp.stack([rot, rot])
    rz2 = jnp.diag(jnp.array([-1.0, -1.0, 1.0]))
    d, p, r = _nearest_grasp(jnp.array([0.51, 0.0, 0.3]), rot, gp, gr)
    assert float(d) == pytest.approx(0.01, abs=1e-6)
    np.testing.assert_allclose(p, [0.5, 0.0, 0.3]) and np.testing.assert_allclose(r, rot)
    # grasp 0's twin alone scored: the upright gripper measures to the twin pose diag(-1,-1,1)
    # at 2/3 m (the +-0.5 key-points swap), the half-turned one sits on it (0).
    twin0 = jnp.array([[False, True], [False, False]])
    d, p, r = _nearest_grasp(jnp.array([0.5, 0.0, 0.3]), rot, gp, gr, twin0)
    assert float(d) == pytest.approx(2 * 1.0 / 3, abs=1e-5)
    np.testing.assert_allclose(r, rz2)
    d, p, r = _nearest_grasp(jnp.array([0.5, 0.0, 0.3]), rz2, gp, gr, twin0)
    assert float(d) == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(r, rz2)
    # keypoint_dof 6: a quarter turn about the closing axis (y) is no longer free (the approach
    # point at 0.5 m moves by 0.5*sqrt(2): mean over 4 points 0.1768), the half-turn twin still is.
    ry = jnp.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    at0 = jnp.array([0.5, 0.0, 0.3])
    assert float(_reward_grasp_keypoint(at0, ry, gp, gr)) == pytest.approx(0.0, abs=1e-6)
    six = _GRIPPER_KEYPOINTS_6DOF
    assert float(_reward_grasp_keypoint(at0, ry, gp, gr, None, six)) == pytest.approx(
        0.5 * 2**0.5 / 4, abs=1e-5
    )
    assert float(_reward_grasp_keypoint(at0, rz2, gp, gr, None, six)) == pytest.approx(0.0, abs=1e-6)
    # grasp 1 alone: its pose, whatever the gripper's.
    only1 = jnp.array([[False, False], [True, True]])
    d, p, r = _nearest_grasp(jnp.array([0.51, 0.0, 0.3]), rot, gp, gr, only1)
    np.testing.assert_allclose(p, [0.0, 0.0, 1.0]) and np.testing.assert_allclose(r, rot)


def test_grasp_handle_reward_weighted_sum_golden():
    env = types.SimpleNamespace(config=GraspHandleConfig())
    terms = {
        "grasp_keypoint": jnp.array(0.01),
        "gripper_direction": jnp.array(0.6),
        "ee_height_change": jnp.array(0.002),
        "joint_change": jnp.array(0.001),
    }
    # ms(-1, 0.01) = 0.565703; exp(0.5 * (0.6 - 0.8)) = 0.904837 -> 0.511871 - 40*0.002 - 100*0.001
    assert float(GraspHandleEnv._reward(env, terms)) == pytest.approx(
        0.511871 - 0.08 - 0.1, abs=1e-5
    )


def test_open_reward_weighted_sum_golden():
    env = types.SimpleNamespace(config=ArticulateConfig(task="open"))
    terms = {
        "grasp_keypoint": jnp.array(0.3),
        "gripper_direction": jnp.array(0.9),
        "dof_ratio": jnp.array(0.4),
        "grasp_offset": jnp.array(0.01),
        "action_yz": jnp.array(0.5),
    }
    # ms(0, .) = 1 (ManipGen's open/close temperature); direction 1; exp(-2.5*0.4) = 0.367879
    # - 30*0.01 - 0.4*0.5 = 0.367879 - 0.3 - 0.2
    assert float(ArticulateEnv._reward(env, terms)) == pytest.approx(0.367879 - 0.5, abs=1e-5)


@pytest.mark.parametrize("kind,hi", [("door", np.pi / 2), ("drawer", 0.3)])
def test_success_detector_golden(kind, hi):
    """Full-range targets: a joint at 0.85 range is 'open' (ratio 0.15 < 0.2), at 0.1 or 0.75
    it is not; 'close' is the mirror image. Doors' partial 30-degree target from 10 degrees
    is 40 degrees: 25 degrees is 15/90 = 0.167 away -> success, 15 degrees is not."""
    for task, yes, no in (
        ("open", (0.85, 0.95, 1.0), (0.1, 0.5, 0.75)),
        ("close", (0.0, 0.1, 0.15), (0.25, 0.8, 1.0)),
    ):
        env = types.SimpleNamespace(config=ArticulateConfig(task=task))
        target = joint_target(task, 0.5 * hi, 0.0, hi, 0.0)
        for frac, want in [(f, 1.0) for f in yes] + [(f, 0.0) for f in no]:
            terms = {"dof_ratio": dof_ratio(jnp.asarray(frac * hi), target, 0.0, hi)}
            assert float(ArticulateEnv.success(env, terms)) == want, (kind, task, frac)
    env = types.SimpleNamespace(config=ArticulateConfig(task="open"))
    t = joint_target("open", jnp.deg2rad(10.0), 0.0, np.pi / 2, jnp.deg2rad(30.0))
    assert float(t) == pytest.approx(np.deg2rad(40.0))
    for deg, want in ((25.0, 1.0), (15.0, 0.0)):
        r = dof_ratio(jnp.deg2rad(deg), t, 0.0, np.pi / 2)
        assert float(ArticulateEnv.success(env, {"dof_ratio": r})) == want
    # A partial close near the limit clips at 0.
    assert float(joint_target("close", jnp.deg2rad(20.0), 0.0, np.pi / 2, jnp.deg2rad(30.0))) == 0.0


@pytest.mark.parametrize("sampling", ["ball", "shell"])
def test_grasp_handle_start_distribution(sampling):
    # ManipGen's sampler ('ball'): uniform in the half-ball of radius r in front of a random
    # handle point, 2 cm out of the face, aimed at it, <= 15 deg rotation noise; 'shell':
    # on the 0.08-0.13 m half-sphere around the grip centre.
    from envs_mjx.skills.grasp_handle import GraspHandleConfig, start_offset

    cfg = GraspHandleConfig(init_sampling=sampling)
    rng = np.random.default_rng(0)
    kps = jnp.asarray(rng.uniform(-0.05, 0.05, (16, 3)) * np.array([0.2, 1.0, 1.0]), jnp.float32)
    centre = jnp.array([0.01, 0.0, 0.0])
    keys = jax.random.split(jax.random.PRNGKey(0), 1000)
    off, aim, noise = jax.vmap(lambda k: start_offset(cfg, centre, kps, k))(keys)
    pos = np.asarray(off + centre)
    if sampling == "shell":
        r = np.linalg.norm(pos - np.asarray(centre), axis=1)
        assert r.min() >= 0.08 - 1e-6 and r.max() <= 0.13 + 1e-6
        assert noise is None and np.allclose(aim, centre)
        return
    # The aim point is one of the handle's points; the TCP sits in the half-ball before it.
    aim = np.asarray(aim)
    assert np.all(np.min(np.linalg.norm(aim[:, None] - np.asarray(kps)[None], axis=-1), 1) < 1e-6)
    rel = pos - aim - np.array([cfg.init_face_offset, 0.0, 0.0])
    r = np.linalg.norm(rel, axis=1)
    assert r.max() <= cfg.init_radius + 1e-6 and np.all(rel[:, 0] >= -1e-7)
    elev = np.arcsin(np.clip(rel[:, 0] / np.maximum(r, 1e-9), -1, 1))
    assert elev.min() >= cfg.init_min_elevation - 1e-4
    # Uniform in volume: P(r < R/2) = 1/8, P(r < 0.8 R) = 0.512 (1000 draws, ~4 sigma).
    assert abs(np.mean(r < cfg.init_radius / 2) - 0.125) < 0.045
    assert abs(np.mean(r < 0.8 * cfg.init_radius) - 0.512) < 0.065
    # Rotation noise: proper rotations of angle <= init_rot_noise, spread over the range.
    noise = np.asarray(noise)
    assert np.allclose(noise @ noise.transpose(0, 2, 1), np.eye(3), atol=1e-5)
    ang = np.arccos(np.clip((np.trace(noise, axis1=1, axis2=2) - 1) / 2, -1, 1))
    assert ang.max() <= cfg.init_rot_noise + 1e-3 and ang.max() > 0.9 * cfg.init_rot_noise


# ----------------------------------------------------------------------------- simulation
# Same sizes as the quick CLI check in the report, so the disk caches are shared.
_SMALL = dict(grasp_candidates=32, num_grasps=16, robot_source="gymnasium_robotics")


def test_grasp_keep_takes_the_named_candidates_without_a_check(capsys):
    """`grasp_keep` (a trained run's kept set): exactly those candidates, no grasp check;
    indices that cannot be candidates fail on one line naming the field."""
    from envs_mjx.core.config import ConfigError

    every = envs_mjx.make("grasp_handle", grasp_check=False, **_SMALL)
    kept = envs_mjx.make("grasp_handle", grasp_keep=(0, 2, 5, 31), **_SMALL)
    assert "4 of 32 pre-grasps" in capsys.readouterr().out
    np.testing.assert_array_equal(kept.grasp_keep, [0, 2, 5, 31])
    np.testing.assert_allclose(kept.grasps.pos, np.asarray(every.grasps.pos)[[0, 2, 5, 31]])
    assert every.grasp_keep is None  # no check ran: nothing to record
    for bad in ((0, 32), (3, 3)):
        with pytest.raises(ConfigError, match=r"^grasp_keep: expected distinct"):
            envs_mjx.make("grasp_handle", grasp_keep=bad, **_SMALL)
    with pytest.raises(ConfigError, match=r"^grasp_keep: one handle only"):  # not ignored
        envs_mjx.make("grasp_handle", grasp_keep=(0,), num_handles=2, **_SMALL)
    from envs_mjx.core.config import apply_overrides

    for skill in ("pick", "place"):  # their multi-object batches likewise
        with pytest.raises(ConfigError, match=r"^grasp_keep: one object only"):
            apply_overrides(envs_mjx.default_config(skill), {"grasp_keep": (0,), "num_objects": 4})


@pytest.fixture(scope="module")
def grasp_env():
    return envs_mjx.make("grasp_handle", **_SMALL)


@pytest.fixture(scope="module", params=["open", "close"])
def art_env(request):
    return envs_mjx.make(request.param, start_candidates=32, num_start_states=16, **_SMALL)


def _check_batch(env, steps=2):
    benv = envs_mjx.wrap_for_training(env, randomization_fn=env.randomization_fn(), num_worlds=B)
    s = jax.jit(benv.reset)(jax.random.split(jax.random.PRNGKey(0), B))
    step = jax.jit(benv.step)
    n = env.observation_size
    assert jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs.shape == (n,)
    for i in range(steps):
        s = step(s, jax.random.uniform(jax.random.PRNGKey(i), (B, 6), minval=-1, maxval=1))
        assert s.obs.shape == (B, n)
        assert np.all(np.isfinite(s.obs)) and np.all(np.isfinite(s.reward))
        assert np.all(np.isfinite(s.data.qpos))
    return s


@pytest.mark.slow
def test_grasp_handle_shapes_and_filter(grasp_env):
    assert grasp_env.observation_size == 73 + 9 + 7 and grasp_env.action_size == 6
    s = _check_batch(grasp_env)
    assert {
        f"reward/{k}"
        for k in ("grasp_keypoint", "gripper_direction", "ee_height_change", "joint_change")
    } <= set(s.metrics)
    # The filter kept only poses whose scripted close + pull holds the handle: re-running
    # the check on them succeeds; the same poses 12 cm out along the approach close on air.
    check = jax.jit(jax.vmap(grasp_env.scripted_grasp_success))
    pos, rot = jnp.asarray(grasp_env.grasps.pos[:4]), jnp.asarray(grasp_env.grasps.rot[:4])
    assert np.all(np.asarray(check(pos, rot)))
    away = pos - 0.12 * rot[:, :, 2]
    assert not np.any(np.asarray(check(away, rot)))
    assert 0 < len(grasp_env.grasps) <= 32


@pytest.mark.slow
def test_grasp_handle_optional_observations():
    # obs_grasp_target appends the reward's nearest scored pre-grasp in the TCP frame (position,
    # closing and approach axes: 9) and obs_arm_joints the arm joints scaled over their limits
    # (7): the target's key-point distance from the TCP is the grasp_keypoint term the same
    # observation reports (here with keypoint_dof 6, the approach axis counting).
    env = envs_mjx.make(
        "grasp_handle", obs_grasp_target=True, obs_arm_joints=True, keypoint_dof=6, **_SMALL
    )
    assert env.observation_size == 73 + 9 + 7
    s = _check_batch(env)
    obs = np.asarray(s.obs)
    t, y, z, q = obs[:, -16:-13], obs[:, -13:-10], obs[:, -10:-7], obs[:, -7:]
    r = np.stack([np.cross(y, z), y, z], axis=-1)  # [B, 3, 3], columns x, y, z
    kp = np.asarray(_GRIPPER_KEYPOINTS_6DOF)
    d = np.linalg.norm(t[:, None] + kp @ r.transpose(0, 2, 1) - kp[None], axis=-1).mean(-1)
    np.testing.assert_allclose(d, np.asarray(s.metrics["reward/grasp_keypoint"]), atol=2e-5)
    assert np.all(np.abs(q) <= 1.0 + 1e-5)
    lo, hi = np.asarray(env.kin.lower), np.asarray(env.kin.upper)
    qa = np.asarray(s.data.qpos[:, env.kin.qpos_adr])
    np.testing.assert_allclose(q, 2 * (qa - lo) / (hi - lo) - 1, atol=1e-5)


@pytest.mark.slow
def test_grasp_handle_reset_aims_at_the_handle(grasp_env):
    # reset composes start_offset: the TCP sits within init_radius (+ the face offset) of a
    # handle key-point and its approach axis points at one within the rotation noise.
    cfg = grasp_env.config
    s = jax.jit(jax.vmap(grasp_env.reset))(jax.random.split(jax.random.PRNGKey(3), 16))
    err = np.asarray(s.info["ik_error"])
    # reset keeps a start pose the arm reaches (up to init_ik_tries draws and their half-turn
    # twins): without the retry 359 of 1024 door starts missed their pose at a joint limit
    # (benchmarks/start_reach.py; this test fails on the old reset, IK error 0.39 in world 0).
    assert np.all(err < cfg.init_ik_tolerance), err
    # The asset follows its per-episode mocap root on this MJX-jax env (follow_mocap): the
    # handle is mounted at the root's height (before the fix every handle stayed at 0.4 m).
    root = np.asarray(s.data.mocap_pos[:, grasp_env.ids.mocap])
    hz = np.asarray(s.data.xpos[:, grasp_env.ids.handle_body, 2])
    np.testing.assert_allclose(hz, root[:, 2], atol=1e-4)
    assert np.ptp(hz) > 0.05
    # The reward scores the pre-grasps the arm reaches from its start (reach_grasps): a
    # masked-in one is an IK solution from the start joints within the tolerance, a masked-out
    # one not even with 3x the iterations (so the mask is no IK-budget artefact), and each
    # world keeps some.
    reach = np.asarray(s.info["grasp_reach"])
    assert reach.shape == (16, len(grasp_env._grasp_pos), 2) and np.all(reach.any(axis=(1, 2)))
    flip = jnp.array([-1.0, -1.0, 1.0])
    for w in range(4):
        d = jax.tree.map(lambda x, w=w: x[w], s.data)
        gp, gr = grasp_env._grasps_world(*grasp_env._handle_pose(d))
        q = d.qpos[grasp_env.kin.qpos_adr]
        for g in range(0, len(gp), 5):
            for c, r in enumerate((gr[g], gr[g] * flip)):
                e = float(grasp_env.kin.ik(q, gp[g], r, iters=60)[1])
                assert (e < cfg.init_ik_tolerance) == bool(reach[w, g, c]) or (
                    reach[w, g, c] and e < 0.02
                ), (w, g, c, e)
    ok = err < 0.005  # starts the IK reached exactly
    for w in np.flatnonzero(ok):
        d = jax.tree.map(lambda x, w=w: x[w], s.data)
        p, r, _, _ = grasp_env._tcp(d)
        hp, hr = grasp_env._handle_pose(d)
        kp = np.asarray(hp + grasp_env._keypoints @ hr.T)
        v = kp - np.asarray(p)
        dist = np.linalg.norm(v, axis=1)
        assert dist.min() <= cfg.init_radius + cfg.init_face_offset + 0.005  # IK error < 5 mm
        ang = np.arccos(np.clip((v / dist[:, None]) @ np.asarray(r)[:, 2], -1, 1)).min()
        assert ang <= cfg.init_rot_noise + 0.03, (w, np.degrees(ang))


@pytest.mark.slow
def test_open_close_start_states_hold_the_handle(art_env):
    cfg = art_env.config
    assert art_env.observation_size == 78
    st = art_env.start_states
    assert 0 < len(st["q"]) <= 16
    lo, hi = art_env.mj_model.jnt_range[art_env.ids.joint]
    ratio = (st["q"] - lo) / (hi - lo)
    r0, r1 = art_env._start_ratio()
    assert np.all((ratio > r0 - 0.05) & (ratio < r1 + 0.05))
    assert np.all(st["fingers"].sum(-1) > cfg.grasp_success_gap)  # closed on the handle
    s = _check_batch(art_env, steps=3)
    # Holding still keeps the grasp: after 3 random steps the fingers are still apart.
    assert np.all(np.asarray(s.data.qpos[:, 7:9]).sum(-1) > cfg.grasp_success_gap)
