"""PSL in robosuite with learned local policies (`genjax.deploy.plan.learned_skills`).

Default tests: the student observation builder (golden numbers, and equality with the MJX
`StudentObsWrapper` on the same raw frames), the condition -> skill choice, skills-folder
errors and the policy's phases with a real exported (freshly initialised) student. Slow
tests run the robosuite peer (skipped with the install command when its venv is absent)."""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs_mjx.core.config import ConfigError
from envs_mjx.core.env import Env, State
from envs_mjx.robots.panda.kinematics import PandaKinematics, axis_angle_to_mat
from envs_mjx.sensors.camera import CameraConfig, make_ray_scene, render
from envs_mjx.sensors.student import PROPRIO_SIZE, StudentObsWrapper, student_image
from genjax.deploy import peers
from genjax.deploy.plan import learned_skills as L
from genjax.deploy.plan import robosuite_scene as R

SMALL = dict(widths=(8, 16), blocks=(1, 1), stem_width=8, stem_pool=False, norm_groups=4,
             keypoints=8, mlp_hidden=(32, 32))  # fmt: skip


def export_fresh_students(root, skills=("pick",)) -> str:
    """A freshly initialised small student per skill, written by the real export code."""
    from genjax.imitation.dagger import Student, export_student
    from genjax.nets.resnet import ResNetConfig, VisuomotorPolicy

    net, cam = ResNetConfig(**SMALL), CameraConfig()
    st = Student(VisuomotorPolicy(net, 6), (cam.height, cam.width, 3), PROPRIO_SIZE, 6, 76)
    params = st.init(jax.random.PRNGKey(0))
    for s in skills:
        export_student(os.path.join(root, s), st, params, net, platforms=("cpu",),
                       metadata={"skill": s, "camera": dataclasses.asdict(cam)})  # fmt: skip
    return str(root)


@pytest.fixture(scope="module")
def skills_dir(tmp_path_factory):
    return export_fresh_students(tmp_path_factory.mktemp("skills"), ("pick",))


# ------------------------------------------------------------------ observation builder


class _FramesEnv(Env):
    """Our Panda over a floor with a box `object` under the wrist camera; `reset` and each
    `policy_step` put the arm at the next (q, qd) of `states` (CPU MuJoCo forward ->
    `mjx.put_data`): the raw inputs of the MJX student path."""

    def __init__(self, states):
        from envs_mjx.robots.panda.model import MENAGERIE_HOME, panda_spec

        spec, _ = panda_spec()
        m0 = spec.compile()
        kin = PandaKinematics.from_model(m0)
        p, r = (np.asarray(x, float) for x in kin.fk(np.asarray(MENAGERIE_HOME, np.float32)))
        wb = spec.worldbody
        # camera 0.07 m behind the TCP (hand z: 0.1 - 0.03); the box top 0.03 m past the TCP
        # (z-depth 0.10 m), the floor 0.25 m past it (0.32 m: beyond the 0.30 m clamp)
        wb.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1],
                    pos=list(p + 0.25 * r[:, 2]))  # fmt: skip
        b = wb.add_body(name="object", pos=list(p + 0.05 * r[:, 2]))
        b.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.02, 0.03, 0.02])
        self.mj_model = spec.compile()
        self.kin = PandaKinematics.from_model(self.mj_model)
        self.states = list(states)

    def _state(self, i: int, info: dict) -> State:
        m, d = self.mj_model, mujoco.MjData(self.mj_model)
        q, qd = self.states[i]
        d.qpos[self.kin.qpos_adr], d.qvel[self.kin.dof_adr] = q, qd
        mujoco.mj_forward(m, d)
        z = np.zeros(())
        return State(mjx.put_data(m, d), np.zeros(1), z, z, {}, {**info, "i": i})

    def reset(self, key):
        return self._state(0, {"rng": key})

    def policy_step(self, state, action):
        return self._state(int(state.info["i"]) + 1, dict(state.info))

    @property
    def action_size(self) -> int:
        return 6


