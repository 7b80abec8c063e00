"""Many distinct handles in one compiled batch (envs_mjx.assets.articulated.handle_set):
typed slot tables, per-world rows in both backends' layouts, per-world collision shapes (MJX
rays and contacts against each handle's own single-handle MuJoCo model), skill wiring and
CLI; the jitted grasp_handle / open / close batches in the slow suite."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import envs_mjx
from envs_mjx.assets.articulated import (
    ArticulatedConfig,
    HandleLayout,
    HandleSet,
    add_articulated,
    add_articulated_set,
    make_handle_set,
)
from envs_mjx.assets.articulated.handle_set import PARK_POS

_SMALL = dict(grasp_candidates=16, num_grasps=8, robot_source="gymnasium_robotics")


@pytest.fixture(scope="module")
def hset():
    return make_handle_set(12, seed=0, vertical=True)


def test_slots_hold_each_handles_parts_and_park_the_rest(hset):
    # Six families in turn: most boxes 3 (u_pull), capsules 6 (d_pull), spheres 1 (knob).
    assert hset.slot_types == ("box",) * 3 + ("capsule",) * 6 + ("sphere",)
    for i, h in enumerate(hset.assets):
        assert h.family == ("bar", "u_pull", "d_pull", "t_bar", "knob", "edge")[i % 6]
        assert hset.active[i].sum() == len(h.parts)
        for t in ("box", "capsule", "sphere"):
            parts = [p for p in h.parts if p.type == t]
            slots = [k for k, s in enumerate(hset.slot_types) if s == t]
            for p, k in zip(parts, slots, strict=False):
                np.testing.assert_allclose(hset.geom_size[i, k], p.size, atol=1e-9)
                np.testing.assert_allclose(hset.geom_pos[i, k], p.pos, atol=1e-9)
            for k in slots[len(parts) :]:  # parked: 0.1 mm, 1 m behind the face
                assert not hset.active[i, k]
                np.testing.assert_allclose(hset.geom_pos[i, k], PARK_POS)
                assert hset.geom_rbound[i, k] < 1e-3
    # Distinct handles: no two share their slot rows.
    sig = {
        np.round(np.concatenate([hset.geom_size[i], hset.geom_pos[i]]), 6).tobytes()
        for i in range(12)
    }
    assert len(sig) == 12
    # 10 slots x 17 float32 + mass + grip centre (3) + 16 key-points (48) = 222 * 4 = 888 B.
    assert hset.table().bytes_per_handle() == 888
    # A family subset needs fewer slots: knob = capsule + sphere, edge = box.
    sub = make_handle_set(4, seed=0, vertical=False, families=("knob", "edge"))
    assert sub.slot_types == ("box", "capsule", "sphere")


def _door_scene(handle, probe: bool = False):
    spec = mujoco.MjSpec()
    spec.add_material(name="unused")  # mjx.ray indexes mat_rgba, which must not be empty
    add = add_articulated_set if isinstance(handle, HandleSet) else add_articulated
    add(spec, handle, ArticulatedConfig(kind="door"), contype=1, conaffinity=1)
    if probe:
        b = spec.worldbody.add_body(name="probe", mocap=True, pos=[0.3, 0.0, 0.4])
        b.add_geom(name="probe", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.003, 0, 0])
    return spec.compile()


@pytest.mark.parametrize("impl", ["jax", "warp"])
def test_apply_writes_rows_in_the_backends_layout(hset, impl):
    m = _door_scene(hset)
    lay = HandleLayout.from_model(m, hset.slots)
    mx = mjx.put_model(m, impl=impl)
    table = hset.table()
    ids = jnp.array([1, 4, 2])
    out = jax.vmap(lambda h: table.apply(mx, h, lay))(ids)
    g = np.asarray(lay.geoms)
    np.testing.assert_allclose(out.geom_size[:, g], hset.geom_size[ids], rtol=1e-6)
    np.testing.assert_allclose(out.geom_quat[:, g], hset.geom_quat[ids], rtol=1e-6)
    aabb = np.asarray(out.geom_aabb[:, g]).reshape(3, len(g), 6)
    np.testing.assert_allclose(aabb, hset.geom_aabb[ids], rtol=1e-6)
    assert out.geom_aabb.shape[1:] == mx.geom_aabb.shape  # [ngeom, 6] jax, [ngeom, 2, 3] warp
    np.testing.assert_allclose(out.body_mass[:, lay.body], hset.mass[ids], rtol=1e-6)
    np.testing.assert_allclose(out.body_ipos[:, lay.body], hset.grip_centre[ids], rtol=1e-6)
    # Ancestors' subtree masses follow the handle's mass.
    dm = hset.mass[ids] - m.body_mass[lay.body]
    np.testing.assert_allclose(out.body_subtreemass[:, 0], m.body_subtreemass[0] + dm, rtol=1e-5)


def test_each_world_collides_with_its_own_handle(hset):
    """One compiled batch, 8 worlds, 6 handles: MJX rays cast at the door hit each world's
    own handle exactly where CPU MuJoCo's rays hit that handle's single-handle model, and so
    do probe-sphere contacts; both differ between handles."""
    ids = np.array([0, 1, 2, 3, 4, 5, 0, 3])
    m = _door_scene(hset, probe=True)
    lay = HandleLayout.from_model(m, hset.slots)
    mx = mjx.put_model(m)
    table = hset.table()
    d0 = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d0)
    hp, hr = d0.xpos[lay.body].copy(), d0.xmat[lay.body].reshape(3, 3).copy()
    # Rays from 12 cm in front of the face, straight into it (handle -x), on a y-z grid.
    yz = np.stack(np.meshgrid(np.linspace(-0.03, 0.03, 7), np.linspace(-0.1, 0.1, 9)), -1)
    yz = yz.reshape(-1, 2)
    start = hp + np.c_[np.full(len(yz), 0.12), yz] @ hr.T
    vec = -hr[:, 0]

    def cast(hid):
        model = table.apply(mx, hid, lay)
        d = mjx.kinematics(model, mjx.make_data(model))
        return jax.vmap(lambda p: mjx.ray(model, d, p, vec)[0])(jnp.asarray(start, jnp.float32))

    dist = np.asarray(jax.jit(jax.vmap(cast))(jnp.asarray(ids)))
    ref = {}
    for h in np.unique(ids):
        mh = _door_scene(hset.assets[h])
        dh = mujoco.MjData(mh)
        mujoco.mj_kinematics(mh, dh)
        gid = np.zeros(1, np.int32)
        ref[h] = np.array([mujoco.mj_ray(mh, dh, p, vec, None, 1, -1, gid) for p in start])
    for w, h in enumerate(ids):
        np.testing.assert_allclose(dist[w], ref[h], atol=1e-4)
    assert len({np.round(dist[w], 4).tobytes() for w in range(6)}) == 6
    np.testing.assert_allclose(dist[6], dist[0], atol=1e-6)

    # Contacts: a 3 mm probe sphere on 4 key-points of each of the 6 handles (24 points),
    # in every world: its penetration into the world's handle (0 = no contact) equals CPU
    # MuJoCo's on that handle's own model, and the contact pattern differs between handles.
    probe, pg = m.body("probe").mocapid[0], m.geom("probe").id
    pts = (hp + hset.keypoints[:6, :4].reshape(-1, 3) @ hr.T).astype(np.float32)
    g = jnp.asarray(lay.geoms)

    def touch(hid, point):
        model = table.apply(mx, hid, lay)
        d = mjx.make_data(model)
        d = mjx.forward(model, d.replace(mocap_pos=d.mocap_pos.at[probe].set(point)))
        c = d._impl.contact
        mine = ((c.geom1 == pg) & jnp.isin(c.geom2, g)) | ((c.geom2 == pg) & jnp.isin(c.geom1, g))
        return jnp.min(jnp.where(mine, jnp.minimum(c.dist, 0.0), 0.0))

    depth = jax.jit(jax.vmap(lambda h: jax.vmap(lambda p: touch(h, p))(jnp.asarray(pts))))
    depth = np.asarray(depth(jnp.asarray(ids)))
    for w, h in enumerate(ids[:6]):
        mh = _door_scene(hset.assets[h], probe=True)
        hb, pgh, want = mh.body("handle").id, mh.geom("probe").id, []
        for p in pts:
            dh = mujoco.MjData(mh)
            dh.mocap_pos[probe] = p
            mujoco.mj_forward(mh, dh)
            cs = [
                c.dist
                for c in dh.contact[: dh.ncon]
                if pgh in (c.geom1, c.geom2) and hb in mh.geom_bodyid[[c.geom1, c.geom2]]
            ]
            want.append(min(min(cs), 0.0) if cs else 0.0)
        np.testing.assert_allclose(depth[w], want, atol=2e-4)
    assert len({tuple(depth[w] < -2e-4) for w in range(6)}) == 6
    np.testing.assert_allclose(depth[7], depth[3], atol=1e-6)


def test_grasp_handle_multi_handle_wiring_traces():
    """`make("grasp_handle", num_handles=...)`: per-handle tables, same observation layout,
    reset/step trace with the world's handle id in userdata (compiles: the slow tests)."""
    env = envs_mjx.make("grasp_handle", num_handles=6, grasp_check=False, **_SMALL)
    assert len(env.handle_set) == 6 and env.handle_set.slots == 10
    assert env._grasp_pos.shape == (6, 8, 3) and env._keypoints.shape == (6, 16, 3)
    assert len(env.ids.handle_geoms) == 10 and env.mj_model.nuserdata == 1
    s = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    assert s.obs.shape == (73 + 9 + 7,) and s.data.userdata.shape == (1,)
    s1 = jax.eval_shape(env.step, s, jax.ShapeDtypeStruct((6,), jnp.float32))
    assert s1.obs.shape == s.obs.shape


