"""Procedural objects for the pick skill: families, key-points, FPS, grasps, MjSpec, loader."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

mujoco = pytest.importorskip("mujoco")

from envs_mjx.assets import (  # noqa: E402
    FAMILIES,
    PRIMITIVE_FAMILIES,
    GraspConfig,
    Grasps,
    ObjectConfig,
    add_object,
    farthest_point_sampling,
    filter_grasps,
    generate_objects,
    load_mesh_folder,
    make_object,
    sample_antipodal_grasps,
)
from envs_mjx.core.config import ConfigError  # noqa: E402

PRIM_TYPE = {
    "box": "box",
    "cylinder": "cylinder",
    "capsule": "capsule",
    "sphere": "sphere",
    "ellipsoid": "ellipsoid",
}


def _seg_dist(p, a, b):
    ab = b - a
    t = np.clip(np.einsum("...i,...i", p - a, ab) / np.einsum("...i,...i", ab, ab), 0, 1)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def _closest(mesh, pts):
    """Exact (distance [P], face [P]) from points to a mesh, brute force over all faces.

    Written out because trimesh's closest-point routines are tolerance-based and were seen
    to be 3e-5 m off for a point strictly inside a small triangle of a capsule cap."""
    p = np.asarray(pts, float)[:, None, :]  # [P, 1, 3]
    a, b, c = (mesh.triangles[None, :, i] for i in range(3))  # [1, F, 3]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    h = np.einsum("pfi,pfi->pf", p - a, np.broadcast_to(n, (len(p),) + n.shape[1:]))
    q = p - h[..., None] * n  # projection onto each face plane
    inside = np.ones(h.shape, bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("pfi,pfi->pf", np.cross(v - u, q - u), np.broadcast_to(n, q.shape)) >= 0
    edge = np.minimum(np.minimum(_seg_dist(p, a, b), _seg_dist(p, b, c)), _seg_dist(p, c, a))
    d = np.where(inside, np.abs(h), edge)
    face = d.argmin(axis=1)
    return d[np.arange(len(p)), face], face


@pytest.fixture(scope="module")
def objects():
    # Two of every family (families are cycled), default size range.
    return generate_objects(2 * len(FAMILIES), seed=7)


def test_every_family_builds_within_size_range(objects):
    assert {o.family for o in objects} == set(FAMILIES)
    for o in objects:
        assert 0.06 - 1e-9 <= o.extents.max() <= 0.30 + 1e-9, (o.name, o.extents)
        assert np.allclose(o.extents, o.mesh.extents)
        assert o.mesh.is_watertight, o.name
        assert o.mass == pytest.approx(500.0 * o.mesh.volume, rel=1e-6)
        assert np.allclose(o.mesh.center_mass, 0.0, atol=1e-6), o.name  # origin = COM
        assert np.all(np.linalg.eigvalsh(o.inertia) > 0)
        assert 0 < o.rest_height < o.extents.max()
        if o.family in PRIMITIVE_FAMILIES:
            assert o.is_primitive and o.parts[0].type == PRIM_TYPE[o.family]
        for p in o.parts:
            if p.type == "mesh":
                assert 4 <= len(p.vertices) <= 64, (o.name, len(p.vertices))
        assert len(o.parts) <= 9


def test_keypoints_on_surface(objects):
    for o in objects:
        assert o.keypoints.shape == (16, 3) and o.keypoints.dtype == np.float32
        dist, _ = _closest(o.mesh, o.keypoints)
        assert dist.max() < 1e-4, o.name
        assert len(np.unique(o.keypoints, axis=0)) == 16


def test_rest_height_is_lowest_point(objects):
    # Identity orientation is the rest pose: the visual mesh's lowest point sits at
    # -rest_height up to tessellation (vertices lie on the true surface, so never lower).
    for o in objects:
        low = -o.mesh.vertices[:, 2].min()
        assert o.rest_height - 2e-3 <= low <= o.rest_height + 1e-6, o.name


def test_generate_objects_deterministic():
    a = generate_objects(len(FAMILIES), seed=3)
    b = generate_objects(len(FAMILIES), seed=3)
    c = generate_objects(len(FAMILIES), seed=4)
    for x, y in zip(a, b, strict=True):
        assert x.name == y.name and x.family == y.family
        np.testing.assert_array_equal(x.mesh.vertices, y.mesh.vertices)
        np.testing.assert_array_equal(x.keypoints, y.keypoints)
        assert x.rest_height == y.rest_height and x.mass == y.mass
        for p, q in zip(x.parts, y.parts, strict=True):
            np.testing.assert_array_equal(p.size, q.size)
            np.testing.assert_array_equal(p.pos, q.pos)
    assert any(not np.array_equal(x.keypoints, z.keypoints) for x, z in zip(a, c, strict=True))
    # Object i has its own child seed: the first objects do not depend on n.
    np.testing.assert_array_equal(generate_objects(2, seed=3)[1].keypoints, a[1].keypoints)


def test_overrides_and_config_errors():
    objs = generate_objects(4, seed=0, families=("box", "hull"), size_range=(0.1, 0.12))
    assert [o.family for o in objs] == ["box", "hull", "box", "hull"]
    assert all(0.1 - 1e-9 <= o.extents.max() <= 0.12 + 1e-9 for o in objs)
    heavy = make_object("box", 1, cfg=ObjectConfig(density=1000.0))
    assert heavy.mass == pytest.approx(2 * make_object("box", 1).mass)
    with pytest.raises(ConfigError, match="families"):
        generate_objects(1, seed=0, families=("teapot",))
    with pytest.raises(ConfigError, match="size_range"):
        generate_objects(1, seed=0, size_range=(0.0001, 0.1))


def test_fps_golden():
    # A(0,0) B(1,0) C(0,3) D(.5,.5) E(1,2), start at A.
    # dist to A: B 1, C 3, D .707, E 2.236 -> C.
    # min(dA, dC): B min(1, 3.162)=1, D min(.707, 2.55)=.707, E min(2.236, 1.414)=1.414 -> E.
    # min(.., dE): B min(1, 2)=1, D min(.707, 1.58)=.707 -> B; then D.
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 3, 0], [0.5, 0.5, 0], [1, 2, 0]], float)
    np.testing.assert_array_equal(farthest_point_sampling(pts, 5, start=0), [0, 2, 4, 1, 3])
    np.testing.assert_array_equal(farthest_point_sampling(pts, 2, start=3), [3, 2])
    with pytest.raises(ValueError):
        farthest_point_sampling(pts, 6)


def _small(family, seed):
    return make_object(family, seed, cfg=ObjectConfig(size_range=(0.06, 0.09)))


@pytest.mark.parametrize("family", ["box", "cylinder", "capsule", "hull", "lshape", "mug"])
def test_antipodal_grasps(family):
    gcfg = GraspConfig()
    # Some draws are legitimately ungraspable (e.g. a 1 cm thin L: the fingertips would hit
    # the table); take the first seed that yields grasps.
    for seed in range(10):
        obj = _small(family, seed)
        g = sample_antipodal_grasps(obj, 64, np.random.default_rng(0), gcfg)
        if len(g):
            break
    assert 0 < len(g) <= 64, family
    assert g.pos.shape == (len(g), 3) and g.rot.shape == (len(g), 3, 3)
    assert g.pos.dtype == g.rot.dtype == g.width.dtype == np.float32
    rot = g.rot.astype(np.float64)
    np.testing.assert_allclose(
        rot.transpose(0, 2, 1) @ rot, np.broadcast_to(np.eye(3), rot.shape), atol=1e-5
    )
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-5)
    assert np.all(g.width < 0.08) and np.all(g.width > 0)
    assert np.all(rot[:, 2, 2] < gcfg.approach_max_z)  # approach points down
    y = rot[:, :, 1]
    tcp = g.pos.astype(np.float64)
    # Full-depth grasps centre the TCP between the contacts; second-pass ones (thin objects)
    # back the hand off max_retreat along the approach: find which each grasp is.
    best = None
    for r in (0.0, gcfg.max_retreat):
        pos = tcp + r * rot[:, :, 2]
        c_plus = pos + y * g.width[:, None] / 2
        c_minus = pos - y * g.width[:, None] / 2
        d1, t1 = _closest(obj.mesh, c_plus)
        d2, t2 = _closest(obj.mesh, c_minus)
        d = np.maximum(d1, d2)
        if best is None:
            best = (d, pos, t1, t2)
        else:
            on = d < best[0]
            best = tuple(
                np.where(on.reshape((-1,) + (1,) * (b.ndim - 1)), x, b)
                for x, b in zip((d, pos, t1, t2), best, strict=True)
            )
    d, pos, t1, t2 = best
    assert d.max() < 1e-5  # both contacts on the surface
    cone = np.cos(np.arctan(gcfg.friction) + 1e-3)
    n1, n2 = obj.mesh.face_normals[t1], obj.mesh.face_normals[t2]
    assert np.all(np.einsum("ij,ij->i", n1, y) >= cone)  # outward normals along +-y
    assert np.all(np.einsum("ij,ij->i", n2, -y) >= cone)
    assert np.all(np.einsum("ij,ij->i", n1, n2) <= -np.cos(2 * np.arctan(gcfg.friction)) + 1e-6)
    assert np.all(obj.mesh.contains(pos))  # the centre lies between contacts, inside the solid
    # Fingertips (tip_offset past the TCP along +z) stay above the table at -rest_height.
    tips = tcp + rot[:, :, 2] * gcfg.tip_offset
    assert np.all(tips[:, 2] > -obj.rest_height)


def test_lying_capsule_gets_grasps_across_its_axis():
    # The pick default's capsule (7 x 2.6 x 2.6 cm, lying): its mesh has side facets facing
    # the gripper, so antipodal axes lie flat and the hand can come straight down across it
    # (before, every facet tilted 11 deg and only 9 end-to-end grasps were found).
    from envs_mjx.skills.pick import PickConfig, _default_asset

    obj = _default_asset(PickConfig(object_family="capsule"))
    g = sample_antipodal_grasps(obj, 64, np.random.default_rng(6))
    assert len(g) == 64
    assert np.mean(np.abs(g.width - 2 * obj.parts[0].size[0]) < 0.003) > 0.9


def test_thin_lying_object_gets_backed_off_grasps():
    # Fingertips reaching 2 cm past the grasp centre dip into the table under the capsule's
    # 1.3 cm axis at full depth; the second pass backs the hand off (here 12 mm).
    from envs_mjx.skills.pick import PickConfig, _default_asset

    obj = _default_asset(PickConfig(object_family="capsule"))
    rng = np.random.default_rng(6)
    full = sample_antipodal_grasps(obj, 64, rng, GraspConfig(tip_offset=0.02, max_retreat=0.0))
    assert len(full) == 0
    cfg = GraspConfig(tip_offset=0.02, max_retreat=0.012)
    g = sample_antipodal_grasps(obj, 64, np.random.default_rng(6), cfg)
    assert len(g) > 0
    rot = g.rot.astype(np.float64)
    centre = g.pos + cfg.max_retreat * rot[:, :, 2]  # the contacts' midpoint
    d, _ = _closest(obj.mesh, centre + rot[:, :, 1] * g.width[:, None] / 2)
    assert d.max() < 1e-5
    tips = g.pos + rot[:, :, 2] * cfg.tip_offset
    assert np.all(tips[:, 2] > -obj.rest_height + cfg.table_clearance)


def test_grasps_deterministic_and_wide_object_has_none():
    obj = _small("box", 2)
    a = sample_antipodal_grasps(obj, 32, np.random.default_rng(5))
    b = sample_antipodal_grasps(obj, 32, np.random.default_rng(5))
    np.testing.assert_array_equal(a.pos, b.pos)
    np.testing.assert_array_equal(a.rot, b.rot)
    big = make_object("sphere", 0, cfg=ObjectConfig(size_range=(0.2, 0.2)))
    assert (
        len(sample_antipodal_grasps(big, 16, np.random.default_rng(0), GraspConfig(max_rounds=2)))
        == 0
    )


def test_filter_grasps():
    g = sample_antipodal_grasps(_small("cylinder", 3), 40, np.random.default_rng(1))
    calls = []

    def verify(pos, rot):
        calls.append(len(pos))
        return pos[:, 0] > 0

    kept = filter_grasps(g, verify, batch_size=16)
    assert all(c <= 16 for c in calls) and sum(calls) == len(g)
    np.testing.assert_array_equal(kept.pos, g.pos[g.pos[:, 0] > 0])
    assert len(filter_grasps(Grasps.empty(), verify)) == 0
    with pytest.raises(ValueError, match="verify_fn"):
        filter_grasps(g, lambda pos, rot: np.ones(3, bool))


def _scene(obj, name="obj", **kw):
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.1])
    # A box far away: MJX must have a collision function for (box, every object part).
    spec.worldbody.add_geom(
        name="wall", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.05, 0.05], pos=[0.8, 0.8, 0.05]
    )
    add_object(spec, obj, name, pos=[0, 0, obj.rest_height + 0.02], **kw)
    return spec


def test_add_object_compiles_in_mujoco_and_mjx_and_rests(objects):
    from mujoco import mjx

    for obj in objects[: len(FAMILIES)]:
        m = _scene(obj).compile()
        mjx.put_model(m, impl="jax")
        assert m.body("obj").mass[0] == pytest.approx(obj.mass)
        jnt = m.joint("obj_joint")
        assert jnt.type[0] == mujoco.mjtJoint.mjJNT_FREE
        m.site("obj_site")
        vis = m.geom("obj_visual")
        assert vis.group[0] == 2 and vis.contype[0] == 0 and vis.conaffinity[0] == 0
        col = m.geom("obj_col0")
        if obj.family in ("box", "capsule", "sphere"):
            assert col.type[0] != mujoco.mjtGeom.mjGEOM_MESH  # stays a fast primitive
        if col.type[0] == mujoco.mjtGeom.mjGEOM_MESH:
            assert m.mesh_vertnum[col.dataid[0]] <= 64
        d = mujoco.MjData(m)
        for _ in range(1000):  # 2 s
            mujoco.mj_step(m, d)
        qpos = d.qpos[jnt.qposadr[0] : jnt.qposadr[0] + 7]
        assert abs(qpos[2] - obj.rest_height) < 2e-3, (obj.name, qpos[2], obj.rest_height)
        # Lying cylinders/capsules may still rock a little on their tessellated hulls.
        assert np.abs(d.qvel).max() < 0.05, obj.name
        tilt = 2 * np.arccos(min(1.0, abs(qpos[3])))
        assert tilt < 0.05, (obj.name, tilt)  # it was already resting: it stays upright


def test_add_object_primitive_geoms_and_unique_names():
    from mujoco import mjx

    cyl = make_object("cylinder", 0)
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.1])
    add_object(spec, cyl, "a", mjx_compatible=False)  # plane-cylinder is fine in MJX
    add_object(spec, make_object("capsule", 0), "b", pos=(0.5, 0, 0.1), free=False)
    m = spec.compile()
    mjx.put_model(m, impl="jax")
    assert m.geom("a_col0").type[0] == mujoco.mjtGeom.mjGEOM_CYLINDER
    assert m.geom("b_col0").type[0] == mujoco.mjtGeom.mjGEOM_CAPSULE
    np.testing.assert_allclose(m.geom("a_col0").size, cyl.parts[0].size)
    assert m.njnt == 1
    with pytest.raises(ValueError, match="a"):
        add_object(spec, cyl, "a")


def _lshape_mesh():
    a = trimesh.creation.box((0.12, 0.03, 0.03))
    b = trimesh.creation.box((0.03, 0.1, 0.03))
    b.apply_translation((0.045, 0.035, 0))
    return trimesh.boolean.union([a, b], engine="manifold")


def test_load_mesh_folder(tmp_path):
    trimesh.creation.box((0.05, 0.02, 0.01)).export(tmp_path / "a_box.stl")
    _lshape_mesh().export(tmp_path / "b_ell.obj")
    (tmp_path / "notes.txt").write_text("ignored")
    objs = load_mesh_folder(tmp_path)
    assert [o.name for o in objs] == ["a_box", "b_ell"]
    assert all(o.family == "mesh" for o in objs)
    box, ell = objs
    assert len(box.parts) == 1 and box.parts[0].type == "mesh"
    assert box.extents.max() == pytest.approx(0.05)
    assert len(ell.parts) >= 2 and all(len(p.vertices) <= 64 for p in ell.parts)
    scaled = load_mesh_folder(tmp_path, scale=True)
    assert scaled[0].extents.max() == pytest.approx(0.06)  # clipped up into [0.06, 0.30]
    assert load_mesh_folder(tmp_path, scale=2.0)[1].extents.max() == pytest.approx(0.24)
    from mujoco import mjx

    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.1])
    for i, o in enumerate(objs):
        add_object(spec, o, o.name, pos=(0.3 * i, 0, o.rest_height))
    mjx.put_model(spec.compile(), impl="jax")


@pytest.mark.parametrize(
    "content, why",
    [
        ("this is not a mesh\n", "unreadable|empty"),
        ("", "unreadable|empty"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n", "zero-volume"),
        (
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n",
            "non-finite",
        ),
    ],
)
def test_load_mesh_folder_errors_name_the_file(tmp_path, content, why):
    trimesh.creation.box((0.05, 0.05, 0.05)).export(tmp_path / "a_good.stl")
    bad = tmp_path / "z_bad.obj"
    bad.write_text(content)
    with pytest.raises(ValueError, match=why) as e:
        load_mesh_folder(tmp_path)
    assert "z_bad.obj" in str(e.value) and "\n" not in str(e.value)


def test_load_mesh_folder_missing(tmp_path):
    with pytest.raises(ValueError, match="no .obj"):
        load_mesh_folder(tmp_path)
    with pytest.raises(ValueError, match="not a directory"):
        load_mesh_folder(tmp_path / "nope")


def test_grasp_check_line_counts_kept_and_empty_objects():
    from envs_mjx.assets._grasps import grasp_check_line

    ok = np.array([True, False, True, True])
    assert grasp_check_line("PickEnv", "'box_6'", ok) == (
        "[envs_mjx] PickEnv: 3 of 4 pre-grasps of 'box_6' passed the scripted grasp check")
    groups = [np.zeros(3), np.zeros(0), np.zeros(0)]
    assert grasp_check_line("PickEnv", "3 objects", ok, groups).endswith("(2 of 3 kept none)")
