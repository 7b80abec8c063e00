"""Neural MP data engine: sphere collision model, OMPL expert, smoothing, reversal/relabel."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from genjax.planning import (
    ACC_LIMITS,
    VEL_LIMITS,
    CheckerConfig,
    CollisionChecker,
    ExpertConfig,
    Obstacles,
    Trajectory,
    plan,
    relabel,
    reverse,
    smooth_path,
    sphere_box_distance,
    with_reversed,
)
from tests.conftest import HAVE_MENAGERIE

needs_menagerie = pytest.mark.skipif(
    not HAVE_MENAGERIE, reason="sphere model is fitted to the menagerie Panda"
)

QA = np.array([-0.8, 0.5, 0.0, -1.8, 0.0, 2.3, 0.785])
QB = np.array([0.8, 0.5, 0.0, -1.8, 0.0, 2.3, 0.785])
#: A wall between QA and QB, plus a ceiling so the arm cannot simply pass over it.
WALL = Obstacles.make(
    boxes=[
        ((0.55, 0.0, 0.35), (1, 0, 0, 0), (0.02, 0.12, 0.35)),
        ((0.5, 0.0, 0.9), (1, 0, 0, 0), (0.5, 0.8, 0.02)),
    ]
)


def test_sphere_box_distance_golden():
    c = jnp.array([[0.0, 0.0, 2.0], [3.0, 2.0, 0.0], [0.0, 0.0, 0.0], [1.5, 0.0, 0.0]])
    r = jnp.array([0.5, 1.0, 0.25, 0.1])
    half = jnp.array([[1.0, 1.0, 1.0]])
    d = np.asarray(sphere_box_distance(c, r, jnp.zeros((1, 3)), jnp.array([[1.0, 0, 0, 0]]), half))[
        :, 0
    ]
    # face: 2 - 1 - 0.5 = 0.5; edge: |(3,2)-(1,1)| - 1 = sqrt(5) - 1; centre inside: -1 - 0.25;
    # 0.5 outside the x face: 0.5 - 0.1 = 0.4.
    np.testing.assert_allclose(d, [0.5, np.sqrt(5) - 1, -1.25, 0.4], atol=1e-6)
    # Box turned 45 deg about z: its corner is at x = sqrt(2); sphere at x=2, r=0.1:
    # 2 - sqrt(2) - 0.1.
    q45 = jnp.array([[np.cos(np.pi / 8), 0, 0, np.sin(np.pi / 8)]])
    d = sphere_box_distance(
        jnp.array([[2.0, 0, 0]]), jnp.array([0.1]), jnp.zeros((1, 3)), q45, half
    )
    np.testing.assert_allclose(np.asarray(d)[0, 0], 2 - np.sqrt(2) - 0.1, atol=1e-6)


def _mujoco_scene(boxes):
    spec = mujoco.MjSpec.from_file(
        os.path.join(os.environ["MENAGERIE_ROOT"], "franka_emika_panda", "panda.xml")
    )
    for i, (p, q, h) in enumerate(boxes):
        spec.worldbody.add_geom(
            name=f"obs{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=p,
            quat=q,
            size=h,
            contype=1,
            conaffinity=1,
            margin=0.0,
        )
    m = spec.compile()
    return m, mujoco.MjData(m), {m.geom(f"obs{i}").id for i in range(len(boxes))}


def _mujoco_penetrates(m, d, obs_ids, q, link0_body) -> bool:
    d.qpos[:] = 0
    d.qpos[:7] = q
    d.qpos[7:9] = 0.04
    mujoco.mj_forward(m, d)
    for c in d.contact[: d.ncon]:
        g1, g2 = int(c.geom1), int(c.geom2)
        if (g1 in obs_ids) == (g2 in obs_ids):
            continue
        robot = g2 if g1 in obs_ids else g1
        if m.geom_bodyid[robot] != link0_body and c.dist < 0:
            return True
    return False


@needs_menagerie
@pytest.mark.parametrize("fine_hand", [False, True])
def test_checker_conservative_vs_mujoco_mesh_panda(fine_hand):
    boxes = [
        ((0.45, 0.0, 0.4), (1, 0, 0, 0), (0.05, 0.3, 0.3)),
        ((0.3, 0.35, 0.55), (0.9238795, 0.3826834, 0, 0), (0.12, 0.02, 0.2)),
        ((0.0, -0.45, 0.3), (0.9659258, 0, 0, 0.258819), (0.2, 0.05, 0.3)),
    ]
    checker = CollisionChecker(Obstacles.make(boxes=boxes), CheckerConfig(fine_hand=fine_hand))
    m, d, obs_ids = _mujoco_scene(boxes)
    rng = np.random.default_rng(0)
    qs = rng.uniform(checker.lower, checker.upper, (1500, 7))
    dist = checker.distance(qs)
    link0 = m.body("link0").id
    hits = np.array([_mujoco_penetrates(m, d, obs_ids, q, link0) for q in qs])
    assert hits.sum() > 50  # the scene is busy enough to test anything
    # Conservative even without the 1 cm margin: MuJoCo penetration => spheres overlap.
    assert np.all(dist[hits] < 0.0), f"{np.sum(dist[hits] >= 0)} false free configs"


def test_fit_spheres_covers_a_box_within_its_tolerance():
    """The bounded-bulge fitter on a 6 x 4 x 2 cm box: every fresh surface sample (not the
    fit's own) within 1 mm of some sphere, no sphere more than tol + pad beyond the box, and
    a tighter tolerance needs more spheres."""
    import trimesh

    from genjax.planning.sphere_fit import PAD, bulge, fit_spheres

    half = np.array([0.03, 0.02, 0.01])
    corners = np.array(np.meshgrid(*[[-1, 1]] * 3, indexing="ij")).reshape(3, -1).T * half
    counts = []
    for tol in (0.008, 0.004):
        s = fit_spheres(corners, tol)
        box = trimesh.convex.convex_hull(corners)
        fresh = trimesh.sample.sample_surface(box, 2000, seed=3)[0]
        gap = (np.linalg.norm(fresh[:, None] - s[None, :, :3], axis=-1) - s[:, 3]).min(1)
        assert gap.max() < 1e-3
        assert bulge(corners, s) <= tol + PAD + 1e-6
        counts.append(len(s))
    assert counts[1] > counts[0] > 1


@needs_menagerie
def test_fine_hand_spheres_cover_the_meshes_and_bulge_less():
    """FINE_SPHERES cover fresh samples of the hand's and finger's collision hulls (not the
    fit's own) and reach at most their fitted tolerance beyond them; the first model's
    hand bulges 3.2 cm. Small obstacles 2 cm off the hand are collisions for the first
    model and free, beyond the 1 cm margin, for the fine one."""
    import trimesh

    from genjax.planning.collision import FINE_SPHERES, PANDA_SPHERES
    from genjax.planning.sphere_fit import bulge, collision_points

    xml = os.path.join(os.environ["MENAGERIE_ROOT"], "franka_emika_panda", "panda.xml")
    m = mujoco.MjModel.from_xml_path(xml)
    for body, key, tol in (("hand", "hand", 0.0125), ("left_finger", "finger", 0.0085)):
        pts = collision_points(m, body)
        fine = np.array(FINE_SPHERES[key])
        hull = trimesh.convex.convex_hull(pts)
        fresh = np.concatenate(
            [hull.vertices, trimesh.sample.sample_surface(hull, 3000, seed=7)[0]]
        )
        gap = (np.linalg.norm(fresh[:, None] - fine[None, :, :3], axis=-1) - fine[:, 3]).min(1)
        assert gap.max() < 1e-3, f"{body}: a hull point {gap.max():.4f} m outside every sphere"
        assert bulge(pts, fine) <= tol + 1e-4
        assert bulge(pts, np.array(PANDA_SPHERES[key])) > tol + 0.004
    q = np.array([0.0, 0.2, 0.0, -2.0, 0.0, 2.2, 0.785])
    d = mujoco.MjData(m)
    d.qpos[:7] = q
    mujoco.mj_kinematics(m, d)
    hand = m.body("hand").id
    # 4 mm obstacles (hand frame): 2.1 cm beyond the hand's end (its mesh ends at y = 0.104),
    # and between the open fingers 2 cm below the hand (its mesh ends at z = 0.066)
    for local, fine_d in (((0.0, 0.125, 0.03), 0.0139), ((0.0, 0.0, 0.09), 0.0105)):
        at = d.xpos[hand] + d.xmat[hand].reshape(3, 3) @ np.array(local)
        obs = Obstacles.make(spheres=[(at, 0.004)])
        coarse = CollisionChecker(obs).distance(q[None])[0]
        fine = CollisionChecker(obs, CheckerConfig(fine_hand=True)).distance(q[None])[0]
        assert coarse < 0.01 < fine  # the 1 cm margin: a collision only for the first model
        np.testing.assert_allclose(fine, fine_d, atol=5e-4)


def test_motion_validator_catches_thin_obstacle():
    # Two free configurations whose straight joint-space segment sweeps the hand through
    # a 4 mm plate between them.
    checker = CollisionChecker(
        Obstacles.make(boxes=[((0.55, 0.0, 0.35), (1, 0, 0, 0), (0.002, 0.12, 0.35))])
    )
    assert checker.check(np.stack([QA, QB])).all()
    assert not checker.check_motion(QA, QB)
    mid = 0.5 * (QA + QB)
    assert not checker.check(mid[None])[0]


def test_ompl_plans_around_wall():
    checker = CollisionChecker(WALL)
    assert checker.check(np.stack([QA, QB])).all() and not checker.check_motion(QA, QB)
    res = plan(
        checker,
        QA,
        QB,
        # a generous limit: it stops at the first solution; wall-clock is not asserted here
        # (a loaded CI box took 6.4 s; planning speed is measured in benchmarks/)
        ExpertConfig(planner="RRTConnect", time_limit=30.0, stop_at_first_solution=True),
    )
    assert res.exact and not res.relabelled, res.status
    np.testing.assert_array_equal(res.path[0], QA)
    np.testing.assert_array_equal(res.path[-1], QB)
    assert checker.check_path(res.path, resolution=0.005)
    assert res.collision_checks > 0
    sm = smooth_path(res.path, checker)
    assert sm.waypoints.shape == (50, 7)


def test_approximate_plan_is_relabelled():
    # RRT with a 1000-check budget (deterministic, unlike a wall-clock one) does not reach QB
    # around the wall: the closest reached state becomes the goal.
    checker = CollisionChecker(WALL)
    cfg = ExpertConfig(planner="RRT", time_limit=60.0, max_checks=1000, simplify=False, seed=1)
    res = plan(checker, QA, QB, cfg)
    assert not res.exact and res.relabelled and res.path is not None, res.status
    np.testing.assert_array_equal(res.goal, res.path[-1])
    np.testing.assert_array_equal(res.path[0], QA)
    assert np.abs(res.goal - QB).max() > 1e-3
    assert checker.check_path(res.path)


def _check_smooth(sm, path):
    assert sm.ok, sm.reason
    assert sm.waypoints.shape == (50, 7) and sm.times.shape == (50,)
    np.testing.assert_array_equal(sm.waypoints[0], path[0])
    np.testing.assert_array_equal(sm.waypoints[-1], path[-1])
    assert np.abs(np.diff(sm.waypoints, axis=0)).max() <= 0.1
    # Velocity/acceleration of the spline at a fine sampling, from finite differences.
    from scipy.interpolate import CubicSpline

    p = np.asarray(path, float)
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    spline = CubicSpline(s / s[-1], p, bc_type="clamped", axis=0)
    t = np.linspace(0, sm.duration, 5001)
    q = spline(t / sm.duration)
    dt = t[1] - t[0]
    v = np.diff(q, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    assert np.all(np.abs(v).max(0) <= VEL_LIMITS * 1.001)
    assert np.all(np.abs(a).max(0) <= ACC_LIMITS * 1.001)
    assert np.allclose(np.diff(sm.times), sm.duration / 49)


def test_smoothing_golden():
    # Straight line of 1 rad on joint 1: clamped cubic q = 3u^2 - 2u^3 has peak dq/du 1.5 at
    # u = 1/2 and peak |d2q/du2| 6 at the ends: T = max(1.5/2.175, sqrt(6/15)) = 0.6897 s,
    # padded 1% -> 0.6966 s.
    path = np.zeros((2, 7))
    path[1, 0] = 1.0
    sm = smooth_path(path)
    _check_smooth(sm, path)
    np.testing.assert_allclose(sm.duration, 1.01 * max(1.5 / 2.175, np.sqrt(6 / 15)), rtol=1e-3)
    # A bent multi-joint path.
    path = np.array(
        [
            [0, 0, 0, -1.5, 0, 1.5, 0.7],
            [0.6, 0.3, -0.2, -1.8, 0.3, 1.9, 0.2],
            [1.2, -0.1, 0.3, -2.2, -0.2, 2.4, -0.5],
        ]
    )
    _check_smooth(smooth_path(path), path)


def test_smoothing_rejects_long_and_colliding_paths():
    path = np.zeros((2, 7))
    path[1, 0] = 5.5  # 50 waypoints cannot cover 5.5 rad in 0.1 rad steps
    assert not smooth_path(path).ok
    checker = CollisionChecker(
        Obstacles.make(boxes=[((0.55, 0.0, 0.35), (1, 0, 0, 0), (0.002, 0.12, 0.35))])
    )
    sm = smooth_path(np.stack([QA, QB]), checker)
    assert not sm.ok and "collides" in sm.reason


def test_reverse_and_relabel():
    wps = np.arange(21, dtype=float).reshape(3, 7)
    t = Trajectory(start=wps[0], goal=wps[-1] + 1.0, waypoints=wps)
    r = relabel(t)
    assert r.relabelled
    np.testing.assert_array_equal(r.goal, wps[-1])
    assert not relabel(r).relabelled or r.relabelled  # idempotent goal
    np.testing.assert_array_equal(relabel(r).goal, r.goal)
    b = reverse(r)
    np.testing.assert_array_equal(b.start, r.goal)
    np.testing.assert_array_equal(b.goal, r.start)
    np.testing.assert_array_equal(b.waypoints, wps[::-1])
    assert b.reversed and not reverse(b).reversed
    np.testing.assert_array_equal(reverse(b).waypoints, wps)
    both = with_reversed([t])
    assert len(both) == 2 and not both[0].reversed and both[1].reversed
    np.testing.assert_array_equal(both[1].start, both[0].goal)


def test_culled_checker_equals_all_pairs_and_reach_balls_hold():
    from genjax.planning.collision import _rounded_box_params, _rounded_box_sdf_np, reach_balls

    rng = np.random.default_rng(1)
    boxes = [
        (rng.uniform([-0.9, -0.9, 0.0], [0.9, 0.9, 1.0]), (1, 0, 0, 0), rng.uniform(0.02, 0.2, 3))
        for _ in range(40)
    ]
    spheres = [(rng.uniform([-0.9, -0.9, 0.0], [0.9, 0.9, 1.0]), 0.05) for _ in range(10)]
    obs = Obstacles.make(boxes=boxes, spheres=spheres)
    checker = CollisionChecker(obs)
    assert checker.n_pairs < checker.n_pairs_all  # something was culled
    qs = rng.uniform(checker.lower, checker.upper, (400, 7)).astype(np.float32)
    centres = np.asarray(jax.jit(jax.vmap(checker.sphere_centres))(jnp.asarray(qs)))
    ball_c, ball_r = reach_balls(checker.kin, checker.sphere_body, checker.sphere_local)
    assert np.all(np.linalg.norm(centres - ball_c, axis=-1) <= ball_r)
    # Brute force over all sphere-obstacle pairs (host numpy): same verdict everywhere, same
    # distance wherever it is within the margin.
    c, r, h, rn = _rounded_box_params(obs)
    ref = np.array(
        [
            (_rounded_box_sdf_np(cs, c, r, h, rn) - checker.sphere_local[:, 3:4]).min()
            for cs in centres
        ]
    )
    d = checker.distance(qs)
    assert 50 < (ref <= checker.cfg.margin).sum() < 350
    np.testing.assert_array_equal(d > checker.cfg.margin, ref > checker.cfg.margin)
    close = ref <= checker.cfg.margin
    np.testing.assert_allclose(d[close], ref[close], atol=1e-5)


def test_cloud_tree_matches_the_kernel():
    """A voxelised cloud (many spheres of one radius) answered by the host k-d tree gives the
    kernel's verdict on every configuration and its distance wherever that is within the
    margin, with boxes beside the cloud and a held box on the hand; spheres of mixed radii
    stay on the kernel."""
    from genjax.planning import CheckerConfig

    rng = np.random.default_rng(3)
    cloud = [(rng.uniform([0.2, -0.5, 0.0], [0.8, 0.5, 0.6]), 0.0217) for _ in range(600)]
    boxes = [((0.5, 0.0, -0.02), (1, 0, 0, 0), (0.6, 0.8, 0.02))]
    held = {"held_box": ((0.0, 0.0, 0.1), (1, 0, 0, 0), (0.03, 0.03, 0.05))}
    qs = rng.uniform(QA - 1.0, QA + 1.0, (300, 7)).astype(np.float32)
    for obs, kw in ((Obstacles.make(spheres=cloud), {}), (Obstacles.make(boxes, cloud), held)):
        tree = CollisionChecker(obs, **kw)
        kern = CollisionChecker(obs, CheckerConfig(cloud_tree_min=0), **kw)
        assert tree._tree is not None and kern._tree is None
        a, b = tree.distance(qs), kern.distance(qs)
        close = b <= kern.cfg.margin
        assert 30 < close.sum() < 270  # both verdicts occur
        np.testing.assert_array_equal(tree.check(qs), kern.check(qs))
        np.testing.assert_allclose(a[close], b[close], atol=1e-5)
        assert np.all(a[~close] > kern.cfg.margin)
    mixed = Obstacles.make(spheres=cloud[:-1] + [(cloud[-1][0], 0.05)])
    assert CollisionChecker(mixed)._tree is None


def test_check_budget_makes_plans_reproducible():
    checker = CollisionChecker(WALL)
    cfg = ExpertConfig(
        planner="BITstar", time_limit=120.0, max_checks=3000, simplify_checks=500, seed=1
    )
    a = plan(checker, QA, QB, cfg)
    b = plan(CollisionChecker(WALL), QA, QB, cfg)
    assert a.path is not None and "time cap" not in a.status
    np.testing.assert_array_equal(a.path, b.path)
    assert a.collision_checks == b.collision_checks
    assert a.collision_checks >= 3000  # the budget was used (plus simplification and execution)
