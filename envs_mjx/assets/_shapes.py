"""Procedural shape families: each builder returns (visual mesh, convex collision parts).

Private to `envs_mjx.assets`. Builders work at unit scale (longest side about 1) in a native
frame; `objects._finalize` recentres, picks the rest pose and scales to the sampled size.
Primitive families give one MuJoCo primitive; composites are unions of primitives (convex by
construction, visual mesh from a manifold3d boolean union); `bowl` is a boolean difference
the union of convex hulls of shell patches. `decompose` (CoACD) serves loaded meshes.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh

from envs_mjx.assets._geometry import (
    CollisionPart,
    hull_vertices,
    mat_to_quat,
    mesh_part,
    primitive,
    rotation_between,
)

Builder = Callable[[np.random.Generator, int], tuple[trimesh.Trimesh, list[CollisionPart]]]

_SECTIONS = 32  # cylinder/capsule tessellation of the visual mesh
_ICO = 3  # icosphere subdivisions (642 vertices)


def _box_mesh(extents, center=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    return m


def _union(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    return trimesh.boolean.union(meshes, engine="manifold")


def _box(rng, max_v):
    ext = rng.uniform(0.25, 1.0, 3)
    ext[rng.integers(3)] = 1.0
    return _box_mesh(ext), [primitive("box", ext / 2)]


def _cylinder(rng, max_v):
    r, hl = rng.uniform(0.12, 0.6), 0.5
    m = trimesh.creation.cylinder(radius=r, height=2 * hl, sections=_SECTIONS)
    return m, [primitive("cylinder", (r, hl))]


def _capsule(rng, max_v):
    r = rng.uniform(0.1, 0.35)
    hl = 0.5 - r
    m = trimesh.creation.capsule(height=2 * hl, radius=r, count=[_SECTIONS, _SECTIONS // 2])
    return _side_facet_on_x(m), [primitive("capsule", (r, hl))]


def _side_facet_on_x(m: trimesh.Trimesh) -> trimesh.Trimesh:
    """`m` (axis z) turned about z so that a side facet faces +x. trimesh puts its vertices,
    not its facets, on the axes: lying down, such a capsule has no side facet facing the
    gripper, and antipodal axes from facet normals then all tilt by half a facet (11 deg)
    from the table, too far for the open fingers to clear it: the capsule got grasps only
    end to end. The collision primitive is unchanged; the mesh only feeds sampling."""
    n = m.face_normals
    side = np.abs(n[:, 2]) < 1e-6
    az = np.arctan2(n[side, 1], n[side, 0])
    turn = -az[np.argmin(np.abs(az))]
    m.apply_transform(trimesh.transformations.rotation_matrix(turn, [0.0, 0.0, 1.0]))
    return m


def _sphere(rng, max_v):
    return trimesh.creation.icosphere(subdivisions=_ICO, radius=0.5), [primitive("sphere", (0.5,))]


def _ellipsoid(rng, max_v):
    semi = rng.uniform(0.2, 0.5, 3)
    semi[rng.integers(3)] = 0.5
    m = trimesh.creation.icosphere(subdivisions=_ICO, radius=1.0)
    m.vertices = m.vertices * semi
    return m, [primitive("ellipsoid", semi)]


def _hull(rng, max_v):
    n = int(rng.integers(10, 40))
    pts = rng.normal(size=(n, 3)) * rng.uniform(0.4, 1.0, 3)
    v = hull_vertices(pts, max_v)
    return trimesh.convex.convex_hull(v), [mesh_part(v)]


def _boxes(boxes: list[tuple[np.ndarray, np.ndarray]]):
    meshes = [_box_mesh(e, c) for e, c in boxes]
    parts = [primitive("box", e / 2, c) for e, c in boxes]
    return _union(meshes), parts


def _lshape(rng, max_v):
    t, h = rng.uniform(0.15, 0.35), rng.uniform(0.12, 0.4)
    lb = rng.uniform(0.45, 1.0)
    return _boxes(
        [
            (np.array([1.0, t, h]), np.array([0.5, t / 2, 0])),
            (np.array([t, lb, h]), np.array([t / 2, lb / 2, 0])),
        ]
    )


def _tshape(rng, max_v):
    t, h = rng.uniform(0.15, 0.3), rng.uniform(0.12, 0.4)
    lb = rng.uniform(0.45, 0.9)
    return _boxes(
        [
            (np.array([1.0, t, h]), np.array([0.0, 0.0, 0])),
            (np.array([t, lb, h]), np.array([0.0, t / 2 - lb / 2, 0])),
        ]
    )


def _mug(rng, max_v):
    r, hl = rng.uniform(0.25, 0.4), 0.5
    w, tb = rng.uniform(0.18, 0.3), 0.08  # handle reach and bar thickness
    zt = rng.uniform(0.2, 0.32)
    body = trimesh.creation.cylinder(radius=r, height=2 * hl, sections=_SECTIONS)
    bars = [
        (np.array([w + 0.05, tb, tb]), np.array([r + w / 2 - 0.025, 0, zt])),
        (np.array([w + 0.05, tb, tb]), np.array([r + w / 2 - 0.025, 0, -zt])),
        (np.array([tb, tb, 2 * zt + tb]), np.array([r + w - tb / 2, 0, 0])),
    ]
    mesh = _union([body] + [_box_mesh(e, c) for e, c in bars])
    parts = [primitive("cylinder", (r, hl))] + [primitive("box", e / 2, c) for e, c in bars]
    return mesh, parts


def _dumbbell(rng, max_v):
    rb, re = rng.uniform(0.04, 0.08), rng.uniform(0.1, 0.18)
    hl = 0.5 - re  # sphere centres at +-hl along x; the bar between them is 1 - 4 re long
    q = mat_to_quat(rotation_between(np.array([0, 0, 1.0]), np.array([1.0, 0, 0])))
    bar = trimesh.creation.cylinder(radius=rb, height=2 * hl, sections=_SECTIONS)
    bar.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    ends = []
    for sx in (-hl, hl):
        s = trimesh.creation.icosphere(subdivisions=_ICO, radius=re)
        s.apply_translation([sx, 0, 0])
        ends.append(s)
    parts = [
        primitive("cylinder", (rb, hl), (0, 0, 0), q),
        primitive("sphere", (re,), (-hl, 0, 0)),
        primitive("sphere", (re,), (hl, 0, 0)),
    ]
    return _union([bar] + ends), parts


def _bowl(rng, max_v):
    r = 0.5
    thick = rng.uniform(0.06, 0.12)
    cut = rng.uniform(-0.1, 0.1)  # rim height relative to the sphere centre
    outer = trimesh.creation.icosphere(subdivisions=_ICO, radius=r)
    inner = trimesh.creation.icosphere(subdivisions=_ICO, radius=r - thick)
    top = _box_mesh([2.2 * r, 2.2 * r, 2.2 * r], [0, 0, cut + 1.1 * r])
    mesh = trimesh.boolean.difference([outer, inner, top], engine="manifold")
    # Convex by construction: the hull of each shell patch (a bottom cap and azimuth sectors
    # of the wall). CoACD on a thin spherical shell takes tens of seconds for similar parts.
    rim = np.arccos(np.clip(-cut / r, -1, 1))  # polar angle of the rim, from the bottom pole
    cap = np.deg2rad(28.0)

    def shell(pol, azi):
        pol, azi = np.meshgrid(pol, azi)
        d = np.stack([np.sin(pol) * np.cos(azi), np.sin(pol) * np.sin(azi), -np.cos(pol)], -1)
        d = d.reshape(-1, 3)
        # The rim is cut flat at z = cut on both spheres.
        pts = np.concatenate([d * r, d * (r - thick)])
        pts[:, 2] = np.minimum(pts[:, 2], cut)
        return pts

    k = 8
    parts = [
        mesh_part(hull_vertices(shell(np.linspace(0, cap, 3), np.linspace(0, 2 * np.pi, 9)), max_v))
    ]
    for j in range(k):
        a0, a1 = 2 * np.pi * j / k, 2 * np.pi * (j + 1) / k
        pts = shell(np.linspace(cap, rim, 4), np.linspace(a0, a1, 4))
        parts.append(mesh_part(hull_vertices(pts, max_v)))
    return mesh, parts


def decompose(
    mesh: trimesh.Trimesh, max_vertices: int, max_parts: int, seed: int, threshold: float = 0.05
) -> list[CollisionPart]:
    """Convex decomposition by CoACD into <= max_parts mesh parts of <= max_vertices each."""
    try:
        import coacd
    except ImportError as e:  # pragma: no cover - coacd is a declared dependency
        raise ImportError("convex decomposition needs `pip install coacd==1.0.14`") from e
    coacd.set_log_level("error")
    hulls = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)),
        threshold=threshold,
        max_convex_hull=max_parts,
        seed=seed,
        decimate=True,
        max_ch_vertex=max_vertices,
    )
    parts = []
    for v, _ in hulls:
        try:
            parts.append(mesh_part(hull_vertices(np.asarray(v, float), max_vertices)))
        except Exception:  # a degenerate sliver hull carries no collision volume
            continue
    return parts


BUILDERS: dict[str, Builder] = {
    "box": _box,
    "cylinder": _cylinder,
    "capsule": _capsule,
    "sphere": _sphere,
    "ellipsoid": _ellipsoid,
    "hull": _hull,
    "lshape": _lshape,
    "tshape": _tshape,
    "mug": _mug,
    "dumbbell": _dumbbell,
    "bowl": _bowl,
}
