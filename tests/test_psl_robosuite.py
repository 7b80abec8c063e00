"""PSL in robosuite (`genjax.deploy.plan.robosuite_scene` + the robosuite peer's PSL ops).

Default tests need no peer venv: the PSL wire messages, plan-label -> robosuite-body mapping,
the base-frame transform and our kinematics against numbers recorded from robosuite 1.5.2,
bin quadrants, the in-region condition, the segmenter and the pose-noise draw. Slow tests
run a real robosuite peer (skipped with the install command when its venv is absent)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from envs_mjx.core import stages as S
from genjax.deploy import peers
from genjax.deploy.peers import protocol
from genjax.deploy.plan import perception as P
from genjax.deploy.plan import robosuite_scene as R
from genjax.deploy.plan.llm import plan_task
from genjax.deploy.plan.pipeline import pose_noise


def test_psl_obs_message_round_trip():
    header = {"ok": True, "q": [0.0, 0.2, 0.0, -2.6, 0.0, 2.9, 0.8], "gripper_q": [0.02, -0.02],
              "success": False, "true_pos": {"Can_main": [0.1, -0.2, 0.86]}}  # fmt: skip
    arrays = {
        "agentview_depth": np.linspace(0.5, 2.0, 12, dtype=np.float32).reshape(3, 4),
        "agentview_body": np.array([[-1, 0, 5, 7]] * 3, np.int32),
        "agentview_k": np.array([[154.5, 0, 63.5], [0, 154.5, 63.5], [0, 0, 1.0]]),
        "agentview_ext": np.eye(4),
    }
    buf = io.BytesIO()
    protocol.write_message(buf, header, arrays)
    buf.seek(0)
    h, out = protocol.read_message(buf)
    assert h == header
    for k, v in arrays.items():
        assert out[k].dtype == v.dtype and out[k].shape == v.shape
        np.testing.assert_array_equal(out[k], v)
    track = io.BytesIO()
    protocol.write_message(track, {"op": "psl_track", "resolution": 0.04, "gripper": -1.0},
                           {"path": np.zeros((5, 7))})  # fmt: skip
    track.seek(0)
    h, out = protocol.read_message(track)
    assert h["op"] == "psl_track" and out["path"].shape == (5, 7)


def test_task_mapping_and_plans_keep_every_step():
    pp = R.TASKS["PickPlaceCan"]
    assert pp.objects == {"can": ("Can_main",), "bin 1": ("bin2",)}
    assert pp.regions == {"bin 1": ("bin2", (1, 1))}
    assert R.TASKS["PickPlaceBread"].objects["bread slice"] == ("Bread_main",)
    assert R.TASKS["NutAssemblyRound"].objects == {"silver nut": ("RoundNut_main",),
                                                   "silver peg": ("peg2",)}  # fmt: skip
    for name, t in R.TASKS.items():
        plan = plan_task(t.plan, tuple(t.objects), backend="cached")
        assert plan.pruned == () and len(plan.steps) >= 1, name
    assert [s.target for s in plan_task("RS-PickPlaceMilk", tuple(R.TASKS["PickPlaceMilk"].objects)).steps] == ["milk", "bin 2"]  # fmt: skip


def test_pickplace_quadrants_match_robosuite_target_placements():
    # robosuite 1.5.2 PickPlace (recorded from the peer's psl_scene): bin2 centre (0.1, 0.28),
    # target_bin_placements per object id (milk, bread, cereal, can)
    centre = np.array([0.1, 0.28])
    placements = np.array([[0.0025, 0.1575], [0.1975, 0.1575], [0.0025, 0.4025], [0.1975, 0.4025]])
    for i, p in enumerate(placements):
        assert R.pickplace_quadrant(i) == tuple(np.sign(p - centre).astype(int))


def test_base_transform_golden():
    w2b = R.base_transform([-0.56, 0.0, 0.912], np.eye(3))
    # robosuite Lift: table top (z = 0.8) under the cube at the world origin
    np.testing.assert_allclose(R.to_base(w2b, [0.0, 0.0, 0.8]), [0.56, 0.0, -0.112], atol=1e-12)
    rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # base turned 90 deg
    w2b = R.base_transform([1.0, 2.0, 0.0], rz)
    # world (1, 3, 0) is 1 m along world +y from the base = the base's +x
    p, rot = R.to_base(w2b, [1.0, 3.0, 0.0], rz)
    np.testing.assert_allclose(p, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(rot, np.eye(3), atol=1e-12)


def test_our_kinematics_reproduce_robosuite_grip_site():
    import dataclasses

    from genjax.planning.collision import default_kinematics

    kin = dataclasses.replace(default_kinematics(), tcp_pos=np.array(R.ROBOSUITE_TCP_IN_HAND))
    q = np.array([0.1, 0.3, -0.2, -2.0, 0.1, 2.0, 0.5], np.float32)
    p, rot = kin.fk(q)
    # robosuite 1.5.2 Panda at q: grip site in the base frame, robot0_right_hand rotation
    np.testing.assert_allclose(np.asarray(p), [0.53709551, -0.04219326, 0.19870813], atol=1.5e-3)
    hand = [[0.9521, 0.1165, -0.2828], [0.1389, -0.9884, 0.0607], [-0.2724, -0.097, -0.9573]]
    np.testing.assert_allclose(np.asarray(rot), hand, atol=2e-3)


def test_quadrant_box_and_in_region():
    # a 0.4 x 0.5 bin floor at z = 0 plus 0.1 m walls
    x, y = np.meshgrid(np.linspace(-0.2, 0.2, 21), np.linspace(-0.25, 0.25, 26))
    floor = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    wall = np.array([[0.2, yy, 0.1] for yy in np.linspace(-0.25, 0.25, 11)])
    pts = np.concatenate([floor, wall])
    lo, hi = R.quadrant_box(pts, (1, -1), margin=0.02)
    np.testing.assert_allclose(lo, [0.0, -0.23], atol=1e-9)
    np.testing.assert_allclose(hi, [0.18, 0.0], atol=1e-9)
    inside = pts[
        (pts[:, 0] >= lo[0]) & (pts[:, 0] <= hi[0]) & (pts[:, 1] >= lo[1]) & (pts[:, 1] <= hi[1])
    ]
    assert len(inside) == 10 * 12 and np.all(inside[:, 2] == 0)  # the outer wall is cut off
    cond = S.InRegionCondition()
    assert cond([0.09, -0.1, 0.015], inside)  # resting on the quadrant's floor
    assert not cond([0.09, 0.1, 0.015], inside)  # other quadrant
    assert not cond([0.09, -0.1, 0.04], inside)  # still above it (floor + 0.02)
    assert not cond([0.0, 0.0, 0.0], np.zeros((0, 3)))


def test_segmenter_robot_ghosts_and_regions():
    bodies = ["world", "table", "robot0_link0", "Can_main", "VisualCan_main", "bin2"]
    seg = R.RobosuiteSegmenter(bodies, [2], {"can": ("Can_main",), "bin 1": ("bin2",)}, clean=False)
    assert set(seg.ids["robot"].tolist()) == {-1, 2, 4}
    # 1 x 4 frame looking down from z = 1 with pixels over x = -1.5, -0.5, 0.5, 1.5
    k = np.array([[1.0, 0, 1.5], [0, 1.0, 0.0], [0, 0, 1.0]])
    ext = np.eye(4)
    ext[:3, :3] = np.diag([1.0, -1.0, -1.0])  # OpenCV camera looking along world -z
    ext[2, 3] = 1.0
    f = P.Frame(np.ones((1, 4)), k, ext, np.array([[5, 5, 3, -1]], np.int32))
    assert seg.segment(f, "can").tolist() == [[False, False, True, False]]
    seg.boxes["bin 1"] = (np.array([-2.0, -1.0]), np.array([-1.0, 1.0]))
    assert seg.segment(f, "bin 1").tolist() == [[True, False, False, False]]
    assert seg.segment(f, "robot").tolist() == [[False, False, False, True]]
    with pytest.raises(KeyError, match="labels"):
        R.RobosuiteSegmenter(bodies, [2], {"milk": ("Milk_main",)})


def test_pose_noise_statistics():
    assert pose_noise(3, 0, 0.0) is None
    draws = np.stack([pose_noise(s, st, 0.025) for s in range(1000) for st in range(2)])
    assert draws.shape == (2000, 3)
    assert np.all(np.abs(draws.mean(0)) < 0.003)  # 3 sigma of the mean: 0.025 * 3 / sqrt(2000)
    np.testing.assert_allclose(draws.std(0), 0.025, rtol=0.06)
    np.testing.assert_array_equal(pose_noise(5, 1, 0.1), pose_noise(5, 1, 0.1))
    assert not np.allclose(pose_noise(5, 0, 0.1), pose_noise(5, 1, 0.1))


def _need_peer():
    if not peers.venv_python("robosuite").exists():
        pytest.skip(f"robosuite venv absent at {peers.peers_root() / 'robosuite'}: "
                    "run `genjax peers install robosuite`")  # fmt: skip


@pytest.mark.slow
def test_peer_psl_obs_perceives_the_can():
    _need_peer()
    scene = R.RobosuiteScene("PickPlaceCan")
    try:
        scene.reset(1)
        frames = scene.frames()
        assert [f.depth.shape for f in frames] == [(128, 128)] * 3
        pts = P.object_cloud(frames, scene.segmenter, "can", scene.cloud)
        hdr, _ = scene.env.call("psl_obs", cameras=[], true_bodies=["Can_main"])
        true = R.to_base(scene.w2b, hdr["true_pos"]["Can_main"])
        assert len(pts) > 30
        assert np.linalg.norm(pts.mean(0) - true) < 0.03  # visible-surface mean vs centre
        assert "bin 1" in scene.segmenter.boxes
    finally:
        scene.close()


@pytest.mark.slow
def test_peer_reset_seed_fixes_the_placement_whatever_came_before():
    """Episode `seed` is reproducible on its own: robosuite 1.5 samples placements from the
    env's own generator, which `reset` re-seeds (it once followed the previous episode)."""
    _need_peer()
    scene = R.RobosuiteScene("PickPlaceCan")
    try:

        def can(seed):
            scene.reset(seed)
            hdr, _ = scene.env.call("psl_obs", cameras=[], true_bodies=["Can_main"])
            return np.asarray(hdr["true_pos"]["Can_main"])

        a, b, a_again = can(3), can(5), can(3)
        np.testing.assert_allclose(a_again, a, atol=1e-9)
        assert np.linalg.norm(a[:2] - b[:2]) > 1e-3
    finally:
        scene.close()