def test_single_handle_path_unchanged():
    cfg = envs_mjx.default_config("grasp_handle")
    assert cfg.num_handles == 0
    env = envs_mjx.make("grasp_handle", grasp_check=False, **_SMALL)
    assert env.handle_set is None and env.mj_model.nuserdata == 0
    assert len(env.ids.handle_geoms) == len(env.handle.parts)
    assert env._keypoints.shape == (16, 3) and env._grasp_pos.shape == (8, 3)
    # no slot rows swapped in: the world's model is the env's own, only its mocap root placed
    # at the data's pose (follow_mocap, MJX-jax)
    d = env._make_data()
    d = d.replace(mocap_pos=d.mocap_pos.at[env.ids.mocap].set(jnp.array([0.6, 0.1, 0.3])))
    m = env._world_model(d)
    assert m.geom_size is env.mjx_model.geom_size and m.geom_rbound is env.mjx_model.geom_rbound
    root = env.mj_model.body_mocapid.tolist().index(env.ids.mocap)
    np.testing.assert_allclose(m.body_pos[root], [0.6, 0.1, 0.3])


def test_open_multi_handle_start_tables():
    """Start states carry their handle; reset draws a handle with starts, then one of its
    own (synthetic starts: no scripted grasps here)."""
    from envs_mjx.core.config import apply_overrides
    from envs_mjx.skills.articulate import ArticulateConfig, ArticulateEnv

    cfg = apply_overrides(
        ArticulateConfig(task="open"), dict(num_handles=4, grasp_check=False, **_SMALL)
    )
    hid = np.array([0, 0, 2, 2, 2, 3], np.float32)  # handle 1 has none
    n = len(hid)
    starts = {
        "root_pos": np.tile([0.7, 0.0, 0.4], (n, 1)),
        "root_quat": np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
        "q": np.arange(n) * 0.01,
        "rel_pos": np.tile([0.15, 0.0, 0.0], (n, 1)),
        "rel_rot": np.tile(np.eye(3), (n, 1, 1)),
        "fingers": np.full((n, 2), 0.01),
        "q_arm": np.zeros((n, 7)),
        "handle_id": hid,
    }
    env = ArticulateEnv(cfg, start_states={k: np.asarray(v, np.float32) for k, v in starts.items()})
    np.testing.assert_array_equal(env.has_starts, [True, False, True, True])
    np.testing.assert_array_equal(env._start_count, [2, 1, 3, 1])
    # Handle 2's rows are its own starts (q = 0.02, 0.03, 0.04).
    np.testing.assert_allclose(env._starts["q"][2], [0.02, 0.03, 0.04])
    np.testing.assert_allclose(env._starts["q"][0, :2], [0.0, 0.01])
    assert env.handle_probs(env.has_starts)[1] == 0.0
    s = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    assert s.obs.shape == (78,) and s.data.userdata.shape == (1,)