def test_wrist_images_and_proprio_golden():
    # depth = min(z, 0.3) / 0.3; seg = target where z < 0.3
    z = np.array([[0.12, 0.15], [0.30, 0.50]], np.float32)
    target = np.array([[True, False], [True, True]])
    depth, seg = L.wrist_images(z, target, 0.30)
    np.testing.assert_allclose(depth, [[0.4, 0.5], [1.0, 1.0]], atol=1e-7)
    np.testing.assert_array_equal(seg, [[1.0, 0.0], [0.0, 0.0]])
    assert depth.dtype == seg.dtype == np.float32

    from envs_mjx.robots.panda.model import MENAGERIE_HOME
    from genjax.planning.collision import default_kinematics

    b = L.StudentObsBuilder(default_kinematics(), CameraConfig())
    assert b.far == 0.30
    q0 = np.asarray(MENAGERIE_HOME, float)
    z0, z1 = np.full((84, 84), 0.2, np.float32), np.full((84, 84), 0.6, np.float32)
    s0 = b(z0, z0 < 1, q0, np.zeros(7))
    np.testing.assert_allclose(s0["proprio"], [0, 0, 0, 1, 0, 0, 0, 1, 0] + [0] * 6, atol=1e-6)
    # joint 7 turns the hand about its own z axis, on which the TCP lies: the TCP stays put,
    # the relative rotation is rot_z(0.3) in the first TCP frame, the twist (0, 0, 2) rad/s
    q1 = q0 + np.array([0, 0, 0, 0, 0, 0, 0.3])
    s1 = b(z1, np.zeros((84, 84), bool), q1, np.array([0, 0, 0, 0, 0, 0, 2.0]))
    c, s = np.cos(0.3), np.sin(0.3)
    golden = [0, 0, 0, c, s, 0, -s, c, 0, 0, 0, 0, 0, 0, 2.0]
    np.testing.assert_allclose(s1["proprio"], golden, atol=2e-6)
    assert s1["proprio"].shape == (PROPRIO_SIZE,) and s1["proprio"].dtype == np.float32
    # one frame of latency; the first frame's depth and mask are kept
    np.testing.assert_allclose(s1["depth"], 0.2 / 0.3, atol=1e-6)
    np.testing.assert_allclose(s1["depth0"], 0.2 / 0.3, atol=1e-6)
    assert s1["seg0"].sum() == 84 * 84
    s2 = b(z0, z0 < 1, q1, np.zeros(7))
    np.testing.assert_allclose(s2["depth"], 1.0)  # frame 1's 0.6 m, clamped
    assert student_image(s2).shape == (84, 84, 3)


def test_builder_equals_the_mjx_student_path():
    """Raw frames as the peer returns them (z-depth m + target mask; here the MJX ray caster
    with a 100 m clamp) through `StudentObsBuilder` == `StudentObsWrapper` on the same
    states (depth with latency, depth0, seg0, proprio)."""
    from envs_mjx.robots.panda.model import MENAGERIE_HOME

    home = np.asarray(MENAGERIE_HOME, float)
    states = [(home, np.zeros(7)),
              (home + [0.03, -0.04, 0.02, 0.05, 0.0, 0.06, 0.3], [0.1, -0.2, 0.0, 0.3, 0.1, 0.0, 0.5]),
              (home + [0.06, -0.02, 0.04, 0.08, 0.05, 0.02, -0.2], [0.0, 0.1, -0.1, 0.0, 0.2, 0.1, -0.4])]  # fmt: skip
    env = _FramesEnv(states)
    wrapped = StudentObsWrapper(env)
    raw = make_ray_scene(env.mj_model, CameraConfig(far=100.0))
    builder = L.StudentObsBuilder(env.kin, CameraConfig())
    st = wrapped.reset(jax.random.PRNGKey(0))
    for i in range(len(states)):
        if i:
            st = wrapped.policy_step(st, np.zeros(6))
        z100, seg100 = (np.asarray(x) for x in render(raw, st.data))
        mine = builder(100.0 * z100, seg100 > 0, *states[i])
        ref = {k: np.asarray(v) for k, v in st.info["student"].items()}
        for k in ("depth", "depth0", "seg0"):
            np.testing.assert_allclose(mine[k], ref[k], atol=2e-6, err_msg=f"{k} step {i}")
        np.testing.assert_allclose(mine["proprio"], ref["proprio"], atol=1e-5, err_msg=f"step {i}")
    assert 0 < ref["seg0"].sum() < 84 * 84  # the box in view, the floor beyond the clamp
    assert ref["depth0"].min() < 0.5 and ref["depth0"].max() == 1.0
    assert not np.allclose(ref["depth"], ref["depth0"])  # frame 1 (moved) shown at step 2