@pytest.mark.slow
def test_tracking_settles_a_long_wrist_turn():
    """robosuite's wrist (PD KP 50 under its 12 Nm limit) turns slower than the tracked path
    runs: a 2.5 rad turn of joint 7 is still > 0.2 rad short after the path and the 400
    settle steps; the tolerance-driven settle (`track_settle_tol`) ends it within 0.01 rad
    (NutAssembly's gold-nut pre-grasps were 3-5 cm off after such an unwinding)."""
    import dataclasses

    _need_peer()
    scene = R.RobosuiteScene("Lift")
    try:
        lags = []
        for settle_max in (0, scene.cfg.track_settle_max):
            scene.cfg = dataclasses.replace(scene.cfg, track_settle_max=settle_max)
            scene.reset(0)
            q0 = scene.q
            goal = q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -2.5])
            scene.track(np.stack([q0, goal]))
            lags.append(float(np.abs(scene.q - goal).max()))
        assert lags[0] > 0.2 and lags[1] <= scene.cfg.track_settle_tol + 1e-3, lags
    finally:
        scene.close()


@pytest.mark.slow
def test_psl_lift_episode_succeeds():
    _need_peer()
    out = R.run("Lift", episodes=1, seed=0)
    assert out["success_rate"] == 1.0 and out["avg_stages_completed"] == 1.0
    assert out["local_policy"].startswith("scripted")


def test_cli_rejects_unknown_task_and_unwired_skills(capsys):
    from genjax.deploy.plan.cli import main

    with pytest.raises(SystemExit):
        main(["--task", "robosuite:NoSuchTask"])
    assert "PickPlaceCan" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # refused before any peer starts
        main(["--task", "robosuite:Lift", "--skills", "/nonexistent/skills"])
    assert "scripted" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--task", "robosuite:Lift", "--camera-size", "8"])
    assert "--camera-size: 8 pixels" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--task", "robosuite:Lift", "--timeout", "0"])
    assert "--timeout 0: steps per stage" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--task", "robosuite:Lift", "--ik-fallback", "-0.1"])
    assert "--ik-fallback -0.1: must be >= 0" in capsys.readouterr().err