def test_cli_reaches_num_handles():
    from envs_mjx.core.config import ConfigError, apply_overrides

    cfg = apply_overrides(
        envs_mjx.default_config("grasp_handle"),
        {"num_handles": "100", "handle_families": "bar,knob", "handle_set_seed": "3"},
    )
    assert cfg.num_handles == 100 and cfg.handle_families == ("bar", "knob")
    with pytest.raises(ConfigError, match="handle_families"):
        apply_overrides(envs_mjx.default_config("open"), {"handle_families": "bar,lever"})


# ----------------------------------------------------------------------------- simulation
def _batch(env, worlds, steps=2):
    benv = envs_mjx.wrap_for_training(
        env, randomization_fn=env.randomization_fn(), num_worlds=worlds
    )
    s = jax.jit(benv.reset)(jax.random.split(jax.random.PRNGKey(0), worlds))
    s0 = s
    step = jax.jit(benv.step)
    for i in range(steps):
        s = step(s, jax.random.uniform(jax.random.PRNGKey(i), (worlds, 6), minval=-1, maxval=1))
        assert s.obs.shape == (worlds, env.observation_size)
        assert np.all(np.isfinite(s.obs)) and np.all(np.isfinite(s.reward))
        assert np.all(np.isfinite(s.data.qpos))
    return s0, s


