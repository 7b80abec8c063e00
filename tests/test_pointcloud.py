"""Neural MP point clouds: robot surface samples via JAX FK, in-hand merge, obstacle surfaces."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import trimesh

from genjax.planning.pointcloud import (
    RobotPointSampler,
    sample_obstacle_points,
    scene_point_cloud,
    shape_area,
)
from tests.conftest import HAVE_MENAGERIE

SOURCE = "menagerie" if HAVE_MENAGERIE else "gymnasium_robotics"
Q = np.array(
    [[0.3, -0.5, 0.2, -2.0, 0.1, 1.8, 0.5], [-1.0, 0.4, -0.3, -1.2, 0.8, 2.5, -0.7]], np.float32
)


@pytest.fixture(scope="module")
def sampler():
    return RobotPointSampler.from_panda(num_points=2048, source=SOURCE)


@pytest.fixture(scope="module")
def panda():
    from envs_mjx.robots.panda.model import panda_spec

    m = panda_spec(SOURCE)[0].compile()
    return m, mujoco.MjData(m)


def _posed(m, d, q):
    """(robot mesh surface at q as one trimesh, hand position, hand rotation) from MuJoCo."""
    d.qpos[:] = 0.0
    d.qpos[:7] = q
    d.qpos[7:9] = 0.04
    mujoco.mj_kinematics(m, d)
    parts = []
    for g in range(m.ngeom):
        if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        i = m.geom_dataid[g]
        v = m.mesh_vert[m.mesh_vertadr[i] : m.mesh_vertadr[i] + m.mesh_vertnum[i]]
        f = m.mesh_face[m.mesh_faceadr[i] : m.mesh_faceadr[i] + m.mesh_facenum[i]]
        parts.append(
            trimesh.Trimesh(v @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g], f, process=False)
        )
    h = m.body("hand").id
    return trimesh.util.concatenate(parts), d.xpos[h].copy(), d.xmat[h].reshape(3, 3).copy()


def test_robot_points_lie_on_the_link_meshes(sampler, panda):
    m, d = panda
    f = jax.jit(jax.vmap(sampler, in_axes=(0, 0)))
    pts = np.asarray(f(jnp.asarray(Q), jax.random.split(jax.random.PRNGKey(0), 2)))
    assert pts.shape == (2, 2048, 3) and pts.dtype == np.float32
    for q, p in zip(Q, pts, strict=True):
        mesh, hand_p, _ = _posed(m, d, q)
        _, dist, _ = trimesh.proximity.closest_point(mesh, p[::8])
        assert dist.max() < 1e-4, dist.max()  # float32 FK of ~1 m chains: ~1e-6 m
        # Spread over the whole arm: some points near the base, some near the hand.
        assert (np.linalg.norm(p, axis=1) < 0.15).sum() > 20
        assert (np.linalg.norm(p - hand_p, axis=1) < 0.1).sum() > 20
    # Fresh samples per key, same configuration.
    a = np.asarray(sampler(jnp.asarray(Q[0]), jax.random.PRNGKey(1)))
    assert np.abs(a - pts[0]).max() > 0.05


def test_in_hand_points_move_with_the_hand(sampler, panda):
    m, d = panda
    held = np.random.default_rng(0).uniform(-0.05, 0.05, (256, 3)).astype(np.float32) + [0, 0, 0.1]
    key = jax.random.PRNGKey(3)
    f = jax.jit(lambda q, k, h, flag: sampler(q, k, h, flag))
    out = np.asarray(f(jnp.asarray(Q[1]), key, jnp.asarray(held), True))
    _, hp, hr = _posed(m, d, Q[1])
    assert out.shape == (2048, 3)
    np.testing.assert_allclose(out[-256:], held @ hr.T + hp, atol=2e-5)
    plain = np.asarray(sampler(jnp.asarray(Q[1]), key))
    np.testing.assert_allclose(
        out[:-256], plain[:-256], atol=1e-6
    )  # robot samples unchanged (jit vs eager)
    off = np.asarray(f(jnp.asarray(Q[1]), key, jnp.asarray(held), False))
    np.testing.assert_allclose(off, plain, atol=1e-6)  # has_in_hand False: all robot points


def test_obstacle_points_on_shape_surfaces(tmp_path):
    tetra = trimesh.Trimesh(
        [[0, 0, 0], [0.2, 0, 0], [0, 0.2, 0], [0, 0, 0.2]],
        [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    )
    tetra.export(tmp_path / "t.obj")
    qz = [np.cos(0.3), 0.0, 0.0, np.sin(0.3)]  # 0.6 rad about z
    shapes = [
        {
            "type": "box",
            "position": [1.0, 0.0, 0.2],
            "quaternion_wxyz": qz,
            "half_extents": [0.1, 0.2, 0.05],
        },
        {"type": "sphere", "position": [0.0, 1.0, 0.3], "radius": 0.08},
        {
            "type": "cylinder",
            "position": [-1.0, 0.0, 0.1],
            "quaternion_wxyz": qz,
            "radius": 0.05,
            "half_length": 0.1,
        },
        {
            "type": "mesh",
            "path": "t.obj",
            "position": [0.0, -1.0, 0.0],
            "quaternion_wxyz": qz,
            "scale": 2.0,
        },
    ]
    pts = sample_obstacle_points(shapes, 4096, seed=0, base_dir=tmp_path)
    assert pts.shape == (4096, 3) and pts.dtype == np.float32
    np.testing.assert_array_equal(
        pts, sample_obstacle_points(shapes, 4096, seed=0, base_dir=tmp_path)
    )
    r = np.array([[np.cos(0.6), -np.sin(0.6), 0], [np.sin(0.6), np.cos(0.6), 0], [0, 0, 1]])
    near = [np.linalg.norm(pts - s["position"], axis=1) < 0.45 for s in shapes]
    # Box: on the surface <=> max over axes of |local| / half == 1.
    loc = (pts[near[0]] - shapes[0]["position"]) @ r
    np.testing.assert_allclose(np.max(np.abs(loc) / [0.1, 0.2, 0.05], axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(
        np.linalg.norm(pts[near[1]] - [0, 1.0, 0.3], axis=1), 0.08, atol=1e-6
    )
    loc = (pts[near[2]] - shapes[2]["position"]) @ r
    rad, z = np.linalg.norm(loc[:, :2], axis=1), np.abs(loc[:, 2])
    assert np.all((np.abs(rad - 0.05) < 1e-6) | (np.abs(z - 0.1) < 1e-6))
    posed = tetra.copy()
    posed.apply_scale(2.0)
    posed.apply_transform(np.block([[r, np.array([[0.0], [-1.0], [0.0]])], [np.zeros((1, 3)), 1]]))
    _, dist, _ = trimesh.proximity.closest_point(posed, pts[near[3]])
    assert dist.max() < 1e-6
    # Area weighting: counts per shape follow the areas (multinomial, 4096 draws).
    areas = np.array([shape_area(s, tmp_path) for s in shapes])
    np.testing.assert_allclose(areas[0], 8 * (0.1 * 0.2 + 0.2 * 0.05 + 0.05 * 0.1))
    counts = np.array([n.sum() for n in near])
    expect = 4096 * areas / areas.sum()
    assert np.all(np.abs(counts - expect) < 5 * np.sqrt(expect) + 1), (counts, expect)


def test_scene_point_cloud_labels():
    r, g, o = jnp.ones((2048, 3)), 2 * jnp.ones((2048, 3)), 3 * jnp.ones((4096, 3))
    pts, labels = jax.jit(scene_point_cloud)(r, g, o)
    assert pts.shape == (8192, 3) and labels.dtype == jnp.int32
    assert [int((labels == k).sum()) for k in range(3)] == [2048, 4096, 2048]
    # Each point keeps its label: robot 1s, obstacle 3s, goal 2s.
    np.testing.assert_array_equal(
        np.asarray(pts[:, 0]), np.asarray(jnp.array([1.0, 3.0, 2.0])[labels])
    )