def test_stage_timeout_is_the_tasks_unless_given():
    """`genjax psl --timeout N` sets robosuite tasks' stage timeout too (it was ignored there);
    without it each task keeps its own (Door 80, Lift the default 25)."""
    lift, door = R.TASKS["Lift"], R.TASKS["Door"]
    assert R.stage_timeout(lift) == S.STAGE_TIMEOUT == 25
    assert R.stage_timeout(door) == door.stage_timeout == 80
    assert R.stage_timeout(lift, 70) == 70 and R.stage_timeout(door, 30) == 30


def test_run_renders_the_global_cameras_at_camera_size(monkeypatch):
    """`run(..., camera_size=N)` (`genjax psl --camera-size N`) builds the scene with N x N
    global camera images; 0 keeps `RobosuiteSceneConfig.image`; `ik_fallback` reaches the
    scene config too."""
    seen = []

    class Built(Exception):
        pass

    def fake_scene(task, seed=0, cfg=None, video=None):
        seen.append((cfg.image, cfg.ik_fallback))
        raise Built

    monkeypatch.setattr(R, "RobosuiteScene", fake_scene)
    for size in (256, 0):
        with pytest.raises(Built):
            R.run("Lift", episodes=1, camera_size=size)
    with pytest.raises(Built):  # `--ik-fallback M` reaches the scene's config
        R.run("Lift", episodes=1, ik_fallback=0.1)
    image = R.RobosuiteSceneConfig().image
    assert seen == [((256, 256), 0.0), (image, 0.0), (image, 0.1)]


# ------------------------------------------------------------------------ NutAssembly


def _round_nut_cloud(centre, yaw, table=-0.092, step=0.003):
    """Top face + rim of robosuite's round nut (round-nut.xml, 2 cm thick) lying on the table
    at `centre` (xy) turned by `yaw`: a 3 mm grid of the ring (r 0.031..0.054) and the handle
    box (x 0.035..0.085, |y| <= 0.0159), plus its outer side face down to the table."""
    g = np.arange(-0.09, 0.09, step)
    x, y = np.meshgrid(g, g)
    x, y = x.ravel(), y.ravel()
    r = np.hypot(x, y)
    keep = ((r >= 0.031) & (r <= 0.054)) | ((x >= 0.035) & (x <= 0.085) & (np.abs(y) <= 0.0159))
    top = np.stack([x[keep], y[keep], np.full(keep.sum(), table + 0.02)], 1)
    a = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    side = np.stack([0.054 * np.cos(a), 0.054 * np.sin(a), np.full(90, table + 0.003)], 1)
    pts = np.concatenate([top, side])
    c, s = np.cos(yaw), np.sin(yaw)
    pts[:, :2] = pts[:, :2] @ np.array([[c, s], [-s, c]]) + np.asarray(centre)
    return pts


@pytest.mark.parametrize("yaw", [0.3, 2.0, -2.6])
def test_nut_pose_recovers_centre_handle_and_direction(yaw):
    pts = _round_nut_cloud([0.45, -0.12], yaw)
    centre, d, h = R.nut_pose(pts, ring=0.054)
    np.testing.assert_allclose(centre[:2], [0.45, -0.12], atol=0.004)  # 3 mm grid
    assert centre[2] == pytest.approx(-0.072, abs=1e-9)  # the top face, not the rim below
    assert np.degrees(np.arccos(d[:2] @ [np.cos(yaw), np.sin(yaw)])) < 4.0
    # grasp point: the handle beyond the ring (0.054..0.085 -> its mean ~0.07 out)
    along = (h[:2] - centre[:2]) @ d[:2]
    assert 0.062 < along < 0.078 and h[2] == pytest.approx(-0.072)


def _square_nut_cloud(centre, yaw, table=-0.092, step=0.005, phase=(0.0, 0.0)):
    """Top face of robosuite's square nut (square-nut.xml) on the table at `centre` (xy)
    turned by `yaw`, on a `step` grid shifted by `phase`: the square ring (half-widths
    0.02275..0.04375) and the handle box (x 0.02875..0.07925, |y| <= 0.015875)."""
    g = np.arange(-0.09, 0.09, step)
    x, y = np.meshgrid(g + phase[0], g + phase[1])
    x, y = x.ravel(), y.ravel()
    r = np.maximum(np.abs(x), np.abs(y))
    keep = ((r >= 0.02275) & (r <= 0.04375)) | ((x >= 0.02875) & (x <= 0.07925)
                                                & (np.abs(y) <= 0.015875))  # fmt: skip
    pts = np.stack([x[keep], y[keep], np.full(keep.sum(), table + 0.02)], 1)
    c, s = np.cos(yaw), np.sin(yaw)
    pts[:, :2] = pts[:, :2] @ np.array([[c, s], [-s, c]]) + np.asarray(centre)
    return pts


@pytest.mark.parametrize("square", [True, False])
@pytest.mark.parametrize("yaw", [0.5, -2.2])
@pytest.mark.parametrize("hidden", [None, 0.0])
def test_fit_nut_pose_recovers_a_nut_seen_in_part(square, yaw, hidden):
    """The model fit finds centre, handle direction and grasp point within 3 degrees / 3 mm
    on a 5 mm cloud with 30 % of its points missing and, with `hidden`, the ring's far half
    (beyond `hidden` m behind the centre) unseen. With the square ring's far half hidden the
    moment estimate (`nut_pose`) is 119 degrees off (its centre drifts toward the handle).
    The traced robosuite failure (a fully seen gold nut, 52-155 degrees off) came from the
    cameras' uneven point density and is not reproduced by this even grid (there
    `nut_pose` is within 1 degree): that case is covered by the traced numbers in
    benchmarks/results/2026-12-24_psl_nutassembly_fit_cpu.json, not by this test."""
    rng = np.random.default_rng(3)
    centre = np.array([0.41, 0.12])
    if square:
        pts = _square_nut_cloud(centre, yaw, phase=(0.0017, -0.0021))
    else:
        pts = _round_nut_cloud(centre, yaw, step=0.005)
    pts = pts[rng.random(len(pts)) > 0.3]
    d_true = np.array([np.cos(yaw), np.sin(yaw)])
    if hidden is not None:
        pts = pts[(pts[:, :2] - centre) @ -d_true < hidden]
    c, d, h = R.fit_nut_pose(pts, square)
    assert np.degrees(np.arccos(np.clip(d[:2] @ d_true, -1, 1))) < 3.0
    np.testing.assert_allclose(c[:2], centre, atol=0.003)
    mid = (0.04375 + 0.07925) / 2 if square else (0.0537 + 0.085) / 2
    np.testing.assert_allclose(h[:2], centre + mid * d_true, atol=0.004)
    assert h[2] == pytest.approx(float(pts[:, 2].max()))
    if square and hidden is not None:  # where the moment estimate fails
        _, d_old, _ = R.nut_pose(pts, ring=0.044)
        assert np.degrees(np.arccos(np.clip(d_old[:2] @ d_true, -1, 1))) > 30.0


