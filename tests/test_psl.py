"""PSL (thesis ch.3) on CPU: plan parsing/pruning, LLM backend against a loopback fake
endpoint, point-cloud projection and filters (golden cases), stage conditions on constructed
states, and a full two-stage pick-place episode."""

from __future__ import annotations

import dataclasses
import http.server
import json
import math
import threading

import numpy as np
import pytest

from envs_mjx.core import stages
from genjax.deploy.plan import llm, parser, perception, plans


# ------------------------------------------------------------------ planning
def test_parser_accepts_thesis_format_and_prunes():
    # The appendix's LaTeX quotes and a trailing ")" (as printed for RS-PickPlaceCan).
    text = '[(``can", ``grasp"), (``bin 1", ``place")])'
    out = parser.parse_plan(text, scene_objects=("can", "bin 1"))
    assert out.steps == (plans.PlanStep("can", "grasp"), plans.PlanStep("bin 1", "place"))
    assert out.pruned == ()
    text = (
        "Sure! [('Silver  Nut', 'grasp'), (\u201csilver peg\u201d, \u201cplace\u201d), "
        "('gold nut', 'levitate'), ('unicorn', 'grasp')]"
    )
    out = parser.parse_plan(text, scene_objects=("silver nut", "silver peg", "gold nut"))
    assert [s.target for s in out.steps] == ["silver nut", "silver peg"]
    assert [(p.step.target, p.reason) for p in out.pruned] == [
        ("gold nut", "unknown condition"),
        ("unicorn", "object not in scene"),
    ]
    with pytest.raises(ValueError):
        parser.parse_plan("I cannot help with that.")


def test_cached_plans_cover_the_appendix():
    assert len(plans.CACHED_PLANS) == 24  # 11 robosuite, 4 MW, 5 kitchen, 3 OS, + ours
    for name in plans.CACHED_PLANS:
        out = llm.plan_task(name)
        assert out.steps and not out.pruned, name
        assert parser.parse_plan(parser.format_plan(out.steps)).steps == out.steps
    nut = llm.plan_task("RS-NutAssembly").steps
    assert [(s.target, s.condition) for s in nut] == [
        ("silver nut", "grasp"), ("silver peg", "place"),
        ("gold nut", "grasp"), ("gold peg", "place"),
    ]  # fmt: skip
    # Pruning against the scene's objects.
    out = llm.plan_task("RS-PickPlaceCanBread", scene_objects=("can", "bin 1"))
    assert len(out.steps) == 2 and {p.step.target for p in out.pruned} == {"bread slice", "bin 4"}


class _FakeChat(http.server.BaseHTTPRequestHandler):
    requests: list = []

    def do_POST(self):  # noqa: N802
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        _FakeChat.requests.append((self.path, dict(self.headers), body))
        reply = '[("gold nut", "grasp"), ("gold peg", "place"), ("gold peg", "dance")]'
        data = json.dumps({"choices": [{"message": {"role": "assistant", "content": reply}}]})
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.end_headers()
        self.wfile.write(data.encode())

    def log_message(self, *a):
        pass


def test_llm_backend_on_loopback_fake_endpoint():
    srv = http.server.HTTPServer(("127.0.0.1", 0), _FakeChat)
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    try:
        env = {
            llm.ENV_BASE_URL: f"http://127.0.0.1:{srv.server_port}/v1/",
            llm.ENV_MODEL: "fake-gpt",
            llm.ENV_API_KEY: "sk-secret-123",
        }
        ep = llm.ChatEndpoint.from_env(env)
        assert "sk-secret-123" not in repr(ep)
        out = llm.plan_task("RS-NutAssemblySquare", ("gold nut", "gold peg"), "llm", endpoint=ep)
    finally:
        srv.shutdown()
    assert [(s.target, s.condition) for s in out.steps] == [
        ("gold nut", "grasp"), ("gold peg", "place")]  # fmt: skip
    assert out.pruned[0].reason == "unknown condition"
    path, headers, body = _FakeChat.requests[-1]
    assert path == "/v1/chat/completions"
    assert headers["Authorization"] == "Bearer sk-secret-123"
    assert body["temperature"] == 0 and body["model"] == "fake-gpt"
    prompt = body["messages"][0]["content"]
    assert prompt.startswith(
        "Stage termination conditions: (grasp, place, push, open, close, turn)"
    )
    assert "The gold nut goes on the gold peg." in prompt
    with pytest.raises(ValueError):
        llm.ChatEndpoint.from_env({})