def _keypoints_follow_own_handle(env, s, kp_at):
    from envs_mjx.robots.panda.kinematics import quat_to_mat

    hid = np.asarray(s.data.userdata[:, 0]).astype(int)
    hp, hq = np.asarray(s.obs[:, 13:16]), np.asarray(s.obs[:, 16:20])
    kp = np.asarray(s.obs[:, kp_at : kp_at + 48]).reshape(-1, 16, 3)
    for w in range(len(hid)):
        r = np.asarray(quat_to_mat(jnp.asarray(hq[w])))
        np.testing.assert_allclose(kp[w], hp[w] + env.handle_set.keypoints[hid[w]] @ r.T, atol=1e-5)
        wrong = (hid[w] + 1) % len(env.handle_set)
        assert np.abs(kp[w] - (hp[w] + env.handle_set.keypoints[wrong] @ r.T)).max() > 1e-3
    return hid


@pytest.mark.slow
def test_grasp_handle_multi_handle_batch_runs():
    env = envs_mjx.make("grasp_handle", num_handles=6, grasp_check=False, **_SMALL)
    s0, s = _batch(env, worlds=8)
    hid = _keypoints_follow_own_handle(env, s, kp_at=21)
    assert len(np.unique(np.asarray(s0.data.userdata[:, 0]))) >= 4
    # The key-point reward term is the distance to the world's own pre-grasps (those its arm
    # reaches, `reach_grasps`).
    from envs_mjx.skills.grasp_handle import _reward_grasp_keypoint

    for w in range(8):
        d = jax.tree.map(lambda x, w=w: x[w], s.data)
        p, r, _, _ = env._tcp(d)
        hp, hr = env._handle_pose(d)
        gp = hp + env._grasp_pos[hid[w]] @ hr.T
        gr = jnp.einsum("ij,gjk->gik", hr, env._grasp_rot[hid[w]])
        want = float(_reward_grasp_keypoint(p, r, gp, gr, s.info["grasp_reach"][w]))
        assert float(s.metrics["reward/grasp_keypoint"][w]) == pytest.approx(want, abs=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("task", ["open", "close"])
def test_open_close_multi_handle_batch_runs(task):
    env = envs_mjx.make(
        task, num_handles=3, grasp_check=False, start_candidates=8, num_start_states=4, **_SMALL
    )
    st = env.start_states
    assert set(np.unique(st["handle_id"]).astype(int)) <= {0, 1, 2}
    assert np.bincount(st["handle_id"].astype(int)).max() <= 4
    s0, s = _batch(env, worlds=6, steps=3)
    _keypoints_follow_own_handle(env, s, kp_at=22)
    hid = np.asarray(s0.data.userdata[:, 0]).astype(int)
    assert np.all(env.has_starts[hid])
    # Each world starts in a grasp of its own handle: where the IK re-solved against the
    # world's randomised door converged, the TCP sits at one of that handle's stored
    # handle-frame offsets.
    rel = np.asarray(s0.info["prev_rel"])
    ok = np.flatnonzero(np.asarray(s0.info["ik_error"]) < 0.005)
    assert len(ok) >= 2
    for w in ok:
        mine = st["rel_pos"][st["handle_id"].astype(int) == hid[w]]
        assert np.min(np.linalg.norm(mine - rel[w], axis=1)) < 0.01