def test_a_nut_is_fitted_once_per_frames(monkeypatch):
    """`stage_rot` and `stage_shift` share one `fit_nut_pose` per stage-start frames
    (`RobosuiteScene._fit_nut`); new frames or another nut fit again."""
    calls = []
    monkeypatch.setattr(R, "fit_nut_pose", lambda pts, square: calls.append(square) or len(calls))
    sc = object.__new__(R.RobosuiteScene)
    sc.spec, sc._nut_fit = R.TASKS["NutAssembly"], None
    frames, pts = [object()], np.zeros((5, 3))
    assert sc._fit_nut(frames, "gold nut", pts) == sc._fit_nut(frames, "gold nut", pts) == 1
    assert calls == [True]  # the gold nut is the square one
    assert sc._fit_nut(frames, "silver nut", pts) == 2 and calls == [True, False]
    assert sc._fit_nut([object()], "silver nut", pts) == 3


def test_peg_top_uses_its_top_face():
    # a 3.2 cm square peg (peg1) seen mostly from the front: the side's points lean to +x
    side = np.stack(
        [np.full(40, 0.806), np.linspace(0.084, 0.116, 40), np.linspace(-0.09, 0.035, 40)], 1
    )
    g = np.linspace(-0.016, 0.016, 9)
    top = np.stack(
        [*(np.stack(np.meshgrid(g + 0.79, g + 0.1)).reshape(2, -1)), np.full(81, 0.038)], 1
    )
    pts = np.concatenate([side, top])
    xy, z = R.peg_top(pts)
    np.testing.assert_allclose(xy, [0.79, 0.1], atol=1e-3)  # 3 side points within 1 cm
    assert pts[:, 0].mean() - 0.79 > 0.005  # the plain mean leans 5 mm to the cameras
    assert z == pytest.approx(0.038)


def test_ring_mask_keeps_hole_and_pieces_and_mixed_pixels():
    m = np.zeros((9, 9), bool)
    m[1:8, 1:8] = True
    m[3:6, 3:6] = False  # the hole
    m[:, 4] = False  # the fingers cut the ring in two
    m[0, 8] = True  # a 1-pixel speck
    out = R.ring_mask(m)
    assert not out[4, 4] and out[2, 2] and out[2, 6] and not out[0, 8]
    assert out.sum() == m.sum() - 1
    depth = np.full((3, 3), 1.0)
    depth[1, 2] = 1.05  # 5 cm behind its masked neighbour: the table behind a held nut
    depth[0, 0] = 1.02  # 2 cm: a rim face, kept at a 3 cm jump
    mask = np.ones((3, 3), bool)
    assert R.mixed_pixels(depth, mask, 0.03).tolist() == [
        [False] * 3,
        [False, False, True],
        [False] * 3,
    ]


def test_handle_grasped_condition():
    hand_pos, hand_rot = np.array([0.5, 0.0, 0.1]), np.diag([1.0, -1.0, -1.0])  # z down
    # nut ring points 4-5 cm beside the pads (hand x), at the pads' height (hand z ~0.09)
    ring = np.array([[0.5 - 0.045, dy, 0.1 - 0.09] for dy in np.linspace(-0.03, 0.03, 7)])
    start = np.array([0.45, 0.0, -0.05])
    lifted = start + [0, 0, 0.04]
    assert R.handle_grasped(start, lifted, ring, hand_pos, hand_rot, opening=0.016)
    assert not R.handle_grasped(start, start + [0, 0, 0.02], ring, hand_pos, hand_rot, 0.016)
    assert not R.handle_grasped(start, lifted, ring, hand_pos, hand_rot, opening=0.001)
    assert not R.handle_grasped(start, lifted, ring + [0.2, 0, 0], hand_pos, hand_rot, 0.016)


def test_nut_policy_place_phases():
    pol = R.scripted_policy("NutAssemblyRound")
    assert isinstance(pol, R.NutPolicy)
    assert not isinstance(R.scripted_policy("Lift"), R.NutPolicy)
    pol.reset("place")
    obs = dict(nut_centre_held=np.array([0.78, -0.11, 0.08]), peg_xy=np.array([0.79, -0.1]),
               peg_top=0.038, tcp=np.zeros(3))  # fmt: skip
    d, g = pol(obs)
    assert g == 0.0 and pol.phase == "align" and d[0] > 0 and d[1] > 0 and d[2] == 0.0
    obs["nut_centre_held"] = np.array([0.79, -0.1, 0.075])
    d, g = pol(obs)  # aligned above the top: lower to 0.1 m below the peg's top, capped
    assert pol.phase == "lower" and g == 0.0
    d, g = pol(obs)
    np.testing.assert_allclose(d, [0.0, 0.0, -0.05], atol=1e-12)
    obs["nut_centre_held"] = np.array([0.79, -0.1, 0.038 - 0.1])
    pol(obs)
    assert pol.phase == "release"
    assert pol(obs)[1] == 0.04


def test_new_task_mappings():
    full = R.TASKS["NutAssembly"]
    assert full.env == "NutAssembly" and full.pegs == ("silver peg", "gold peg")
    steps = plan_task(full.plan, tuple(full.objects)).steps
    assert [(s.target, s.condition) for s in steps] == [
        ("silver nut", "grasp"), ("silver peg", "place"), ("gold nut", "grasp"), ("gold peg", "place")]  # fmt: skip
    assert full.nuts["gold nut"][2] and not full.nuts["silver nut"][2]  # square hole
    cb = R.TASKS["PickPlaceCanBread"]
    assert cb.env == "PickPlace" and cb.success_objects == ("Can", "Bread")
    assert cb.regions == {"bin 1": ("bin2", (1, 1)), "bin 4": ("bin2", (1, -1))}
    cm = R.TASKS["PickPlaceCerealMilk"]
    assert [s.target for s in plan_task(cm.plan, tuple(cm.objects)).steps] == ["cereal", "bin 3", "milk", "bin 2"]  # fmt: skip