# ------------------------------------------------------------------ perception
def test_intrinsics_and_projection_golden():
    # fovy 90 deg, 4 x 4 image: f = 2 / tan(45 deg) = 2 px, principal point (1.5, 1.5).
    k = perception.intrinsics_from_fovy(90.0, 4, 4)
    np.testing.assert_allclose(k, [[2, 0, 1.5], [0, 2, 1.5], [0, 0, 1]])
    # MuJoCo camera at (0, 0, 2) with identity xmat looks down world -z onto the plane z = 0:
    # every pixel's z-depth is 2, pixel (u=3, v=0) maps to x = (3-1.5)/2*2 = 1.5 and (top row
    # = camera +y) y = +1.5.
    t = perception.extrinsics_from_pose([0, 0, 2.0], np.eye(3))
    pts, idx = perception.depth_to_points(np.full((4, 4), 2.0), k, t)
    np.testing.assert_allclose(pts[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(pts[3], [1.5, 1.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(pts[12], [-1.5, -1.5, 0.0], atol=1e-12)
    depth = np.full((4, 4), 2.0)
    depth[0, 0] = np.inf
    assert len(perception.depth_to_points(depth, k, t)[0]) == 15


def test_ray_camera_sees_plane_at_depth():
    import mujoco

    m = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><geom name="floor" type="plane" size="2 2 .1"/>'
        '<body name="box" pos="0.3 0 0.05"><geom type="box" size=".05 .05 .05"/></body>'
        '<camera name="top" pos="0 0 1.5" fovy="60"/></worldbody></mujoco>'
    )
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    cam = perception.RayCamera(m, "top", 32, 24)
    f = cam.render(d)
    assert np.isclose(f.k[0, 0], 12 / math.tan(math.radians(30)))
    floor = f.body_ids == 0
    np.testing.assert_allclose(f.depth[floor], 1.5, atol=1e-9)
    np.testing.assert_allclose(f.points(floor)[:, 2], 0.0, atol=1e-9)
    seg = perception.SimSegmenter(m, {"box": ("box",)})
    top = f.points(seg.segment(f, "box"))
    # On the box's top face (z = 0.1) or its camera-facing side (x = 0.25).
    on_top, on_side = np.abs(top[:, 2] - 0.1) < 1e-9, np.abs(top[:, 0] - 0.25) < 1e-9
    assert len(top) >= 3 and np.all(on_top | on_side) and on_top.any()


def test_voxel_downsample_golden():
    pts = np.array([[0.0, 0, 0], [0.004, 0, 0], [0.001, 0.002, 0], [0.02, 0, 0]])
    # origin = min - 2.5 mm: x in [-2.5, 2.5) mm is voxel 0 (points 0 and 2: mean (0.5, 1, 0)
    # mm), 4 mm -> floor(6.5 / 5) = voxel 1, 20 mm -> floor(22.5 / 5) = voxel 4.
    out = perception.voxel_downsample(pts, 0.005)
    np.testing.assert_allclose(out, [[0.0005, 0.001, 0], [0.004, 0, 0], [0.02, 0, 0]])


def test_statistical_outlier_removal_golden():
    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(*[np.arange(5) * 0.01] * 3, indexing="ij"), -1).reshape(-1, 3)
    pts = np.concatenate([grid, [[1.0, 1.0, 1.0]]])
    keep = perception.statistical_outlier_mask(pts, 20, 2.0)
    assert keep[:-1].all() and not keep[-1]
    # Same numbers by hand (Open3D's rule: mean distance to 20 nearest incl. itself, mean +
    # 2 sample std).
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    avg = np.sort(d, 1)[:, :20].mean(1)
    np.testing.assert_array_equal(keep, avg < avg.mean() + 2 * avg.std(ddof=1))
    noisy = rng.normal(size=(300, 3))
    k = perception.statistical_outlier_mask(noisy, 20, 1.0)
    assert 0.7 * 300 < k.sum() < 300


# ------------------------------------------------------------------ stage conditions
def test_grasp_condition():
    g = stages.GraspCondition()
    hand_pos, hand_rot = np.array([0.5, 0.0, 0.2]), np.diag([1.0, -1.0, -1.0])  # z down
    # cube points between the pads: hand-frame z 0.09 -> world z 0.11.
    cube = np.array([[0.5 + dx, dy, 0.11 + dz] for dx in (-0.01, 0, 0.01)
                     for dy in (-0.015, 0, 0.015) for dz in (-0.01, 0.01)])  # fmt: skip
    start = np.array([0.5, 0.0, 0.02])
    assert g(start, cube.mean(0), cube, hand_pos, hand_rot, 0.02)
    assert not g(start, cube.mean(0), cube, hand_pos, hand_rot, 0.0)  # closed on nothing
    assert not g(cube.mean(0) - [0, 0, 0.01], cube.mean(0), cube, hand_pos, hand_rot, 0.02)
    assert not g(start, cube.mean(0), cube + [0.1, 0, 0], hand_pos, hand_rot, 0.02)  # tossed


def test_grasp_cage_sees_a_wide_object_through_the_gap():
    """A box wider than the pads (12 x 3 cm across them, robosuite's cereal box gripped by
    its top) whose part between the pads the fingers and palm hide: its visible face points
    at hand |x| 1.5-6 cm, on both sides of the pads, in the fingers' slab -> caged; the same
    face seen on one side only (or a box beside the fingers) -> not caged."""
    g = stages.GraspCondition()
    hand_pos, hand_rot = np.zeros(3), np.eye(3)
    face = np.array([[x, y, z] for x in np.linspace(-0.06, 0.06, 25) for y in (-0.015, 0.015)
                     for z in (0.07, 0.08, 0.09)])  # fmt: skip
    hidden = face[np.abs(face[:, 0]) > 0.013]  # the pads cover |x| <= 1 cm (+ 3 mm edge)
    assert not (np.abs(hidden[:, 0]) <= g.cage_half[0]).any()
    assert g.caged(hidden, hand_pos, hand_rot, 0.0157)
    assert not g.caged(hidden[hidden[:, 0] > 0], hand_pos, hand_rot, 0.0157)  # one side
    assert not g.caged(hidden + [0.0, 0.05, 0.0], hand_pos, hand_rot, 0.0157)  # beside
    assert not g.caged(hidden, hand_pos, hand_rot, 0.001)  # fingers closed on nothing
    # beyond `span` on each side: an object past the pads' reach (a neighbour) does not count
    far = hidden + np.sign(hidden[:, :1]) * [0.05, 0.0, 0.0]
    assert not g.caged(far, hand_pos, hand_rot, 0.0157)


def test_place_push_open_turn_conditions():
    p = stages.PlaceCondition(xy_radius=0.05, z_above=(-0.01, 0.06))
    assert p([0.52, 0.03, 0.02], [0.5, 0.0, 0.0], target_top=0.01)
    assert not p([0.56, 0.03, 0.02], [0.5, 0.0, 0.0], target_top=0.01)  # 6.7 cm off
    assert not p([0.5, 0.0, 0.10], [0.5, 0.0, 0.0], target_top=0.01)  # still hovering
    push = stages.PushCondition(distance=0.05)
    assert push([0, 0, 0], [0.051, 0.2, 0]) and not push([0, 0, 0], [0.049, 0.0, 0])
    # Door hinge at the origin about z, handle 0.4 m out: rotated 40 deg -> angle 40 deg.
    a = math.radians(40)
    ang = stages.door_angle([0.4 * math.cos(a), 0.4 * math.sin(a), 0.9], [0, 0, 0], [0, 0, 1],
                            [0.4, 0, 0.9])  # fmt: skip
    assert abs(ang - a) < 1e-9
    assert stages.OpenCondition(math.radians(30))(ang)
    assert not stages.OpenCondition(math.radians(30), close=True)(ang)
    assert stages.OpenCondition(0.05, close=True)(0.01)
    # Knob: a bar of points along x (90 deg from vertical z) vs one tilted 20 deg.
    t = np.linspace(-1, 1, 21)[:, None]
    bar = t * [0.0, 0.0, 0.03] + np.random.default_rng(0).normal(scale=1e-4, size=(21, 3))
    assert abs(stages.principal_axis_angle(bar)) < 0.02
    tilt = t * [0.03 * math.sin(0.35), 0, 0.03 * math.cos(0.35)]
    assert abs(stages.principal_axis_angle(tilt) - 0.35) < 1e-6
    assert stages.TurnCondition(math.radians(45))(t * [0.03, 0, 0])
    assert not stages.TurnCondition(math.radians(45))(tilt)
    clock = stages.StageClock()
    assert [clock.tick() for _ in range(25)][-2:] == [False, True] and stages.STAGE_TIMEOUT == 25


# ------------------------------------------------------------------ full episode
@pytest.mark.slow
def test_two_stage_pick_place_episode_on_cpu():
    from genjax.deploy.plan.pipeline import PSLPipeline, TabletopScene

    scene = TabletopScene()
    pipe = PSLPipeline(scene)
    assert [(s.target, s.condition) for s in pipe.plan.steps] == [
        ("red cube", "grasp"), ("green plate", "place")]  # fmt: skip
    frames = scene.frames()
    est, _ = pipe.sequencer.estimate(frames, "red cube")
    assert np.linalg.norm(est[:2] - scene.true_pos("red cube")[:2]) < 0.015
    results = [pipe.run_episode(seed) for seed in range(2)]
    for r in results:
        assert r.success, r
        assert r.stages_completed == 2
        assert all(s.steps < stages.STAGE_TIMEOUT for s in r.stages), r


def _occluding(monkeypatch, pipe, scene):
    """`pipe`'s sequencer misses `hide['label']` (the red cube) in its next `hide['n']`
    looks (returned; each reach sets n to 3: the first three looks after the arm arrives)."""
    seq, hide = pipe.sequencer, {"n": 0, "label": "red cube"}
    estimate, track = seq.estimate, scene.track

    def occluded(frames, label):
        if label == hide["label"] and hide["n"] > 0:
            hide["n"] -= 1
            raise LookupError(f"{label!r} not visible in any view")
        return estimate(frames, label)

    def track_then_hide(path):
        track(path)
        hide["n"] = 3

    monkeypatch.setattr(seq, "estimate", occluded)
    monkeypatch.setattr(scene, "track", track_then_hide)
    return hide


def test_look_falls_back_on_the_last_sighting(monkeypatch):
    """An object out of every view (the arriving hand hides it) is looked up in its last
    sighting of the stage: where it lay while not held, moved with the hand once held.
    Never seen in the stage: LookupError."""
    from genjax.deploy.plan.pipeline import PSLPipeline, TabletopScene

    scene = TabletopScene()
    pipe = PSLPipeline(scene)
    hide = _occluding(monkeypatch, pipe, scene)
    # the held object's points follow the hand: a quarter turn about z and a 10 cm move
    pts = np.array([[0.5, 0.0, 0.1], [0.52, 0.01, 0.1]])
    hand0 = (np.array([0.5, 0.0, 0.15]), np.eye(3))
    rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    hand1 = (np.array([0.6, 0.0, 0.15]), rz)
    pipe.held, pipe._seen, pipe._stale = "red cube", {"red cube": (pts, hand0, True)}, 0
    hide["n"] = 1
    mean, got = pipe._look(scene.frames(), "red cube", hand1)
    np.testing.assert_allclose(got, [[0.6, 0.0, 0.1], [0.59, 0.02, 0.1]], atol=1e-12)
    np.testing.assert_allclose(mean, got.mean(0))
    pipe._seen = {"red cube": (pts, hand0, False)}  # not held: where it lay
    hide["n"] = 1
    np.testing.assert_allclose(pipe._look(scene.frames(), "red cube", hand1)[1], pts)
    assert pipe._stale == 2
    pipe._seen, hide["n"] = {}, 1
    with pytest.raises(LookupError):
        pipe._look(scene.frames(), "red cube", hand1)
    pipe.held = None  # seen: the sighting is stored (not held, the hand pose of the look)
    pos, pts_seen = pipe._look(scene.frames(), "red cube", hand1)
    assert pipe._seen["red cube"][2] is False and pipe._seen["red cube"][1] is hand1
    np.testing.assert_allclose(pos, pts_seen.mean(0))
    # a place's (static) target hidden by the arriving arm: its last sighting, in place
    from genjax.deploy.plan.plans import PlanStep

    place, frames = PlanStep("green plate", "place"), scene.frames()
    pipe.held, pipe._seen, pipe._stale = "red cube", {}, 0
    seen = pipe._obs(frames, place)
    hide.update(label="green plate", n=1)
    hidden = pipe._obs(frames, place)
    np.testing.assert_allclose(hidden["target_points"], seen["target_points"])
    assert hidden["target_top"] == seen["target_top"] and pipe._stale == 1
    pipe._seen.pop("green plate")
    hide["n"] = 1
    with pytest.raises(LookupError):  # never seen in the stage
        pipe._obs(frames, place)


@pytest.mark.slow
def test_an_occluded_object_does_not_end_its_stage(monkeypatch):
    """The cube unseen in the first three looks after each reach (grasp: where it lay;
    place: held, carried with the hand): both stages go on instead of ending 'lost' with
    no step, and the episode succeeds."""
    from genjax.deploy.plan.pipeline import PSLPipeline, TabletopScene

    scene = TabletopScene()
    pipe = PSLPipeline(scene)
    _occluding(monkeypatch, pipe, scene)
    r = pipe.run_episode(0)
    assert r.success and r.stages_completed == 2, r
    assert [s.stale_looks for s in r.stages] == [3, 3] and not any(s.lost for s in r.stages)


def test_reach_falls_back_to_an_alternative_rotation():
    """A stage rotation whose goal our IK cannot reach (fingers pointing up) is replaced by
    the first valid alternative (top-down), which is planned to and reported in
    `Reach.rot`; a valid first rotation is kept and the alternatives are not used."""
    from genjax.deploy.plan.pipeline import PSLPipeline, TabletopScene

    scene = TabletopScene()
    pipe = PSLPipeline(scene)
    seq = pipe.sequencer
    frames = scene.frames()
    down = np.asarray(seq.down_rot, float)
    up = np.diag([1.0, -1.0, -1.0]) @ down  # a half turn about x: the fingers point up
    no_alt = seq.reach(frames, scene.q, "red cube", "grasp", target_rot=up)
    assert no_alt.path is None and no_alt.status.startswith("ik error"), no_alt.status
    r = seq.reach(frames, scene.q, "red cube", "grasp", target_rot=up,
                  target_rot_alternatives=[up @ np.diag([-1.0, -1.0, 1.0]), down])  # fmt: skip
    assert r.path is not None, r.status
    np.testing.assert_allclose(r.rot, down)
    _, r_goal = seq.kin.fk(np.asarray(r.q_goal, np.float32))
    assert np.abs(np.asarray(r_goal) - down).max() < 0.03  # the goal holds the fallback
    kept = seq.reach(frames, scene.q, "red cube", "grasp", target_rot=down,
                     target_rot_alternatives=[up])  # fmt: skip
    assert kept.path is not None
    np.testing.assert_allclose(kept.rot, down)
    np.testing.assert_allclose(kept.q_goal, r.q_goal, atol=1e-6)


def test_reach_falls_back_to_the_nearest_ik_pose_within_ik_fallback():
    """A noisy estimate that puts the pre-grasp out of the arm's reach: the reach fails with
    "ik error" by default; with `ik_fallback` above IK's miss it plans to IK's nearest pose
    instead (nearer the target than the start), and a miss beyond `ik_fallback` still fails."""
    from genjax.deploy.plan.pipeline import PSLPipeline, TabletopScene

    scene = TabletopScene()
    seq = PSLPipeline(scene).sequencer
    frames = scene.frames()
    noise = np.array([0.45, 0.0, 0.0])  # 45 cm further out than the cube
    pos, _ = seq.estimate(frames, "red cube")
    target = pos + noise + np.asarray(seq.offsets["grasp"])
    _, err = seq.solve(scene.q, target, np.asarray(seq.down_rot, float), ())
    assert err > seq.cfg.ik_tolerance
    fails = seq.reach(frames, scene.q, "red cube", "grasp", target_noise=noise)
    assert fails.path is None and fails.status.startswith("ik error"), fails.status
    seq.cfg = dataclasses.replace(seq.cfg, ik_fallback=err - 0.01)
    still = seq.reach(frames, scene.q, "red cube", "grasp", target_noise=noise)
    assert still.path is None and still.status.startswith("ik error"), still.status
    seq.cfg = dataclasses.replace(seq.cfg, ik_fallback=err + 0.01)
    r = seq.reach(frames, scene.q, "red cube", "grasp", target_noise=noise)
    assert r.path is not None, r.status
    np.testing.assert_allclose(r.path[-1], r.q_goal, atol=1e-6)
    p_goal, _ = seq.kin.fk(np.asarray(r.q_goal, np.float32))
    p_start, _ = seq.kin.fk(np.asarray(scene.q, np.float32))
    assert np.linalg.norm(np.asarray(p_goal) - target) < np.linalg.norm(np.asarray(p_start) - target)


def test_reach_restarts_ik_from_the_scenes_seeds():
    """IK from joints with the wrist turned far round (joints 5-7) ends in a local minimum
    2.7 m+rad off the cube's pre-grasp, so the reach fails; with the scene's `ik_seeds`
    (home) `solve` restarts, and of several valid restarts it keeps the one nearest the
    current joints (not the first); the reach then plans to a goal that holds the target."""
    from genjax.deploy.plan.pipeline import PSLPipeline, TabletopScene

    scene = TabletopScene()
    seq = PSLPipeline(scene).sequencer
    frames = scene.frames()
    pos, _ = seq.estimate(frames, "red cube")
    target, rot = pos + np.asarray(seq.offsets["grasp"]), np.asarray(seq.down_rot, float)
    wound = np.array([0.0, 0.0, 0.0, -1.57, -2.45, 2.0, -2.19])
    assert seq.ik(wound, target, rot)[1] > 2.0  # the local minimum
    stuck = seq.reach(frames, wound, "red cube", "grasp")
    assert stuck.path is None and stuck.status.startswith("ik error"), stuck.status
    far = scene.home + np.array([0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    q_far, e_far = seq.ik(far, target, rot)
    q_home, e_home = seq.ik(scene.home, target, rot)
    assert max(e_far, e_home) < seq.cfg.ik_tolerance and np.abs(q_far - q_home).max() > 0.1
    q, err = seq.solve(wound, target, rot, (far, scene.home))
    assert err < seq.cfg.ik_tolerance
    np.testing.assert_allclose(q, q_home, atol=1e-6)  # nearer `wound` than q_far
    assert np.linalg.norm(q_home - wound) < np.linalg.norm(q_far - wound)
    r = seq.reach(frames, wound, "red cube", "grasp", ik_seeds=scene.ik_seeds)
    assert r.path is not None, r.status
    p_goal, r_goal = seq.kin.fk(np.asarray(r.q_goal, np.float32))
    assert np.linalg.norm(np.asarray(p_goal) - target) < 0.005
    assert np.abs(np.asarray(r_goal) - rot).max() < 0.03
    # from joints that solve on their own the seeds are not used
    np.testing.assert_allclose(seq.solve(scene.q, target, rot, (far,))[0],
                               seq.ik(scene.q, target, rot)[0])  # fmt: skip


def test_tall_grasp_reach_ends_with_a_vertical_descent():
    """With `grasp_approach`, a grasp whose pre-grasp `grasp_clearance` raised (a tall
    object; here the 4 cm cube with a 10 cm clearance) is planned to a pre-grasp 4 cm
    higher and ends with IK waypoints 1 cm apart straight down onto the goal (TCP x, y
    fixed, rotation held); an obstacle on that line makes `descent` refuse it."""
    import dataclasses

    from genjax.deploy.plan.pipeline import PSLPipeline, TabletopScene
    from genjax.deploy.plan.sequencing import obstacle_spheres
    from genjax.planning import CollisionChecker

    scene = TabletopScene()
    seq = PSLPipeline(scene).sequencer
    frames = scene.frames()
    seq.cfg = dataclasses.replace(seq.cfg, grasp_clearance=0.10, grasp_approach=0.04)
    r = seq.reach(frames, scene.q, "red cube", "grasp")
    assert r.path is not None, r.status
    np.testing.assert_allclose(r.path[-1], r.q_goal)
    tcp = np.stack([np.asarray(seq.kin.fk(np.asarray(q, np.float32))[0]) for q in r.path[-5:]])
    np.testing.assert_allclose(tcp[:, :2], np.broadcast_to(r.target_pos[:2], (5, 2)), atol=0.01)
    np.testing.assert_allclose(tcp[:, 2] - r.target_pos[2], [0.04, 0.03, 0.02, 0.01, 0.0],
                               atol=0.01)  # fmt: skip
    # without the approach the plan ends at the goal from wherever the planner came
    seq.cfg = dataclasses.replace(seq.cfg, grasp_approach=0.0)
    direct = seq.reach(frames, scene.q, "red cube", "grasp")
    np.testing.assert_allclose(direct.q_goal, r.q_goal, atol=1e-6)
    # a sphere 2 cm over the goal TCP blocks the descent
    rot = np.asarray(seq.down_rot, float)
    free = CollisionChecker(obstacle_spheres(np.zeros((0, 3)), 0.025), seq.cfg.checker, seq.kin)
    seq.cfg = dataclasses.replace(seq.cfg, grasp_approach=0.04)
    assert seq.descent(free, r.q_goal, r.target_pos, rot) is not None
    blocked = CollisionChecker(obstacle_spheres(r.target_pos[None] + [0.0, 0.0, 0.02], 0.025),
                               seq.cfg.checker, seq.kin)  # fmt: skip
    assert seq.descent(blocked, r.q_goal, r.target_pos, rot) is None


def _grasp_obs(tcp, opening, obj=(0.5, 0.0, 0.0)):
    pts = np.array([[obj[0], obj[1], obj[2] + 0.02]])  # the object's top 2 cm over its centre
    return {"tcp": np.asarray(tcp, float), "object_pos": np.asarray(obj, float),
            "object_points": pts, "opening": opening}  # fmt: skip


def test_scripted_grasp_closes_on_the_way_down_and_lifts_when_closed():
    from genjax.deploy.plan.pipeline import ScriptedLocalPolicy

    kw = dict(max_delta=0.05, close_steps=4, until_closed=12, close_at=0.015)
    late, early = ScriptedLocalPolicy(**kw), ScriptedLocalPolicy(**kw, close_above=0.03)
    for p in (late, early):
        p.reset("grasp")
    # goal: 1.2 cm under the centre; 2.2 cm above it the hand is still descending
    d_late, g_late = late(_grasp_obs([0.5, 0.0, 0.01], 0.04))
    d_early, g_early = early(_grasp_obs([0.5, 0.0, 0.01], 0.04))
    assert g_late == 0.04 and g_early == 0.0  # only the early policy closes already
    np.testing.assert_allclose(d_early, [0.0, 0.0, -0.022], atol=1e-9)  # ... still descending
    # 4 cm above: open (close_above is 3 cm)
    p = ScriptedLocalPolicy(**kw, close_above=0.03)
    p.reset("grasp")
    assert p(_grasp_obs([0.5, 0.0, 0.028], 0.04))[1] == 0.04
    # closing steps: lag (fingers still), then 2 mm/step, then stopped at 2.5 cm -> the
    # step the close ends already commands the lift (+z), not a zero move
    early.reset("grasp")
    tcp = [0.5, 0.0, -0.012]
    out = [early(_grasp_obs(tcp, o)) for o in (0.04, 0.0399, 0.0393, 0.038, 0.036, 0.034,
                                                0.0252, 0.025)]  # fmt: skip
    assert [g for _, g in out] == [0.0] * 8
    assert all(np.allclose(d, 0.0) for d, _ in out[:-1]) and out[-1][0][2] == pytest.approx(0.05)
    assert early.phase == "lift"
    # fingers still during the lag are not "closed": still before moving 2 mm keeps closing
    p = ScriptedLocalPolicy(**kw)
    p.reset("grasp")
    p.phase = "close"
    assert all(np.allclose(p(_grasp_obs(tcp, 0.04))[0], 0.0) for _ in range(6))
    assert p.phase == "close"


def test_scripted_place_opens_on_the_way_in_and_rises_once_freed():
    from genjax.deploy.plan.pipeline import ScriptedLocalPolicy

    p = ScriptedLocalPolicy(max_delta=0.05, release_steps=2, until_open=12, open_within=0.05)
    p.reset("place")
    tgt = {"target_pos": np.array([0.5, 0.2, 0.0]), "target_top": 0.0, "object_half": 0.02}

    def obs(obj_z, opening):
        return {"tcp": np.array([0.5, 0.2, obj_z + 0.01]), "object_pos": np.array([0.5, 0.2, obj_z]),
                "opening": opening, **tgt}  # fmt: skip

    # place goal: the object's centre at 0 + 0.02 + 0.01 = 3 cm
    assert p(obs(0.09, 0.025))[1] == 0.0  # 6 cm out: still holding
    d, g = p(obs(0.07, 0.025))
    assert g == 0.04 and d[2] < 0  # 4 cm out: opening while lowering
    assert p(obs(0.035, 0.025))[1] == 0.04 and p.phase == "release"  # 5 mm: released
    # robosuite-like lag: the pressed fingers barely move for a while; no rise until they
    # opened 8 mm beyond the release-time opening
    moves = [p(obs(0.03, o))[0] for o in (0.025, 0.0251, 0.0253, 0.026, 0.029, 0.0331)]
    assert all(np.allclose(m, 0.0) for m in moves[:-1])
    np.testing.assert_allclose(moves[-1], [0.0, 0.0, 0.02])
    # at most `until_open` steps when the fingers never open
    q = ScriptedLocalPolicy(release_steps=2, until_open=4)
    q.reset("place")
    q.phase = "release"
    ups = [q(obs(0.03, 0.025))[0][2] for _ in range(5)]
    assert ups == [0.0, 0.0, 0.0, 0.02, 0.02]


def test_pipeline_rises_from_a_blocked_start_then_raises_a_blocked_goal(monkeypatch):
    """An 'invalid start' reach makes the pipeline lift the TCP `retreat` x 3 cm and
    replan, then up to `retreat_more` single 3 cm rises; an 'invalid goal' then replans with
    each `goal_rise` in turn (lowest first); a stage whose every reach fails ends the
    episode without a local-policy step."""
    from genjax.deploy.plan import sequencing
    from genjax.deploy.plan.pipeline import PSLPipeline, TabletopScene

    scene = TabletopScene()
    pipe = PSLPipeline(scene, retreat=3, retreat_more=2, goal_rise=(0.02, 0.05))
    statuses = iter(["invalid start"] * 3 + ["invalid goal"] * 3)
    log = []  # ("reach", target_shift, TCP z) | ("rise", dpos)

    def fake_reach(frames, q, label, condition, target_shift=None, **kw):
        shift = None if target_shift is None else np.asarray(target_shift, float).copy()
        log.append(("reach", shift, float(scene.tcp()[2])))
        z = np.zeros(3)
        return sequencing.Reach(label, condition, z, z, np.zeros(7), None, next(statuses))

    move = scene.move_tcp

    def logged_move(dpos, gripper, seq, *rest):
        log.append(("rise", np.asarray(dpos, float).copy()))
        move(dpos, gripper, seq, *rest)

    monkeypatch.setattr(pipe.sequencer, "reach", fake_reach)
    monkeypatch.setattr(scene, "move_tcp", logged_move)
    report = pipe.run_episode(0)
    kinds = [e[0] for e in log]
    assert kinds == ["reach"] + ["rise"] * 3 + ["reach", "rise", "reach", "rise"] + ["reach"] * 3
    for e in log:
        if e[0] == "rise":
            np.testing.assert_allclose(e[1], [0, 0, 0.03])  # each rise: 3 cm straight up
    reaches = [e for e in log if e[0] == "reach"]
    assert all(r[1] is None for r in reaches[:4])  # start rises keep the goal
    assert reaches[3][2] - reaches[0][2] > 0.1  # and really lift the TCP (5 x 3 cm asked)
    np.testing.assert_allclose(reaches[4][1], [0, 0, 0.02])  # then the goal 2 cm higher,
    np.testing.assert_allclose(reaches[5][1], [0, 0, 0.05])  # then 5 cm
    assert reaches[5][2] == pytest.approx(reaches[3][2])  # goal rises do not move the arm
    assert not report.success and report.stages_completed == 0
    assert report.stages[0].reach_status == "invalid goal" and report.stages[0].steps == 0
