"""Articulated assets: procedural handles (geometry, MJX primitives, antipodal grasps), the
door/drawer randomisation over 1,000 worlds (thesis table) and per-world model batching."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from envs_mjx.assets.articulated import (
    HANDLE_FAMILIES,
    ArticulatedConfig,
    add_articulated,
    articulated_ids,
    make_handle,
    make_handle_set,
    make_randomization_fn,
    sample_handle_grasps,
    sample_placement,
)
from envs_mjx.skills import _tabletop as tt

N = 1000


@pytest.mark.parametrize("family", HANDLE_FAMILIES)
def test_handle_families_geometry(family):
    for vertical in (False, True):
        h = make_handle(family, 3, vertical=vertical)
        assert h.mesh.is_watertight
        assert {p.type for p in h.parts} <= {"box", "capsule", "sphere"}  # MJX primitives only
        assert 0.03 <= h.depth <= 0.08  # stands off the face by a graspable gap
        assert h.keypoints.shape == (16, 3)
        assert np.all(h.mesh.vertices[:, 0] > -1e-6)  # nothing behind the face (x < 0)
        ext = h.mesh.extents
        if family != "knob":  # elongated: long axis along z when vertical, y when horizontal
            assert (ext[2] > ext[1]) == vertical
    # Deterministic in the seed, different across seeds.
    a, b, c = make_handle(family, 1), make_handle(family, 1), make_handle(family, 2)
    np.testing.assert_array_equal(a.keypoints, b.keypoints)
    assert not np.allclose(a.mesh.extents, c.mesh.extents)


def test_handle_grasps_point_into_the_face():
    h = make_handle("bar", 0, vertical=True)
    g = sample_handle_grasps(h, 64, np.random.default_rng(0))
    assert len(g) == 64
    approach, closing = g.rot[:, :, 2], g.rot[:, :, 1]
    assert np.all(approach[:, 0] < -0.25)  # towards the face (-x of the handle frame)
    # A vertical round bar is mostly pinched across its axis (closing axis horizontal); the
    # rest pinch the posts or the rounded bar ends.
    assert (np.abs(closing[:, 2]) < 0.35).mean() > 0.6
    np.testing.assert_allclose(
        np.einsum("nji,njk->nik", g.rot, g.rot), np.broadcast_to(np.eye(3), g.rot.shape), atol=1e-5
    )
    lo, hi = h.mesh.bounds
    assert np.all((g.pos >= lo - 1e-4) & (g.pos <= hi + 1e-4))
    assert np.all(g.width < 0.08)


def _model(kind):
    cfg = ArticulatedConfig(kind=kind)
    h = make_handle("bar", 0, vertical=kind == "door")
    m, _ = tt.build_tabletop(
        lambda s: add_articulated(s, h, cfg, contype=tt.OBJECT, conaffinity=0),
        0,
        0.02,
        0.04,
        0,
        (0.2, 0.01, 0.15),
        0.01,
        5,
        8,
        robot_source="gymnasium_robotics",
    )
    return m, cfg


def _in(x, lo, hi, cover=0.03):
    x = np.asarray(x)
    assert np.all((x >= lo - 1e-6) & (x <= hi + 1e-6)), (x.min(), x.max(), lo, hi)
    # 1,000 uniform draws reach within 3% of both ends (P(miss) ~ 1e-13).
    assert x.min() < lo + cover * (hi - lo) and x.max() > hi - cover * (hi - lo)


def test_set_grasps_on_threads_equal_the_serial_ones():
    """The handle set's pre-grasps are sampled on a thread pool (`thread_map`); each handle
    has its own seed, so the result equals the serial one, handle by handle, in order."""
    from envs_mjx.assets._parallel import thread_map
    from envs_mjx.skills.grasp_handle import _sample_set_grasps

    hs = make_handle_set(6, 3, vertical=True)
    threaded = _sample_set_grasps(hs, 16, seed=5)
    seeds = np.random.SeedSequence(5).generate_state(6, dtype=np.uint32)
    serial = [
        sample_handle_grasps(h, 16, np.random.default_rng(int(s)))
        for h, s in zip(hs.assets, seeds, strict=True)
    ]
    assert len(threaded) == 6
    for a, b in zip(threaded, serial, strict=True):
        assert len(a) == len(b) > 0
        np.testing.assert_array_equal(a.pos, b.pos)
        np.testing.assert_array_equal(a.rot, b.rot)
    assert thread_map(lambda x: x * x, range(50), workers=4) == [x * x for x in range(50)]
    with pytest.raises(ZeroDivisionError):
        thread_map(lambda x: 1 // x, [1, 0, 2], workers=2)


@pytest.mark.parametrize("kind", ["door", "drawer"])
def test_randomisation_ranges_over_1000_worlds(kind):
    m, cfg = _model(kind)
    ids = articulated_ids(m)
    model = mjx.put_model(m)
    batched, axes = make_randomization_fn(m, cfg)(model, jax.random.split(jax.random.PRNGKey(0), N))
    half = np.asarray(batched.geom_size[:, ids.panel_geom])
    if kind == "door":
        _in(2 * half[:, 1], 0.25, 0.40)
        _in(2 * half[:, 2], 0.20, 0.50)
        _in(batched.dof_damping[:, ids.dofadr], 0.01, 0.02)
        _in(batched.dof_frictionloss[:, ids.dofadr], 0.025, 0.05)
        np.testing.assert_allclose(
            batched.jnt_range[:, ids.joint], np.tile([0.0, np.pi / 2], (N, 1)), atol=1e-6
        )
        sides = np.asarray(batched.jnt_axis[:, ids.joint, 2])
        assert set(np.unique(sides)) == {-1.0, 1.0} and 400 < (sides > 0).sum() < 600
    else:
        _in(2 * half[:, 1], 0.25, 0.50)
        _in(2 * half[:, 2], 0.08, 0.25)
        _in(batched.dof_damping[:, ids.dofadr], 0.10, 0.20)
        _in(batched.dof_frictionloss[:, ids.dofadr], 0.25, 0.50)
        np.testing.assert_allclose(
            batched.jnt_range[:, ids.joint], np.tile([0.0, 0.3], (N, 1)), atol=1e-6
        )
        np.testing.assert_array_equal(batched.jnt_axis[:, ids.joint], np.tile([1.0, 0, 0], (N, 1)))
    # Other joints/geoms untouched; only randomised fields are batched.
    np.testing.assert_array_equal(
        batched.dof_damping[:, :7], np.broadcast_to(m.dof_damping[:7], (N, 7))
    )
    assert axes.geom_size == 0 and axes.dof_damping == 0 and axes.geom_friction is None

    # Placement (per episode): distance, bearing, facing the base, handle height.
    keys = jax.random.split(jax.random.PRNGKey(1), N)
    pos, quat, d, phi, yaw = jax.vmap(lambda k: sample_placement(k, cfg, jnp.asarray(0.05)))(keys)
    pos, quat = np.asarray(pos), np.asarray(quat)
    _in(np.linalg.norm(pos[:, :2], axis=1), 0.65, 0.75)
    _in(np.arctan2(pos[:, 1], pos[:, 0]), -np.pi / 2, np.pi / 2)
    _in(pos[:, 2], 0.25, 0.55)
    # Root +x (the face normal) points at the base: yaw = bearing + pi.
    x_axis = np.stack([1 - 2 * quat[:, 3] ** 2, 2 * quat[:, 0] * quat[:, 3]], -1)
    to_base = -pos[:, :2] / np.linalg.norm(pos[:, :2], axis=1, keepdims=True)
    np.testing.assert_allclose(np.sum(x_axis * to_base, -1), 1.0, atol=1e-5)
    # A tall panel is raised so its lower edge stays above the table.
    z_tall = jax.vmap(lambda k: sample_placement(k, cfg, jnp.asarray(0.25))[0][2])(keys)
    assert float(z_tall.min()) >= 0.26 - 1e-6


def test_batched_worlds_have_their_own_geometry():
    """Different worlds -> different panel sizes and handle positions after kinematics; the
    handle sits `handle_edge_margin` from the free edge: y_root = -side (w/2 - margin)."""
    m, cfg = _model("door")
    ids = articulated_ids(m)
    model = mjx.put_model(m)
    batched, axes = make_randomization_fn(m, cfg)(model, jax.random.split(jax.random.PRNGKey(3), 4))
    d = mjx.make_data(model)
    out = jax.jit(jax.vmap(lambda mm: mjx.kinematics(mm, d), in_axes=(axes,)))(batched)
    root = np.asarray(out.xpos[:, ids.root_body])
    rot = np.asarray(out.xmat[:, ids.root_body]).reshape(-1, 3, 3)
    hpos = np.asarray(out.xpos[:, ids.handle_body])
    local = np.einsum("nji,nj->ni", rot, hpos - root)
    w = 2 * np.asarray(batched.geom_size[:, ids.panel_geom, 1])
    side = np.asarray(batched.jnt_axis[:, ids.joint, 2])
    np.testing.assert_allclose(local[:, 1], -side * (w / 2 - cfg.handle_edge_margin), atol=1e-5)
    np.testing.assert_allclose(local[:, [0, 2]], 0.0, atol=1e-5)
    assert len(np.unique(np.round(w, 5))) == 4


@pytest.mark.parametrize("impl", ["jax", "warp"])
def test_randomisation_writes_the_backends_aabb_layout(impl):
    """MJX-jax keeps geom_aabb as [ngeom, 6] and MJX-warp as [ngeom, 2, 3] (centre, half
    size): the per-world panel box must land in either layout (warp failed here before)."""
    m, cfg = _model("drawer")
    ids = articulated_ids(m)
    model = mjx.put_model(m, impl=impl)
    batched, _ = make_randomization_fn(m, cfg)(model, jax.random.split(jax.random.PRNGKey(5), 3))
    aabb = np.asarray(batched.geom_aabb[:, ids.panel_geom]).reshape(3, 2, 3)
    half = np.asarray(batched.geom_size[:, ids.panel_geom])
    np.testing.assert_allclose(aabb[:, 0], 0.0)
    np.testing.assert_allclose(aabb[:, 1], half)
    assert batched.geom_aabb.shape[2:] == model.geom_aabb.shape[1:]
