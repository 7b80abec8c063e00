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
