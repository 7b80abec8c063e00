"""Fit a body's collision geometry with spheres that bulge at most `tol` beyond it.

The sphere model of `collision.PANDA_SPHERES` over-approximates each body's collision hull.
Its first fit (k-means clusters of surface samples, each covered by one sphere) bulges up to
3 cm beyond the hand: the 6 hand spheres make a 6.3 cm thick hand 10 cm thick and reach
2.4 cm below it, towards the finger tips. A planner that reaches into clutter then sees
collisions that are not there. This fitter bounds the bulge instead of the count:

1. sample the convex hull of the body's collision geoms (vertices + area-weighted surface
   points);
2. candidate centres lie on a grid inside the hull; a candidate at depth d (distance to the
   hull's surface) may take radius d + tol, so it bulges at most `tol` past the hull;
3. greedily take the candidate covering the most uncovered samples until all are covered,
   then shrink each sphere to the farthest sample it covers (+0.5 mm).

Every sample lies in some sphere, as in the first fit, and no sphere reaches more than
`tol` (+0.5 mm) beyond the hull. `python -m genjax.planning.sphere_fit` prints the tables
of the hand and finger (`collision.FINE_SPHERES`) from menagerie's `panda.xml`.
"""

from __future__ import annotations

import argparse
import os

import mujoco
import numpy as np

PAD = 0.0005  #: added to every fitted radius (m)


def collision_points(model: mujoco.MjModel, body: str) -> np.ndarray:
    """Vertices [N, 3] (body frame, m) of `body`'s collision geoms: mesh vertices and box
    corners (geoms with a nonzero contype or conaffinity)."""
    b = model.body(body).id
    pts = []
    for g in range(model.ngeom):
        if model.geom_bodyid[g] != b or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, model.geom_quat[g])
        rot = rot.reshape(3, 3)
        kind = model.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_MESH:
            mid = model.geom_dataid[g]
            adr, num = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
            local = model.mesh_vert[adr : adr + num]
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            signs = np.array(np.meshgrid(*[[-1, 1]] * 3, indexing="ij")).reshape(3, -1).T
            local = signs * model.geom_size[g]
        else:
            raise ValueError(f"{body}: geom {g} has unsupported collision type {kind}")
        pts.append(local @ rot.T + model.geom_pos[g])
    if not pts:
        raise ValueError(f"{body}: no collision geoms")
    return np.concatenate(pts)


def fit_spheres(
    points: np.ndarray, tol: float, grid: float = 0.003, samples: int = 6000, seed: int = 0
) -> np.ndarray:
    """Spheres (x, y, z, r) [K, 4] covering the convex hull of `points` [N, 3], each at most
    `tol` (+PAD) beyond it; see the module docstring."""
    import trimesh
    from scipy.spatial import cKDTree

    hull = trimesh.convex.convex_hull(np.asarray(points, np.float64))
    surface, _ = trimesh.sample.sample_surface(hull, samples, seed=seed)
    pts = np.concatenate([hull.vertices, surface])
    lo, hi = hull.bounds
    ticks = [np.arange(lo[i], hi[i] + grid, grid) for i in range(3)]
    cand = np.stack(np.meshgrid(*ticks, indexing="ij"), -1).reshape(-1, 3)
    depth = trimesh.proximity.signed_distance(hull, cand)  # > 0 inside
    keep = depth > 0.5 * grid
    cand, radius = cand[keep], depth[keep] + tol
    covers = cKDTree(pts).query_ball_point(cand, radius)
    sets = [np.asarray(c, int) for c in covers]
    uncovered = np.ones(len(pts), bool)
    chosen = []
    while uncovered.any():
        gain = np.array([uncovered[s].sum() for s in sets])
        j = int(np.argmax(gain))
        if gain[j] == 0:  # cannot happen for tol > 0 (every sample is near some centre)
            raise ValueError(f"fit_spheres: {uncovered.sum()} samples left uncovered")
        chosen.append(j)
        uncovered[sets[j]] = False
    # each sample to the nearest chosen sphere that covers it; shrink to what it covers
    centres = cand[chosen]
    dist = np.linalg.norm(pts[:, None] - centres[None], axis=-1)
    dist_ok = np.where(dist <= radius[chosen][None] + 1e-12, dist, np.inf)
    owner = np.argmin(dist_ok, 1)
    out = []
    for k, c in enumerate(centres):
        mine = dist[owner == k, k]
        if len(mine):
            out.append((*c, float(mine.max()) + PAD))
    return np.array(out)


def bulge(points: np.ndarray, spheres: np.ndarray, n: int = 400, seed: int = 0) -> float:
    """The farthest any sphere's surface reaches outside the convex hull of `points` (m),
    from `n` random directions per sphere."""
    import trimesh

    hull = trimesh.convex.convex_hull(np.asarray(points, np.float64))
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    q = (spheres[:, None, :3] + spheres[:, None, 3:] * u[None]).reshape(-1, 3)
    return float(-trimesh.proximity.signed_distance(hull, q).min())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--xml", default=None, help="panda.xml (default: $MENAGERIE_ROOT's)")
    p.add_argument("--tol", default="hand=0.012,left_finger=0.008", help="BODY=TOL,...")
    a = p.parse_args(argv)
    xml = a.xml or os.path.join(os.environ["MENAGERIE_ROOT"], "franka_emika_panda", "panda.xml")
    model = mujoco.MjModel.from_xml_path(xml)
    for item in a.tol.split(","):
        body, tol = item.split("=")
        pts = collision_points(model, body)
        s = fit_spheres(pts, float(tol))
        print(f"# {body}: {len(s)} spheres, tol {tol}, bulge {bulge(pts, s):.4f} m")
        for x, y, z, r in s:
            print(f"        ({x:+.4f}, {y:+.4f}, {z:+.4f}, {r:.4f}),")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