def test_wrist_mount_is_our_panda_wrist_cam():
    from envs_mjx.robots.panda.model import panda_spec

    spec, _ = panda_spec()
    m = spec.compile()
    cam = m.camera("wrist_cam")
    assert m.body(int(cam.bodyid[0])).name == "hand"
    np.testing.assert_allclose(cam.pos, L.WRIST_MOUNT_POS, atol=1e-9)
    np.testing.assert_allclose(cam.quat, L.WRIST_MOUNT_QUAT, atol=1e-9)
    assert float(m.cam_fovy[cam.id]) == L.WRIST_FOVY == 46.0


# ------------------------------------------------------------------ skill choice, loading


def test_skill_choice_per_condition():
    assert [L.skills_for(c) for c in ("grasp", "place", "open", "close", "turn", "push")] == [
        ("pick",), ("place",), ("open",), ("close",), ("open",), ("close",)]  # fmt: skip
    assert L.skills_for("grasp", handle=True) == ("grasp_handle", "open")
    with pytest.raises(ConfigError, match="condition: no learned skill for 'wave'"):
        L.skills_for("wave")
    assert L.task_skills(R.TASKS["Lift"]) == ("pick",)
    assert L.task_skills(R.TASKS["PickPlaceCanBread"]) == ("pick", "place")
    assert L.task_skills(R.TASKS["Door"]) == ("grasp_handle", "open")


def test_skills_folder_errors(skills_dir, tmp_path, capsys):
    got = L.load_skills(skills_dir, ("pick",))
    assert got["pick"].image_shape == (84, 84, 3)
    assert (got["pick"].pos_scale, got["pick"].rot_scale) == (0.05, 0.05)
    with pytest.raises(ConfigError) as e:
        L.load_skills(skills_dir, ("pick", "place"))
    msg = str(e.value)
    assert "'place'" in msg and "\n" not in msg and msg.startswith("skills:")
    (tmp_path / "pick").mkdir()
    (tmp_path / "pick" / "policy.json").write_text(json.dumps({"metadata": {"skill": "pick"}}))
    with pytest.raises(ConfigError, match="state-based PPO 'pick' expert.*distil it"):
        L.load_skill(str(tmp_path), "pick")
    with pytest.raises(ConfigError, match="is not a directory"):
        L.load_skills(str(tmp_path / "nope"), ("pick",))
    from genjax.deploy.plan.cli import main

    with pytest.raises(SystemExit):  # refused before a peer starts: the plan needs place
        main(["--task", "robosuite:PickPlaceCan", "--skills", skills_dir])
    # the students' deployment fields: typed, validated, refused without students; one line
    for flags, want in ((["--learned.pick_steps", "0"], "pick_steps"),
                        (["--learned.bogus", "1"], "bogus"),
                        (["--skills", "scripted", "--learned.lift", "0.1"], "--skills DIR only")):
        with pytest.raises(SystemExit) as e:
            main(["--task", "robosuite:Lift", "--skills", skills_dir, *flags])
        assert e.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert want in err and err.startswith("genjax psl: error:"), err
    # `missing="scripted"` leaves the absent skills to the scripted policy, but not all of them
    assert list(L.load_skills(skills_dir, ("pick", "place"), missing="scripted")) == ["pick"]
    with pytest.raises(ConfigError, match="holds none of the skill folders"):
        L.load_skills(skills_dir, ("place", "open"), missing="scripted")
    with pytest.raises(ConfigError, match="missing_skills: 'skip'"):
        L.load_skills(skills_dir, ("pick",), missing="skip")