@pytest.mark.slow
def test_psl_door_episode_opens_the_door():
    _need_peer()
    out = R.run("Door", episodes=1, seed=0)
    ep = out["episodes_detail"][0]
    assert out["success_rate"] == 1.0 and ep["stages_completed"] == 1
    assert 25 < ep["steps"][0] <= 80  # grasp + turn + pull: past the thesis' 25 steps


@pytest.mark.slow
def test_psl_nut_round_episode_succeeds():
    _need_peer()
    out = R.run("NutAssemblyRound", episodes=1, seed=0)
    assert out["success_rate"] == 1.0 and out["avg_stages_completed"] == 2.0


def test_place_turns_put_the_tcp_nearest_the_base():
    down = np.diag([1.0, -1.0, -1.0])
    off = np.array([0.065, 0.0, 0.0])  # nut centre 6.5 cm along the hand's x from the TCP
    peg = np.array([0.79, -0.1])
    # round hole: 45 deg turns; the centre's offset then points (nearly) away from the base
    # (turn 0: offset along +x, 7 deg from the peg's bearing) -> TCP (0.725, -0.1)
    (rot, tcp), (_, tcp2) = R.place_turns(down, off, off / 0.065, False, peg, 0.1)[:2]
    np.testing.assert_allclose(tcp, [0.725, -0.1, 0.1], atol=1e-12)
    np.testing.assert_allclose(rot, down, atol=1e-12)
    assert np.linalg.norm(tcp2[:2]) > np.linalg.norm(tcp[:2])  # -45 deg: (0.744, -0.054)
    # square hole, handle 0.3 rad off the peg's sides: turns -0.3 + k 90 deg, |turn| <= 135
    held = R.rot_z(0.3) @ down
    cands = R.place_turns(held, off, np.array([1.0, 0.0, 0.0]), True, peg, 0.1)
    assert len(cands) == 3
    rot, tcp = cands[0]
    np.testing.assert_allclose(rot, down, atol=1e-12)  # sides parallel again
    np.testing.assert_allclose(tcp, [0.725, -0.1, 0.1], atol=1e-12)
    for r, t in cands:  # every candidate carries the nut's centre over the peg
        np.testing.assert_allclose(t[:2] + (r @ off)[:2], peg, atol=1e-12)


def test_nut_policy_releases_on_stall_and_opens_around_the_peg():
    pol = R.scripted_policy("NutAssemblySquare")
    pol.reset("place")
    obs = dict(nut_centre_held=np.array([0.79, -0.1, 0.075]), peg_xy=np.array([0.79, -0.1]),
               peg_top=0.038, tcp=np.zeros(3))  # fmt: skip
    pol(obs)
    assert pol.phase == "lower"
    assert pol(obs)[1] == 0.0  # above the peg's top: still closed
    obs["nut_centre_held"] = np.array([0.79, -0.1, 0.0])  # 3.8 cm below the top: around it
    d, g = pol(obs)
    assert g == 0.04 and d[2] < 0 and pol.phase == "lower"  # opens while lowering
    obs["nut_centre_held"] = np.array([0.79, -0.1, -0.001])  # 1 mm: stalled above the goal
    pol(obs)
    assert pol.phase == "release"


def _door_clouds(yaw=0.0, step=0.005):
    """robosuite's door (door_lock.xml) seen as clouds, base frame, closed: panel in the
    plane y = -0.34 (normal +y towards the lever), latch axis at (0.544, ., 0.163), lever
    (0.15 x 0.03 x 0.04) 10 cm out from the panel along -x, its hub cylinder (r 0.025). The
    panel is turned by `yaw` about the hinge at x = 0.114 (opened)."""
    g = np.arange(0.0, 1.0, step)
    px, pz = np.meshgrid(0.15 + 0.44 * g, -0.1 + 0.58 * g)
    panel = np.stack([px.ravel(), np.full(px.size, -0.32), pz.ravel()], 1)
    lx, lz = np.meshgrid(0.394 + 0.15 * g[::4], 0.143 + 0.04 * g[::4])
    lever = np.concatenate([np.stack([lx.ravel(), np.full(lx.size, y), lz.ravel()], 1)
                            for y in (-0.27, -0.24)])  # fmt: skip
    a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    hub = np.concatenate([np.stack([0.544 + 0.025 * np.cos(a), np.full(24, y),
                                    0.163 + 0.025 * np.sin(a)], 1)
                          for y in np.linspace(-0.32, -0.23, 8)])  # fmt: skip
    latch = np.concatenate([lever, hub])
    hinge = np.array([0.114, -0.34, 0.0])
    rz = R.rot_z(yaw)
    return (latch - hinge) @ rz.T + hinge, (panel - hinge) @ rz.T + hinge


def test_door_pose_and_angle_golden():
    latch, panel = _door_clouds()
    d = R.door_pose(latch, panel)
    np.testing.assert_allclose(d["n"], [0.0, 1.0, 0.0], atol=1e-9)  # towards the lever
    np.testing.assert_allclose(d["u"], [-1.0, 0.0, 0.0], atol=1e-9)  # axis -> free end
    # axis: hub centre x (0.544), lever mid-plane y (-0.255), lever centre z (0.183 - 0.02)
    np.testing.assert_allclose(d["axis"], [0.544, -0.255, 0.163], atol=2e-3)
    np.testing.assert_allclose(d["hinge"][:2], [0.544 - 0.43, -0.255], atol=2e-3)
    assert R.door_angle(panel, d["n"]) == pytest.approx(0.0, abs=1e-6)
    _, opened = _door_clouds(yaw=0.35)
    assert R.door_angle(opened, d["n"]) == pytest.approx(0.35, abs=1e-6)


