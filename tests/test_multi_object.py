"""Many distinct objects in one compiled batch (envs_mjx.assets.multi): tables, per-world
collision shapes (a drop test: each world rests at its own object's height), mass/inertia
rows, pick wiring; a 100-object batch in the slow suite."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs_mjx.assets import multi


@pytest.fixture(scope="module")
def objset():
    return multi.make_object_set(8, seed=0, size_range=(0.06, 0.12), slots=2, max_vertices=32)


def _drop_batch(objset, ids, steps=150):
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.004
    spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2.0, 2.0, 0.05])
    multi.add_object_slots(spec, objset, "object", pos=(0.0, 0.0, 0.3))
    m = spec.compile()
    mx = mjx.put_model(m)
    layout = multi.SlotLayout.from_model(m, "object", objset.slots)
    table = objset.table()

    def drop(oid):
        model = table.apply(mx, oid, layout)
        d = mjx.make_data(model)
        d = d.replace(qpos=d.qpos.at[2].set(table.rest_height[oid] + 0.01))
        d, _ = jax.lax.scan(lambda d, _: (mjx.step(model, d), None), d, (), steps)
        return d.qpos

    qpos = jax.jit(jax.vmap(drop))(jnp.asarray(ids, jnp.int32))
    return np.asarray(qpos)


def test_tables_pad_to_one_shape_and_stay_distinct(objset):
    n, k = len(objset), objset.slots
    assert n == 8 and k == 2
    for c in objset.convex:
        v = c["vert"]
        assert v.shape[0] == n and v.shape[2] == 3 and v.shape[1] <= 32
        assert c["face"].shape[:1] == (n,) and c["edge"].dtype == np.int32
        # Padding repeats real vertices: every padded vertex equals one of the object's own.
        for i in range(n):
            uniq = np.unique(np.round(v[i], 7), axis=0)
            assert len(uniq) >= 4
    # Hull 0 differs between every pair of objects.
    sig = [np.round(np.sort(objset.convex[0]["vert"][i].ravel()), 6).tobytes() for i in range(n)]
    assert len(set(sig)) == n
    # Spare slot of a one-part object (box) sits inside its hull 0 at 1 % scale.
    box = objset.names.index("box_0000")
    h0, h1 = objset.hulls[box]
    assert np.ptp(h1, axis=0).max() == pytest.approx(0.01 * np.ptp(h0, axis=0).max(), rel=1e-6)
    table = objset.table()
    per = table.bytes_per_object()
    conv = sum(4 * x[0].size for c in objset.convex for x in c.values())
    assert per > conv and per < conv + 1024  # convex data dominates; body/task rows < 1 KiB


def test_apply_sets_mass_inertia_rows(objset):
    spec = mujoco.MjSpec()
    multi.add_object_slots(spec, objset, "object")
    m = spec.compile()
    mx = mjx.put_model(m)
    layout = multi.SlotLayout.from_model(m, "object", objset.slots)
    table = objset.table()
    for i in (0, 5):
        mi = table.apply(mx, jnp.int32(i), layout)
        assert float(mi.body_mass[layout.body]) == pytest.approx(objset.assets[i].mass, rel=1e-5)
        # Principal moments: eigenvalues of the asset's full inertia tensor.
        ev = np.sort(np.linalg.eigvalsh(objset.assets[i].inertia))
        np.testing.assert_allclose(np.sort(np.asarray(mi.body_inertia[layout.body])), ev, rtol=1e-4)
        np.testing.assert_allclose(
            np.asarray(mi._impl.mesh_convex[layout.mesh_ids[0]].vert),
            objset.convex[0]["vert"][i],
            atol=0,
        )
    # Domain randomisation composes: a 1.1x mass on the host model scales the selected mass.
    mx2 = mx.replace(body_mass=mx.body_mass.at[layout.body].multiply(1.1))
    m5 = table.apply(mx2, jnp.int32(5), layout)
    assert float(m5.body_mass[layout.body]) == pytest.approx(1.1 * objset.assets[5].mass, rel=1e-5)


def test_each_world_collides_with_its_own_shape(objset):
    """One compiled batch, 8 worlds, 8 objects: each comes to rest at its own collision
    hulls' rest height (object frame origin above the plane), heights differ between objects,
    and the same object in two worlds behaves identically."""
    ids = np.array([0, 1, 2, 3, 4, 5, 6, 7, 0, 5])
    qpos = _drop_batch(objset, ids)
    z = qpos[:, 2]
    assert np.all(np.isfinite(qpos))
    # Families that cannot roll on their rest face: box, cylinder, hull, L, T shapes.
    flat = [
        i
        for i, n in enumerate(objset.names)
        if n.split("_")[0] in ("box", "cylinder", "hull", "lshape", "tshape")
    ]
    np.testing.assert_allclose(z[flat], objset.rest_height[flat], atol=2e-3)
    assert np.all(z[:8] > 0.0) and np.all(z[:8] < objset.rest_height[:8] + 0.011)
    assert len(np.unique(np.round(z[:8], 3))) >= 7  # different worlds -> different shapes
    np.testing.assert_allclose(z[8], z[0], atol=1e-6)
    np.testing.assert_allclose(z[9], z[5], atol=1e-6)


def test_pick_multi_object_wiring_traces():
    """`make("pick", num_objects=...)`: same observation layout as one object; reset/step
    trace with per-world object ids (no compile here; the slow test runs them)."""
    import envs_mjx

    env = envs_mjx.make(
        "pick",
        num_objects=4,
        grasp_check=False,
        grasp_candidates=16,
        num_clutter=0,
        num_obstacles=0,
    )
    assert env.objects is not None and len(env.objects) == 4
    assert env._grasp_pos.shape == (4, env.config.num_grasps, 3)
    s = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    assert s.obs.shape == (3 + 4 + 6 + 3 + 4 + 48 + 2 + 2 + 5 + 1 + 9 + 7,)  # + target, joints
    s1 = jax.eval_shape(env.step, s, jax.ShapeDtypeStruct((6,), jnp.float32))
    assert s1.obs.shape == s.obs.shape and s1.data.userdata.shape == (1,)


@pytest.mark.slow
def test_hundred_distinct_objects_in_one_batch():
    objset = multi.make_object_set(100, seed=1, size_range=(0.06, 0.12), slots=1, max_vertices=24)
    ids = np.arange(128) % 100
    qpos = _drop_batch(objset, ids, steps=150)
    z = qpos[:, 2]
    assert len(np.unique(ids)) == 100
    sig = {np.round(np.sort(objset.convex[0]["vert"][i].ravel()), 6).tobytes() for i in range(100)}
    assert len(sig) == 100
    flat = np.array(
        [n.split("_")[0] in ("box", "cylinder", "hull", "lshape", "tshape") for n in objset.names]
    )
    err = np.abs(z - objset.rest_height[ids])
    assert np.all(err[flat[ids]] < 3e-3)
    # Each world rests at its own object's height, far closer than under any other
    # assignment of the 100 objects to worlds (a shuffled table).
    shuffled = np.abs(z - objset.rest_height[np.random.default_rng(0).permutation(ids)])
    assert np.median(err) < 0.2 * np.median(shuffled), (np.median(err), np.median(shuffled))


@pytest.mark.slow
def test_pick_multi_object_batch_runs():
    import envs_mjx

    env = envs_mjx.make(
        "pick",
        num_objects=8,
        grasp_check=False,
        grasp_candidates=32,
        num_clutter=0,
        num_obstacles=0,
    )
    benv = envs_mjx.wrap_for_training(env)
    s0 = jax.jit(benv.reset)(jax.random.split(jax.random.PRNGKey(0), 16))
    s1 = jax.jit(benv.step)(s0, jnp.zeros((16, 6)))
    oid = np.asarray(s0.data.userdata[:, 0]).astype(int)
    assert len(np.unique(oid)) >= 5
    # Key-points in the observation follow each world's own object.
    from envs_mjx.robots.panda.kinematics import quat_to_mat

    kp = np.asarray(s0.obs[:, 20:68]).reshape(16, 16, 3)
    pos, quat = np.asarray(s0.obs[:, 13:16]), np.asarray(s0.obs[:, 16:20])
    for w in range(16):
        want = pos[w] + env.objects.keypoints[oid[w]] @ np.asarray(quat_to_mat(quat[w])).T
        np.testing.assert_allclose(kp[w], want, atol=1e-5)
    assert np.all(np.isfinite(s1.obs)) and np.all(np.isfinite(s1.reward))