class _Recorder:
    """A `LocalPolicy` that says who it is, with the learned policy's `skills` map."""

    def __init__(self, name, skills=()):
        self.name, self.skills, self.log, self.student_s = name, dict.fromkeys(skills), [], []
        self.resets = []

    def reset(self, condition):
        self.resets.append(condition)

    def __call__(self, obs):
        return self.name


def test_mixed_policy_runs_learned_stages_where_a_student_is():
    learned, scripted = _Recorder("learned", ("pick", "grasp_handle")), _Recorder("scripted")
    mix = L.MixedLocalPolicy(learned, scripted)
    got = []
    for cond, obs in (("grasp", {}), ("place", {}), ("grasp", {"handle": True}), ("grasp", {})):
        mix.reset(cond)
        got.append([mix(obs), mix(obs)])  # the choice holds for the whole stage
    # grasp -> pick (a student); place -> place (none); a handle grasp needs grasp_handle and
    # open, and open has no student: scripted
    assert got == [["learned"] * 2, ["scripted"] * 2, ["scripted"] * 2, ["learned"] * 2]
    assert mix.stage_policies == ["learned", "scripted", "scripted", "learned"]
    assert learned.resets == scripted.resets == ["grasp", "place", "grasp", "grasp"]


def test_learned_policy_phases_and_action_mapping(skills_dir):
    from envs_mjx.robots.panda.model import MENAGERIE_HOME
    from genjax.planning.collision import default_kinematics

    sk = L.load_skills(skills_dir, ("pick",))
    cfg = L.LearnedSkillsConfig(pick_steps=3, grip_steps=2, until_closed=4, lift=0.06)
    pol = L.LearnedLocalPolicy(sk, default_kinematics(), cfg)
    pol.reset("grasp")
    rot = np.asarray(axis_angle_to_mat(np.array([np.pi, 0.0, 0.0])))  # top-down
    z = np.full((84, 84), 0.2, np.float32)
    tgt = np.zeros((84, 84), bool)
    tgt[30:50, 30:50] = True
    q = np.asarray(MENAGERIE_HOME, float)
    obs = dict(tcp=np.array([0.5, 0.0, 0.3]), hand=(np.zeros(3), rot), opening=0.04,
               wrist=dict(z=z, target=tgt, q=q, qd=np.zeros(7)))  # fmt: skip
    ref = L.StudentObsBuilder(default_kinematics(), CameraConfig())
    commanded = []
    for _ in range(3):  # student: its action x (0.05 m, 0.05 rad), gripper open
        stu = ref(z, tgt, q, np.zeros(7))
        a = np.asarray(
            sk["pick"].policy(np.asarray(student_image(stu))[None], stu["proprio"][None])
        )[0]
        dpos, grip, new_rot = pol(obs)
        np.testing.assert_allclose(dpos, 0.05 * a[:3], atol=1e-7)
        np.testing.assert_allclose(new_rot, np.asarray(axis_angle_to_mat(0.05 * a[3:])) @ rot,
                                   atol=1e-6)  # fmt: skip
        assert grip == L.OPEN and np.all(np.abs(a) <= 1.0)
        commanded.append(pytest.approx(float(np.linalg.norm(dpos)), abs=1e-4))
    log = pol.log[-1]
    assert log == {"skill": "pick", "student_steps": 3, "seg0_pixels": 400,
                   "depth_min": pytest.approx(2 / 3), "depth_max": pytest.approx(2 / 3),
                   "commanded_m": commanded}  # fmt: skip
    # scripted close: still, closed, until the fingers stop (2nd step: 0.5 mm -> still)
    for opening in (0.03, 0.0298):
        dpos, grip, r = pol(dict(obs, opening=opening))
        assert grip == L.CLOSED and np.all(dpos == 0) and np.allclose(r, rot)
    dpos, grip, _ = pol(dict(obs, tcp=np.array([0.5, 0.0, 0.31])))  # lift 6 cm from 0.3
    np.testing.assert_allclose(dpos, [0, 0, 0.03])
    assert grip == L.CLOSED and len(pol.student_s) == 3
    # motion_scale: the scene gets that share of the student's step; the log keeps the command
    slow = L.LearnedLocalPolicy(sk, default_kinematics(), dataclasses.replace(cfg, motion_scale=0.15))
    slow.reset("grasp")
    dpos, _, new_rot = slow(obs)
    np.testing.assert_allclose(dpos, 0.15 * 0.05 * a[:3], atol=1e-7)
    np.testing.assert_allclose(new_rot, np.asarray(axis_angle_to_mat(0.15 * 0.05 * a[3:])) @ rot,
                               atol=1e-6)  # fmt: skip
    assert slow.log[-1]["commanded_m"] == [pytest.approx(0.05 * float(np.linalg.norm(a[:3])), abs=1e-4)]