@pytest.mark.parametrize("sense", [1.0, -1.0])
def test_door_policy_turns_the_latch_then_pulls_along_the_normal(sense):
    # sense 1: the lever's free end down (as robosuite's demos); -1: up (its latch joint
    # turns either way), for a wrist that cannot roll the other way
    latch, panel = _door_clouds()
    door = R.door_pose(latch, panel)
    pol = R.scripted_policy("Door")
    assert isinstance(pol, R.DoorPolicy)
    pol.reset("grasp")
    rot0 = np.array([[-1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # hand z = -n, y up
    # pre-grasp 8 cm out in front of the lever, 1 cm off in z: aligns, then goes in along -n
    g = door["axis"] + 0.1 * door["u"]
    tcp, opening, phases, last = g + [0.0, 0.08, 0.01], 0.04, [], None
    hinge, angle, pull_from = door["hinge"], 0.0, None
    for _ in range(60):  # a TCP that follows every command exactly; the door with it
        if pull_from is not None:
            a, b = pull_from[:2] - hinge[:2], tcp[:2] - hinge[:2]
            angle = float(np.arctan2(a[0] * b[1] - a[1] * b[0], a @ b))
        dpos, grip, rot = pol(dict(door=door, tcp=tcp, grasp_rot=rot0, opening=opening,
                                   door_angle=angle, turn_sense=sense))  # fmt: skip
        if pol.phase == "pull" and pull_from is None:
            pull_from = tcp  # the turn ended here; this step already pulls
        assert np.linalg.norm(dpos) <= 0.05 + 1e-12
        tcp, opening, last = tcp + dpos, max(opening - 0.01, 0.015) if grip == 0 else 0.04, rot
        phases.append(pol.phase)
    assert phases.index("close") < phases.index("turn") < phases.index("pull")
    # grasped 10 cm out along the lever, turned 1.45 rad end-down (up) about n, swung 0.5 rad
    # about the hinge: the handle 0.43 m out -> moved ~0.43 sin(0.5) = 0.21 m along +n
    turned = door["axis"] + R.rot_axis(door["n"], -sense * 1.45) @ (g - door["axis"])
    assert turned[2] == pytest.approx(0.163 - sense * 0.1 * np.sin(1.45), abs=2e-3)
    # the pull swung the handle about the hinge (sense: +n first) to the 0.5 rad limit
    assert 0.5 <= angle < 0.5 + 0.12
    np.testing.assert_allclose(pull_from, turned, atol=0.021)  # the turn within `follow`
    h = np.array([*hinge[:2], pull_from[2]])
    np.testing.assert_allclose(tcp, h + R.rot_z(angle) @ (pull_from - h), atol=2e-3)
    assert tcp[1] - turned[1] > 0.15  # ~0.4 m * sin(0.5) along +n
    np.testing.assert_allclose(last, R.rot_z(angle) @ R.rot_axis(door["n"], -sense * 1.45) @ rot0,
                               atol=1e-9)  # fmt: skip


def test_door_grasp_turns_the_lever_the_way_the_wrist_can_roll():
    # Door seed 3 (traced): the fingers-up grasp is the only one IK reaches, its wrist (joint 7)
    # at 1.97 rad; turning the free end down rolls it +1.45 past the 2.90 limit, so the lever
    # is turned up. With room both ways, end down (robosuite's usual turn) is kept.
    from genjax.deploy.plan.sequencing import SequencerConfig
    from genjax.planning.collision import default_kinematics

    latch, panel = _door_clouds()
    door = R.door_pose(latch, panel)
    sc = object.__new__(R.RobosuiteScene)  # no peer: IK faked below
    sc.kinematics, sc.cfg, sc.seq_cfg = default_kinematics(), R.RobosuiteSceneConfig(), SequencerConfig()

    def fake(q7_up, err_down):
        def solve(pos, rot):
            up = rot[2, 1] > 0  # the fingers' (closing) axis up
            return np.array([0, 0, 0, -2, 0, 2, q7_up if up else q7_up - np.pi]), 0.0 if up else err_down
        return solve

    for q7_up, err_down, want in ((1.97, 0.13, (1.0, -1.0)), (0.3, 0.13, (1.0, 1.0))):
        solve = fake(q7_up, err_down)
        sc._ik_solve, sc._ik_error = solve, lambda pos, rot, s=solve: s(pos, rot)[1]
        rot = sc._door_grasp_rot(door)
        assert (np.sign(rot[2, 1]), sc.door_turn_sense) == want, (q7_up, rot, sc.door_turn_sense)
    # the fingers-down grasp reachable and roomy: still end down first
    solve = fake(2.5, 0.0)
    sc._ik_solve, sc._ik_error = solve, lambda pos, rot, s=solve: s(pos, rot)[1]
    rot = sc._door_grasp_rot(door)
    assert (np.sign(rot[2, 1]), sc.door_turn_sense) == (-1.0, 1.0)


def test_held_nut_centre_undoes_the_hands_occlusion():
    yaw, centre = 0.7, np.array([0.79, -0.1])
    pts = _round_nut_cloud(centre, yaw, table=0.05)  # held 14 cm up
    d = np.array([np.cos(yaw), np.sin(yaw), 0.0])  # centre -> handle
    tcp = np.array([*(centre + 0.07 * d[:2]), 0.07])
    seen = pts[np.linalg.norm(pts[:, :2] - tcp[:2], axis=1) > 0.045]  # the hand's shadow
    assert np.linalg.norm(seen[:, :2].mean(0) - centre) > 0.01  # a mean leans away
    c = R.held_nut_centre(seen, tcp, d, ring=0.054)
    np.testing.assert_allclose(c[:2], centre, atol=0.004)  # 3 mm grid
    assert c[2] == pytest.approx(0.07)


def test_segmenter_ring_drops_are_no_obstacle():
    bodies = ["world", "robot0_link0", "RoundNut_main"]
    seg = R.RobosuiteSegmenter(bodies, [1], {"silver nut": ("RoundNut_main",)},
                               rings=("silver nut",))  # fmt: skip
    ids = np.full((6, 6), -1, np.int32)
    ids[1:4, 1:4] = 2  # the nut (9 pixels) ...
    ids[5, 5] = 2  # ... and a 1-pixel speck of it
    ids[0, 0] = 0  # the world (not robot, not dropped)
    depth = np.ones((6, 6))
    f = P.Frame(depth, np.array([[1.0, 0, 2.5], [0, 1.0, 2.5], [0, 0, 1.0]]), np.eye(4), ids)
    nut = seg.segment(f, "silver nut")
    assert nut.sum() == 9 and not nut[5, 5]
    robot = seg.segment(f, "robot")
    assert robot[5, 5] and not robot[2, 2] and not robot[0, 0]  # the speck joins the robot's
    assert robot.sum() == 36 - 9 - 1  # no-geom pixels (-1) + the speck


def test_outside_box_drops_the_held_objects_own_points():
    from genjax.deploy.plan.sequencing import held_hull_box, outside_box

    hand_pos, hand_rot = np.array([0.5, 0.0, 0.2]), np.diag([1.0, -1.0, -1.0])  # z down
    held = np.array([[0.45, -0.02, 0.1], [0.55, 0.02, 0.08]])  # 10 x 4 x 2 cm under the hand
    box = held_hull_box(held, hand_pos, hand_rot)
    np.testing.assert_allclose(box[2], [0.05, 0.02, 0.01], atol=1e-12)
    # the box spans z 0.08..0.1, y -0.02..0.02 (world); a 1 cm margin drops the centre and
    # z 0.075 (5 mm below), keeps y 0.035 (1.5 cm past) and z 0.065 (1.5 cm below)
    pts = np.array([[0.5, 0.0, 0.09], [0.56, 0.035, 0.09], [0.5, 0.0, 0.075], [0.5, 0.0, 0.065]])
    out = outside_box(pts, hand_pos, hand_rot, box, margin=0.01)
    np.testing.assert_array_equal(out, pts[[1, 3]])


def test_grasp_yaw_alternatives_order_and_width_limit():
    """Fallback grasp yaws: a can (round top, 6.6 cm) allows every 15 degree yaw, nearest
    the first choice first, each away from it and from its half-turn twin; a 10 x 4 cm box
    only those whose closing width fits the 8 cm opening with margin (+-15 deg), none past."""
    a = np.linspace(0, 2 * np.pi, 180, endpoint=False)
    can = np.stack([0.033 * np.cos(a), 0.033 * np.sin(a), np.zeros_like(a)], 1)
    first = R.grasp_yaw(can, [0.0, 1.0, 0.0])
    alts = np.degrees(R.grasp_yaw_alternatives(can, [0.0, 1.0, 0.0], first))
    assert first == 0.0 and len(alts) == 11
    np.testing.assert_allclose(sorted(np.abs(alts))[:2], [15.0, 15.0])
    assert abs(alts[-1]) >= 60.0 - 1e-9
    assert not np.any(np.isclose(np.abs(alts), 0.0))
    g = np.stack(np.meshgrid(np.linspace(-0.05, 0.05, 21), np.linspace(-0.02, 0.02, 9)), -1)
    box = np.c_[g.reshape(-1, 2), np.zeros(g.size // 2)]
    for yaw0 in (0.0, 0.6):  # the box turned: its alternatives turn with it
        c, s = np.cos(yaw0), np.sin(yaw0)
        turned = box @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        first = R.grasp_yaw(turned, [0.0, 1.0, 0.0])
        alts = R.grasp_yaw_alternatives(turned, [0.0, 1.0, 0.0], first)
        off = [np.degrees(R.wrap(y - first, np.pi)) for y in alts]
        assert len(alts) == 2 and all(9.0 < abs(o) < 21.0 for o in off), off


def test_region_place_turns_stop_at_a_quarter_turn():
    down = np.diag([1.0, -1.0, -1.0])  # a top-down TCP
    turns = R.region_place_turns(down)
    yaws = [np.degrees(np.arctan2((t @ down.T)[1, 0], (t @ down.T)[0, 0])) for t in turns]
    np.testing.assert_allclose(yaws, [15, -15, 30, -30, 45, -45, 60, -60, 75, -75, 90, -90],
                               atol=1e-9)  # fmt: skip
    for t in turns:  # turned about z only: the fingers still point down
        np.testing.assert_allclose(t[:, 2], down[:, 2], atol=1e-12)


def test_top_centre_is_the_top_face_box_centre_not_the_biased_mean():
    # a cylinder (r 3 cm, 10 cm tall, centre at xy (0.5, 0.1)) seen as the cameras see it:
    # its whole top face, but only the near (+x) half of its side, so the mean leans to +x
    rng = np.random.default_rng(0)
    a, rr = rng.uniform(0, 2 * np.pi, 400), 0.03 * np.sqrt(rng.uniform(0, 1, 400))
    top = np.stack([0.5 + rr * np.cos(a), 0.1 + rr * np.sin(a), np.full(400, 0.1)], 1)
    b = rng.uniform(-np.pi / 2, np.pi / 2, 800)
    side = np.stack([0.5 + 0.03 * np.cos(b), 0.1 + 0.03 * np.sin(b), rng.uniform(0, 0.09, 800)], 1)
    pts = np.concatenate([top, side])
    assert pts[:, 0].mean() - 0.5 > 0.01  # the mean is > 1 cm off toward the cameras
    np.testing.assert_allclose(R.top_centre(pts), [0.5, 0.1], atol=2e-3)


def test_plain_grasp_aims_at_the_stage_start_top_centre():
    # extend_obs: a plain grasp's object xy is the one `stage_rot` measured before the reach
    # (the descending hand hides the top face later); z stays the live estimate
    sc = object.__new__(R.RobosuiteScene)
    sc.spec, sc.wrist, sc.grasp_xy = R.TASKS["PickPlaceCan"], None, np.array([0.61, -0.2])
    sc.grasp_top = None  # nothing measured: no lift bookkeeping

    class Step:
        target, condition = "can", "grasp"

    obs = {"object_pos": np.array([0.62, -0.19, 0.05]), "object_points": np.zeros((0, 3))}
    np.testing.assert_allclose(sc.extend_obs(Step, obs, [])["object_pos"], [0.61, -0.2, 0.05])
    sc.grasp_xy = None  # nothing measured: the live estimate
    np.testing.assert_allclose(sc.extend_obs(Step, obs, [])["object_pos"], obs["object_pos"])


def _can_beside_one_pad(rise: float) -> tuple[np.ndarray, np.ndarray]:
    """(whole can at rest [N, 3], what the cameras see of it held and risen `rise` m [M, 3]):
    robosuite's can (r 3.3 cm, 8 cm tall, centre (0.6, -0.1, 0.04) at rest) under a
    top-down hand (TCP 1 cm above its centre). Held, the palm hides its top face and the
    fingers its part between the pads; the cameras see its side beside one pad only (hand
    x < -1.9 cm): the PickPlaceCanBread trace (pads 0-4, one side 20-45, the other 0)."""
    a, z = np.meshgrid(np.linspace(0, 2 * np.pi, 72, endpoint=False), np.linspace(0, 0.08, 9))
    side = np.stack([0.6 + 0.033 * np.cos(a.ravel()), -0.1 + 0.033 * np.sin(a.ravel()),
                     z.ravel()], 1)  # fmt: skip
    rr, b = np.meshgrid(np.linspace(0, 0.03, 4), np.linspace(0, 2 * np.pi, 24, endpoint=False))
    top = np.stack([0.6 + rr.ravel() * np.cos(b.ravel()), -0.1 + rr.ravel() * np.sin(b.ravel()),
                    np.full(rr.size, 0.08)], 1)  # fmt: skip
    can = np.concatenate([side, top])
    seen = side[(side[:, 0] < 0.6 - 0.019) & (side[:, 2] < 0.075)] + [0.0, 0.0, rise]
    return can, seen


def test_plain_grasp_holds_a_lifted_can_seen_beside_one_pad():
    g = S.GraspCondition()
    hand_rot = np.diag([1.0, -1.0, -1.0])  # top-down: hand z is world -z, hand x world x
    can, seen = _can_beside_one_pad(0.04)
    hand_pos = np.array([0.6, -0.1, 0.04 + 0.01 + 0.097 + 0.04])  # TCP 1 cm over the centre
    opening = 0.025  # fingers stopped on the can (robosuite: 2.5 cm per finger)
    pads, left, right = g.cage_counts(seen, hand_pos, hand_rot, opening)
    assert pads < g.min_points and min(left, right) == 0 and left + right >= 20
    start_top = float(can[:, 2].max())  # 0.08
    # the default condition misses it: not caged (one side), and the visible points' mean
    # (no top face, lower side) rose less than the can did
    assert not g.caged(seen, hand_pos, hand_rot, opening)
    assert seen[:, 2].mean() - can[:, 2].mean() < 0.04 - 0.01
    assert not g(can.mean(0), seen.mean(0), seen, hand_pos, hand_rot, opening)
    assert R.plain_grasped(start_top, seen, hand_pos, hand_rot, opening, 0.04)
    # not lifted enough (its top 2 cm up) / the hand not risen / fingers closed on nothing /
    # beside the fingers (out of their slab) / beyond the pads' reach (`span`) / no points
    _, low = _can_beside_one_pad(0.02)
    assert not R.plain_grasped(start_top, low, hand_pos - [0, 0, 0.02], hand_rot, opening, 0.02)
    assert not R.plain_grasped(start_top, seen, hand_pos, hand_rot, opening, 0.0)
    assert not R.plain_grasped(start_top, seen, hand_pos, hand_rot, 0.001, 0.04)
    shifted = seen + [0.0, 0.06, 0.0]
    assert not R.plain_grasped(start_top, shifted, hand_pos, hand_rot, opening, 0.04)
    assert not R.plain_grasped(start_top, seen - [0.05, 0.0, 0.0], hand_pos, hand_rot, opening,
                               0.04)  # fmt: skip
    assert not R.plain_grasped(start_top, seen[:0], hand_pos, hand_rot, opening, 0.04)

    # wired: a plain grasp stage measures the object's lift from the higher of the tops seen
    # by `stage_rot` and at its first look, the hand's from its lowest TCP in the stage
    sc = object.__new__(R.RobosuiteScene)
    sc.spec, sc.wrist, sc.grasp_xy = R.TASKS["PickPlaceCanBread"], None, None
    sc.grasp_top, sc.grasp_low = start_top - 0.01, None  # `stage_rot`: a top partly hidden

    class Step:
        target, condition = "can", "grasp"

    def obs(pts, tcp_z):
        return {"object_pos": pts.mean(0), "object_points": pts, "hand": (hand_pos, hand_rot),
                "opening": opening, "tcp": np.array([0.6, -0.1, tcp_z])}  # fmt: skip

    sc.extend_obs(Step, obs(can, 0.12), [])  # the stage start: the hand at the pre-grasp
    assert sc.grasp_top == start_top
    sc.extend_obs(Step, obs(can, 0.05), [])  # the hand down on the can
    assert sc.stage_done(Step, obs(seen, 0.09), can.mean(0)) is True
    assert sc.stage_done(Step, obs(low, 0.07), can.mean(0)) is False
    # a top that only looked 3 cm lower at the start, the hand still going down: no grasp
    sc.grasp_top, sc.grasp_low = start_top - 0.04, None
    sc.extend_obs(Step, obs(can - [0, 0, 0.04], 0.12), [])
    sc.extend_obs(Step, obs(can, 0.1), [])
    assert sc.stage_done(Step, obs(can, 0.1), can.mean(0)) is False


@pytest.mark.parametrize("height,slow", [(0.156, True), (0.081, False)])  # cereal, can
def test_a_tall_object_held_by_its_top_is_tracked_slowly(monkeypatch, height, slow):
    """A grasped object whose cloud is taller than `tall_held` (cereal, milk) hangs from the
    fingers' top 4 cm: while it is held, planned paths are tracked at `held_track_steps`
    physics steps per waypoint (a fast swing flung the cereal box 2 m); a can is not, and
    nothing is once the gripper opens."""
    rng = np.random.default_rng(0)
    pts = rng.uniform([0.55, -0.25, 0.83], [0.61, -0.15, 0.83 + height], (400, 3))
    monkeypatch.setattr(R.P, "object_cloud", lambda *a, **k: pts)
    sc = object.__new__(R.RobosuiteScene)
    sc.spec, sc.cfg, sc.segmenter, sc.cloud = R.TASKS["PickPlaceCereal"], R.RobosuiteSceneConfig(), None, None
    sc.down_rot = sc.hold_rot = np.diag([1.0, -1.0, -1.0])
    sc.nut_grip, sc.door_est = {}, None
    calls = []

    class Env:
        def call(self, op, arrays, **kw):
            calls.append(kw["steps_per"])
            return {}, {}

    sc.env, sc._set_state = Env(), lambda hdr: None

    class Step:
        target, condition = "cereal", "grasp"

    sc.stage_rot(Step, [])
    path = np.zeros((3, 7))
    sc.gripper = 0.04  # open: the reach to the object
    sc.track(path)
    sc.gripper = 0.0  # closed on it: the transport
    sc.track(path)
    cfg = sc.cfg
    assert calls == [cfg.track_steps, cfg.held_track_steps if slow else cfg.track_steps]
