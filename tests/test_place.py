"""The place skill: rest poses (stable faces x 8 yaws, kept if at rest), grasped start states
from pick's scripted grasp, jit+vmap shapes/finiteness, reward-term golden values, success
detector golden cases; the scripted release end to end in the slow suite."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from envs_mjx.assets import multi, objects, rest_poses
from envs_mjx.skills.place import REWARD_TERMS, _reward_grasp_offset, _reward_rest_keypoint

B = 4


# a small place env: unchecked grasps, one clutter capsule, one wall, 8 start states
SMALL = dict(grasp_check=False, num_clutter=1, num_obstacles=1, obstacle_prob=1.0,
             grasp_candidates=64, num_start_states=8)  # fmt: skip


@pytest.fixture(scope="module")
def place_env():
    return envs_mjx.make("place", **SMALL)


@pytest.fixture(scope="module")
def rollout(place_env):
    s0 = jax.jit(jax.vmap(place_env.reset))(jax.random.split(jax.random.PRNGKey(0), B))
    a = jax.random.uniform(jax.random.PRNGKey(1), (B, 6), minval=-1, maxval=1)
    s1 = jax.jit(jax.vmap(place_env.policy_step))(s0, a)
    return s0, s1


def _world(s, w=0):
    return jax.tree.map(lambda x: x[w], s)


def test_box_rest_poses_stay_at_rest_and_unstable_ones_are_dropped():
    box = objects.make_object("box", 6, cfg=objects.ObjectConfig(size_range=(0.07, 0.07)))
    hulls = multi.slot_hulls(box, 1)
    cand = rest_poses.candidate_rest_poses(hulls, max_stable=6, num_yaw=8)
    assert len(cand) == 6 * 8
    # A box rests on each of its 6 faces at half the extent along that face's normal.
    half = np.sort(np.asarray(box.extents) / 2)
    np.testing.assert_allclose(np.sort(cand.height[::8]), np.repeat(half, 2), atol=1e-6)
    assert rest_poses.check_rest_poses(box, hulls, cand).all()
    # Balanced on an edge (45 deg about x from the identity rest): it topples -> rejected.
    c, s = np.cos(np.pi / 8), np.sin(np.pi / 8)
    q = np.array([c, s, 0.0, 0.0])
    from envs_mjx.assets._geometry import quat_to_mat

    pts = np.concatenate(hulls) @ quat_to_mat(q).T
    edge = rest_poses.RestPoses(
        q[None], np.array([-pts[:, 2].min()]), np.zeros(1, int), np.zeros(1)
    )
    assert not rest_poses.check_rest_poses(box, hulls, edge).any()


def test_rest_faces_keep_a_faceted_cylinder_standing_pose():
    # A 7 x 4 cm cylinder (16 side facets): its 16 lying rests all have the lowest COM, so
    # the 6 lowest would be neighbouring side facets; the diverse pick spreads the lying
    # ones over the roll circle and keeps both end faces, and a box keeps all 6 faces.
    cyl = objects.make_object("cylinder", 6, cfg=objects.ObjectConfig(size_range=(0.07, 0.07)))
    normals, heights = rest_poses.stable_faces(np.concatenate(multi.slot_hulls(cyl, 1)))
    assert len(normals) > 6 and np.allclose(heights[:6], heights[0])
    axis = np.argmax(np.asarray(cyl.extents))  # the long axis
    idx = rest_poses.diverse_faces(normals, 6)
    ends = np.abs(normals[idx][:, axis]) > 0.99
    assert idx[0] == 0 and ends.sum() == 2 and len(set(idx.tolist())) == 6
    side = normals[idx][~ends]
    cos = side @ side.T
    assert np.max(cos - 2 * np.eye(len(side))) < np.cos(np.radians(80))  # >= 80 deg apart
    box = objects.make_object("box", 6, cfg=objects.ObjectConfig(size_range=(0.07, 0.07)))
    bn, _ = rest_poses.stable_faces(np.concatenate(multi.slot_hulls(box, 1)))
    np.testing.assert_array_equal(np.sort(rest_poses.diverse_faces(bn, 6)), np.arange(6))
    assert len(rest_poses.diverse_faces(bn, 10)) == 6


def test_stable_faces_cover_a_capsule_roll():
    # A faceted capsule lying down rests on any of its 12 side facets (30 deg apart): the
    # reward's diverse set keeps 6, the success test's set all 12, each checked at rest, plus
    # points on the arcs between equally low neighbours (the round side rests at any roll),
    # no two more than 0.2 rad apart; the rounded ends are no rest.
    cap = objects.make_object("capsule", 6, cfg=objects.ObjectConfig(size_range=(0.07, 0.07)))
    hulls = multi.slot_hulls(cap, 1, 64)
    axis = np.argmax(np.asarray(cap.extents))

    def roll(down):
        assert np.all(np.abs(down[:, axis]) < 1e-3)  # all lying: normals across the axis
        return np.sort(np.degrees(np.arctan2(*np.delete(down, axis, 1).T[::-1])))

    facets, h = rest_poses.object_stable_faces(cap, hulls, roll_max_angle=0.0, seconds=0.5)
    assert len(facets) == 12 and np.allclose(h, h[0], atol=1e-4)
    np.testing.assert_allclose(np.diff(roll(facets)), 30.0, atol=0.5)
    assert len(rest_poses.candidate_rest_poses(hulls, max_stable=6, num_yaw=1)) == 6
    down, h2 = rest_poses.object_stable_faces(cap, hulls, roll_step=0.2, seconds=0.5)
    r = roll(down)
    gaps = np.diff(np.concatenate([r, r[:1] + 360.0]))
    assert len(down) > 12 and gaps.max() <= np.degrees(0.2) + 1e-3
    assert np.all(h2 >= h[0] - 1e-6) and np.all(h2 - h[0] < 1e-3)  # edges sit < 1 mm higher
    # place builds both sets in one pass sharing the faces and their drops: the same sets.
    poses, (down3, h3) = rest_poses.object_rest_poses_and_faces(
        cap, hulls, 6, 8, roll_step=0.2, seconds=0.5
    )
    alone = rest_poses.object_rest_poses(cap, hulls, 6, 8, seconds=0.5)
    for name in ("quat", "height", "stable_id", "yaw"):
        np.testing.assert_array_equal(getattr(poses, name), getattr(alone, name))
    np.testing.assert_array_equal(down3, down)
    np.testing.assert_array_equal(h3, h2)


def test_success_accepts_every_stable_face_whatever_the_reward_set(place_env, rollout):
    """The success test takes the object's stable faces, not the reward's rest-pose set:
    with the reward set cut to one face, the box set down on each of its 6 faces at the
    target is still placed (the earlier test matched the reward set, so 5 of 6 failed)."""
    import copy

    from envs_mjx.assets._geometry import mat_to_quat, rotation_between

    s0, _ = rollout
    data, info = _world(s0.data), _world(s0.info)
    env = copy.copy(place_env)
    one = np.asarray(place_env.rest_poses[0].stable_id) == place_env.rest_poses[0].stable_id[0]
    env._rest_quat, env._rest_z, env._rest_down = (
        place_env._rest_quat[one],
        place_env._rest_z[one],
        place_env._rest_down[one],
    )
    down, heights = place_env.stable_faces[0]
    assert len(down) == 6
    a = place_env._obj_qadr
    tp = info["target_pos"]
    for n, h in zip(down, heights, strict=True):
        q = mat_to_quat(rotation_between(n, np.array([0.0, 0.0, -1.0])))
        d = data.replace(
            qpos=data.qpos.at[a : a + 3]
            .set(jnp.array([tp[0], tp[1], h]))
            .at[a + 3 : a + 7]
            .set(jnp.asarray(q, jnp.float32)),
            qvel=jnp.zeros_like(data.qvel),
        )
        assert bool(env.placed(d, info)[0])
        lifted = d.replace(qpos=d.qpos.at[a + 2].add(0.03))
        assert not bool(env.placed(lifted, info)[0])


def test_place_shapes_and_finiteness(place_env, rollout):
    s0, s1 = rollout
    n = place_env.observation_size
    # 3+4+6+3+4+48 + target 3 + fingers 2 + 1 clutter*2 + 1 obstacle*5 + 3 terms + 1 flag
    assert n == 3 + 4 + 6 + 3 + 4 + 48 + 3 + 2 + 2 + 5 + 3 + 1
    assert s0.obs.shape == s1.obs.shape == (B, n) and place_env.action_size == 6
    for s in (s0, s1):
        assert np.all(np.isfinite(s.obs)) and np.all(np.isfinite(s.reward))
        assert np.all(np.isfinite(s.data.qpos)) and np.all(np.isfinite(s.data.qvel))
    assert set(f"reward/{k}" for k in REWARD_TERMS) <= set(s1.metrics)
    assert envs_mjx.default_config("place").success_bonus == 15.0


def test_start_states_hold_the_object_in_the_start_cuboid(place_env, rollout):
    s0, _ = rollout
    cfg = place_env.config
    st = {k: np.asarray(v) for k, v in place_env.start_states.items()}
    assert st["qpos"].shape == (cfg.num_start_states, place_env.mj_model.nq)
    obj = np.asarray(s0.obs[:, 13:16])
    target = np.asarray(s0.info["target_pos"])
    # Object held above the table (start_lift over the pick pose) and fingers not shut.
    assert np.all(obj[:, 2] - target[:, 2] > cfg.start_lift - 0.02)
    assert np.all(np.abs(obj[:, :2] - target[:, :2]) < cfg.start_cube / 2 + 0.03)
    fingers = np.asarray(s0.data.qpos[:, place_env._finger_qadr]).sum(-1)
    assert np.all(fingers > 0.002) and np.all(fingers < 0.079)
    # The stored in-hand grasp reproduces the TCP pose from the object pose (grasp offset 0).
    np.testing.assert_allclose(np.asarray(s0.metrics["reward/grasp_offset"]), 0.0, atol=1e-4)
    # Held in the air: not a success.
    ok, _ = jax.vmap(place_env.placed)(s0.data, s0.info)
    assert not np.any(np.asarray(ok))


def test_reward_terms_golden(place_env):
    kp = jnp.zeros((4, 3))
    rest = jnp.stack([kp + jnp.array([0.01, 0.0, 0.0]), kp + jnp.array([0.0, 0.03, 0.0])])
    assert float(_reward_rest_keypoint(kp, rest)) == pytest.approx(0.01, abs=1e-7)
    eye = jnp.eye(3)
    p = jnp.array([0.5, 0.0, 0.2])
    assert float(_reward_grasp_offset(p + jnp.array([0.02, 0, 0]), eye, p, eye)) == pytest.approx(
        0.02, abs=1e-7
    )
    # Half-turn about z: fingertips (0, +-0.04, 0) swap -> 0.08 each; centre and palm stay: mean 0.04.
    rz = jnp.diag(jnp.array([-1.0, -1.0, 1.0]))
    assert float(_reward_grasp_offset(p, rz, p, eye)) == pytest.approx(0.04, abs=1e-7)
    terms = {
        "rest_keypoint": jnp.array(0.01),
        "grasp_offset": jnp.array(0.02),
        "dir_change": jnp.array(0.01),
    }
    # e^-0.15 * e^-0.06 - 5 * 0.01 = 0.860708 * 0.941765 - 0.05 = 0.810584 - 0.05
    assert float(place_env._place_reward(terms)) == pytest.approx(0.760584, abs=1e-6)


def test_success_detector_golden(place_env, rollout):
    s0, _ = rollout
    data, info = _world(s0.data), _world(s0.info)
    a = place_env._obj_qadr

    def at(pos, quat):
        return data.replace(
            qpos=data.qpos.at[a : a + 3].set(pos).at[a + 3 : a + 7].set(quat),
            qvel=jnp.zeros_like(data.qvel),
        )

    tp, tq = info["target_pos"], info["target_quat"]
    ok = lambda d: bool(place_env.placed(d, info)[0])  # noqa: E731
    assert ok(at(tp, tq))  # back on its picking pose
    assert ok(at(tp + jnp.array([0.03, 0.0, 0.0]), tq))  # 3 cm off: inside 4 cm
    yaw = jnp.array([np.cos(0.3), 0.0, 0.0, np.sin(0.3)])  # any yaw of a rest pose
    from envs_mjx.robots.panda.kinematics import mat_to_quat, quat_to_mat

    assert ok(at(tp, mat_to_quat(quat_to_mat(yaw) @ quat_to_mat(tq))))
    assert not ok(at(tp + jnp.array([0.05, 0.0, 0.0]), tq))  # 5 cm off target
    assert not ok(at(tp + jnp.array([0.0, 0.0, 0.05]), tq))  # held 5 cm in the air
    tilt = jnp.array([np.cos(np.pi / 8), np.sin(np.pi / 8), 0.0, 0.0])  # balanced on an edge
    assert not ok(at(tp, mat_to_quat(quat_to_mat(tq) @ quat_to_mat(tilt))))


@pytest.mark.slow
def test_scripted_place_and_release(place_env):
    """A privileged scripted policy lowers the object over the target and the release
    counts it a success; the same policy aimed 8 cm beside the target does not."""
    keys = jax.random.split(jax.random.PRNGKey(3), B)

    def run(offset):
        def act(s):
            obj = s.data.qpos[place_env._obj_qadr : place_env._obj_qadr + 3]
            goal = s.info["target_pos"] + jnp.array([offset, 0.0, 0.004])
            return jnp.concatenate([jnp.clip((goal - obj) / 0.05, -0.5, 0.5), jnp.zeros(3)])

        def body(s, _):
            return place_env.policy_step(s, act(s)), None

        def episode(k):
            s = place_env.reset(k)
            s, _ = jax.lax.scan(body, s, (), 60)
            return place_env.terminal_phase(s)

        return jax.jit(jax.vmap(episode))(keys)

    good, bad = run(0.0), run(0.08)
    assert float(jnp.mean(good.metrics["success"])) >= 0.75
    assert float(jnp.max(bad.metrics["success"])) == 0.0
    assert float(jnp.min(good.reward - 15.0 * good.metrics["success"])) > -5.0


def test_start_quotas_split_evenly_over_objects_with_grasps():
    """num_start_states is split over the objects that have a pre-grasp: 18 over objects
    {0, 2, 3, 4} (1 has none) -> 5, 5, 4, 4; fewer states than usable objects is an error."""
    from types import SimpleNamespace

    from envs_mjx.core.config import ConfigError
    from envs_mjx.skills.place import PlaceConfig, PlaceEnv

    def quotas(n, has):
        ns = SimpleNamespace(
            config=PlaceConfig(num_start_states=n), objects=[0] * len(has), has_grasps=np.array(has)
        )
        return PlaceEnv._start_quotas(ns).tolist()

    has = [True, False, True, True, True]
    assert quotas(16, has) == [4, 0, 4, 4, 4]
    assert quotas(18, has) == [5, 0, 5, 4, 4]
    with pytest.raises(ConfigError, match="num_start_states"):
        quotas(3, has)


@pytest.mark.slow
def test_place_multi_object():
    env = envs_mjx.make(
        "place",
        num_objects=4,
        object_size_range=(0.05, 0.075),  # all 4 fit the 8 cm gripper (0.06-0.12: 2 do not)
        grasp_check=False,
        grasp_candidates=32,
        num_clutter=0,
        num_obstacles=0,
        num_start_states=16,
    )
    # Every object gets its even share of held start states (per-object quotas + retries).
    assert env.has_grasps.all()
    oid = np.asarray(env.start_states["oid"])
    assert np.bincount(oid, minlength=4).tolist() == [4, 4, 4, 4]
    # Each stored state holds its object in the air: start_lift (- 2 cm slack) over its
    # picking pose.
    qpos = np.asarray(env.start_states["qpos"])
    obj_z = qpos[:, env._obj_qadr + 2]
    target = np.asarray(env.start_states["target_pos"])
    assert np.all(obj_z - target[:, 2] > env.config.start_lift - 0.02)
    s0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 8))
    assert np.all(np.isfinite(s0.obs)) and np.all(np.asarray(s0.data.userdata[:, 0]) >= 0)
    assert len(np.unique(np.asarray(s0.data.userdata[:, 0]))) >= 3


def test_target_below_the_start_for_distillation(place_env):
    """`target_xy_noise` >= 0 (ManipGen's; 0 in distillation): the target lies within that
    radius of the held object's start xy, at the picking pose's height; the start states (and
    their cache key) are the default config's."""
    env = envs_mjx.make("place", **SMALL, target_xy_noise=0.05)
    assert env._start_key() == place_env._start_key()
    keys = jax.random.split(jax.random.PRNGKey(0), 16)
    s = jax.jit(jax.vmap(env.reset))(keys)
    s_pick = jax.jit(jax.vmap(place_env.reset))(keys)  # same keys: same start rows
    held = np.asarray(s.data.qpos[:, env._obj_qadr : env._obj_qadr + 2])
    np.testing.assert_allclose(held, np.asarray(s_pick.data.qpos[:, env._obj_qadr : env._obj_qadr + 2]))
    off = np.linalg.norm(np.asarray(s.info["target_pos"][:, :2]) - held, axis=-1)
    assert np.all(off <= 0.05 + 1e-6) and off.max() > 0.01, off
    far = np.linalg.norm(np.asarray(s_pick.info["target_pos"][:, :2]) - held, axis=-1)
    assert far.mean() > 0.03, far  # the picking pose: up to start_cube / 2 off in x and y
    np.testing.assert_allclose(np.asarray(s.info["target_pos"][:, 2]),
                               np.asarray(s_pick.info["target_pos"][:, 2]))  # fmt: skip
    assert np.all(np.isfinite(np.asarray(s.obs)))