# ------------------------------------------------------------------ robosuite (slow)


def _need_peer():
    if not peers.venv_python("robosuite").exists():
        pytest.skip(f"robosuite venv absent at {peers.peers_root() / 'robosuite'}: "
                    "run `genjax peers install robosuite`")  # fmt: skip


@pytest.mark.slow
def test_peer_wrist_camera_frame_conventions(skills_dir):
    """The wrist camera sits at our mount in robosuite's right hand (= our hand frame): its
    OpenCV extrinsics are the hand rotation and hand + R (0.05, 0, 0.03); the cube fills
    part of the 84 x 84 view from robosuite's start pose, the robot hidden."""
    _need_peer()
    scene = R.RobosuiteScene("Lift")
    try:
        scene.reset(0)
        scene.wrist = L.wrist_request(L.load_skills(skills_dir, ("pick",)))
        f = scene.wrist_frame("red cube")
        hdr, a = scene.env.call("psl_wrist", **scene.wrist)
        hand_r = np.asarray(hdr["hand_rot"]).reshape(3, 3)
        np.testing.assert_allclose(a["wrist_ext"][:3, :3], hand_r, atol=1e-6)
        np.testing.assert_allclose(a["wrist_ext"][:3, 3],
                                   np.asarray(hdr["hand_pos"]) + hand_r @ L.WRIST_MOUNT_POS,
                                   atol=1e-6)  # fmt: skip
        assert f["z"].shape == f["target"].shape == (84, 84)
        robot = set(scene.info["robot_bodies"])
        assert not robot & set(np.unique(f["body"]).tolist())
        n = int(f["target"].sum())
        assert 50 < n < 84 * 84 // 2
        # the cube's top is ~0.22 m from the camera at robosuite's start pose (within 0.30)
        assert 0.15 < float(f["z"][f["target"]].min()) < 0.3
    finally:
        scene.close()


@pytest.mark.slow
def test_psl_lift_learned_episode_end_to_end(skills_dir, tmp_path):
    _need_peer()
    from genjax.deploy.plan.cli import main

    out_path = tmp_path / "learned_lift.json"
    args = ["--task", "robosuite:Lift", "--skills", skills_dir, "--episodes", "1", "--json",
            str(out_path)]  # fmt: skip
    assert main(args) == 0
    out = json.loads(out_path.read_text())
    assert out["local_policy"].startswith("learned") and out["num_stages"] == 1
    assert out["episodes"] == 1 and len(out["episodes_detail"]) == 1
    ep = out["episodes_detail"][0]
    assert isinstance(ep["success"], bool) and 0 <= ep["stages_completed"] <= 1
    assert ep["reach"][0] != "not visible" and 1 <= ep["steps"][0] <= 25
    (pick,) = ep["skills"]
    assert pick["skill"] == "pick" and pick["student_steps"] == 10
    assert pick["seg0_pixels"] > 0  # the cube in the first-frame mask
    assert 0.0 <= pick["depth_min"] <= pick["depth_max"] <= 1.0
    ms = out["per_step_ms"]
    assert ms["student"]["n"] == 10 and ms["wrist_render"]["n"] >= 10
