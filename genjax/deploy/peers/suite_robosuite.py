"""robosuite 1.5 peer (runs in the robosuite venv): Panda with robosuite's default OSC_POSE
composite controller at 20 Hz, sparse task success (`_check_success`). Observation: the
flat `robot0_proprio-state` + `object-state`. RAPS low level: OSC delta actions (0.05 m and
0.5 rad per unit) towards the primitive's target; gripper -1 open / +1 closed (robosuite)."""

from __future__ import annotations

import numpy as np
from server import orientation_error

TASKS = (
    "Lift",
    "Door",
    "PickPlaceCan",
    "PickPlaceBread",
    "PickPlaceMilk",
    "PickPlaceCereal",
    "NutAssemblyRound",
    "NutAssemblySquare",
    "NutAssembly",
    "PickPlace",  # all four objects; PSL's two-object tasks judge success on a subset
)
POS_SCALE, ROT_SCALE = 0.05, 0.5  # OSC_POSE output_max per unit action


# ------------------------------------------------------------------------------------------
# PSL (thesis ch.3) observation and sequencing ops, served as `op_<name>` (see server.py).
# Cameras are robosuite's own (offscreen MuJoCo GL renderer); depth is converted to metres
# with robosuite's `camera_utils.get_real_depth_map` formula (that module imports h5py, which
# the peer pins do not carry, so the two lines are restated here); intrinsics/extrinsics are
# given in the OpenCV convention of `genjax.deploy.plan.perception` (pixel centres at integer
# (u, v), +z forward, camera-to-world 4x4). Segmentation is robosuite's "element" (geom)
# segmentation turned into MuJoCo body ids.

PSL_CAMERAS = ("agentview", "birdview")
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])
_KP = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
_KD = np.array([50.0, 50.0, 50.0, 20.0, 20.0, 20.0, 10.0])


def real_depth(model, depth_buffer: np.ndarray) -> np.ndarray:
    """robosuite `get_real_depth_map`: OpenGL depth buffer in [0, 1] -> z-depth (m)."""
    extent = model.stat.extent
    near, far = model.vis.map.znear * extent, model.vis.map.zfar * extent
    return near / (1.0 - depth_buffer * (1.0 - near / far))


def camera_k(fovy_deg: float, width: int, height: int) -> np.ndarray:
    f = 0.5 * height / np.tan(np.radians(fovy_deg) / 2)
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def camera_to_world(cam_pos, cam_mat) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = np.asarray(cam_mat, float).reshape(3, 3) @ _MJ_TO_CV
    t[:3, 3] = cam_pos
    return t


class PSLMixin:
    """PSL ops of the robosuite peer (mixed into `Peer`)."""

    def _psl_setup(self, cameras, size, success_objects=None) -> None:
        self.psl_cameras = tuple(cameras or PSL_CAMERAS)
        self.psl_size = tuple(size or (128, 128))  # (height, width)
        self.success_objects = tuple(success_objects or ())

    def success(self) -> bool:
        """robosuite's `_check_success()`; with `success_objects` (PickPlace) only those
        objects' entries of the `objects_in_bins` it computes (in its bin, gripper away)."""
        ok = bool(self.env._check_success())
        if not self.success_objects:
            return ok
        ids = [self.env.object_to_id[n.lower()] for n in self.success_objects]
        return all(bool(self.env.objects_in_bins[i]) for i in ids)

    def op_psl_scene(self, req, arrays):
        """Static scene facts: body names by id, robot body ids, base pose, table height."""
        m, d = self.env.sim.model, self.env.sim.data
        names = [m.body_id2name(i) or "" for i in range(m.nbody)]
        base = m.body_name2id("robot0_base")
        robot = [
            i
            for i, n in enumerate(names)
            if n.startswith(("robot0_", "gripper0_", "fixed_mount0_"))
        ]
        hdr = {
            "bodies": names,
            "robot_bodies": robot,
            "base_pos": [float(x) for x in d.body_xpos[base]],
            "base_rot": [float(x) for x in d.body_xmat[base]],
            "table_top": float(getattr(self.env, "table_offset", [0, 0, 0.8])[2])
            if hasattr(self.env, "table_offset")
            else float(getattr(self.env, "bin2_pos", [0, 0, 0.8])[2]),
            "cameras": list(self.psl_cameras),
            "size": list(self.psl_size),
        }
        for key in ("bin1_pos", "bin2_pos", "bin_size"):  # PickPlace geometry (tests only)
            if hasattr(self.env, key):
                hdr[key] = [float(x) for x in getattr(self.env, key)]
        if hasattr(self.env, "target_bin_placements"):
            hdr["target_bin_placements"] = np.asarray(self.env.target_bin_placements).tolist()
            hdr["object_to_id"] = dict(self.env.object_to_id)
        return hdr, {}

    def _robot_state(self) -> dict:
        m, d = self.env.sim.model, self.env.sim.data
        r = self.robot
        g = r._ref_gripper_joint_pos_indexes["right"]
        hand = m.body_name2id("robot0_right_hand")
        pos, rot = self.ee_pose()
        return {
            "q": [float(x) for x in d.qpos[r._ref_joint_pos_indexes]],
            "gripper_q": [float(x) for x in d.qpos[g]],
            "hand_pos": [float(x) for x in d.xpos[hand]],
            "hand_rot": [float(x) for x in d.xmat[hand]],
            "eef_pos": [float(x) for x in pos],
            "eef_rot": [float(x) for x in rot.reshape(-1)],
            "success": self.success(),
        }

    def op_psl_obs(self, req, arrays):
        """RGB-D + body segmentation per camera, and the robot's state."""
        sim = self.env.sim
        h, w = self.psl_size
        out = {}
        cams = req.get("cameras")
        for cam in self.psl_cameras if cams is None else cams:
            cid = sim.model.camera_name2id(cam)
            rgb, depth = sim.render(w, h, camera_name=cam, depth=True)
            seg = sim.render(w, h, camera_name=cam, segmentation=True)
            geom = np.where(seg[..., 0] == 5, seg[..., 1], -1)  # mjOBJ_GEOM = 5
            body = np.where(geom >= 0, sim.model.geom_bodyid[np.maximum(geom, 0)], -1)
            # robosuite renders bottom-up: flip to row 0 at the top (OpenCV)
            out[f"{cam}_depth"] = real_depth(sim.model, depth[::-1]).astype(np.float32)
            out[f"{cam}_body"] = body[::-1].astype(np.int32)
            out[f"{cam}_k"] = camera_k(float(sim.model.cam_fovy[cid]), w, h)
            out[f"{cam}_ext"] = camera_to_world(sim.data.cam_xpos[cid], sim.data.cam_xmat[cid])
            if req.get("rgb"):
                out[f"{cam}_rgb"] = np.ascontiguousarray(rgb[::-1]).astype(np.uint8)
        state = self._robot_state()
        if req.get("true_bodies"):  # ground truth for tests/diagnostics, never for control
            d = sim.data
            m = sim.model
            state["true_pos"] = {  # a body's position, or a site's (e.g. a nut's handle)
                n: [float(x) for x in (d.body_xpos[m.body_name2id(n)] if n in m.body_names
                                       else d.site_xpos[m.site_name2id(n)])]
                for n in req["true_bodies"]
            }  # fmt: skip
        if req.get("true_joints"):  # joint positions (e.g. a door's hinge), diagnostics only
            m, d = sim.model, sim.data
            state["true_qpos"] = {n: float(d.qpos[m.get_joint_qpos_addr(n)])
                                  for n in req["true_joints"]}  # fmt: skip
        return state, out

    def op_psl_wrist(self, req, arrays):
        """The learned skills' wrist camera: z-depth (m) and body ids at `size` [h, w] from a
        camera at `mount_pos` [3] / `mount_quat` [4] (wxyz, MuJoCo camera axes) in
        `robot0_right_hand`, vertical FOV `fovy` (deg); with `hide_robot` the arm's and
        gripper's geoms are left out of the render (the MJX student's camera sees no robot).
        robosuite's `robot0_eye_in_hand` camera sits in that body (pos 0.05 0 0, fovy 75,
        turned 90 deg about its axis from ours); its model pose and FOV are set to the mount
        given (nothing else renders it here: `use_camera_obs` is off). Also the arm's
        joint velocities `qd` [7] (rad/s) with the robot state."""
        sim, r = self.env.sim, self.robot
        m, d = sim.model, sim.data
        cid = m.camera_name2id("robot0_eye_in_hand")
        if m.cam_bodyid[cid] != m.body_name2id("robot0_right_hand"):
            raise RuntimeError("psl_wrist: robot0_eye_in_hand is not on robot0_right_hand")
        m.cam_pos[cid] = np.asarray(req["mount_pos"], float)
        m.cam_quat[cid] = np.asarray(req["mount_quat"], float)
        m.cam_fovy[cid] = float(req["fovy"])
        import mujoco

        mujoco.mj_camlight(m._model, d._data)  # the camera's world pose from the new mount
        h, w = (int(x) for x in req["size"])
        hidden = None
        if req.get("hide_robot", True):
            if not hasattr(self, "_robot_geoms"):
                names = [m.body_id2name(i) or "" for i in range(m.nbody)]
                robot = {i for i, n in enumerate(names) if n.startswith(("robot0_", "gripper0_"))}
                self._robot_geoms = np.flatnonzero(np.isin(m.geom_bodyid, list(robot)))
            hidden = np.array(m.geom_group[self._robot_geoms])
            m.geom_group[self._robot_geoms] = 5  # a group robosuite's render option hides
        try:
            _, depth = sim.render(w, h, camera_name="robot0_eye_in_hand", depth=True)
            seg = sim.render(w, h, camera_name="robot0_eye_in_hand", segmentation=True)
        finally:
            if hidden is not None:
                m.geom_group[self._robot_geoms] = hidden
        geom = np.where(seg[..., 0] == 5, seg[..., 1], -1)  # mjOBJ_GEOM = 5
        body = np.where(geom >= 0, m.geom_bodyid[np.maximum(geom, 0)], -1)
        state = self._robot_state()
        state["qd"] = [float(x) for x in d.qvel[r._ref_joint_vel_indexes]]
        out = {
            "wrist_depth": real_depth(m, depth[::-1]).astype(np.float32),  # row 0 at the top
            "wrist_body": body[::-1].astype(np.int32),
            "wrist_ext": camera_to_world(d.cam_xpos[cid], d.cam_xmat[cid]),
        }
        return state, out

    def op_psl_track(self, req, arrays):
        """Tracks a joint path [T, 7] (rad) with a joint PD + gravity compensation on the arm's
        torque actuators (the gripper holds `gripper`: -1 open / +1 closed, or its last
        command when absent), densified to `resolution` rad
        per waypoint with `steps_per` physics steps each, then `settle` steps at the end, and
        with `settle_tol` (rad) up to `settle_max` more (in 50-step chunks) until every joint
        is within it of the goal (the wrist, KP 50 under its 12 Nm limit, turns ~1.3 rad/s:
        a 2.8 rad unwinding ended 1 rad short after the path and 400 settle steps)."""
        sim, r = self.env.sim, self.robot
        m, d = sim.model, sim.data
        qi, vi = r._ref_joint_pos_indexes, r._ref_joint_vel_indexes
        act = r._ref_arm_joint_actuator_indexes
        lo, hi = m.actuator_ctrlrange[act, 0], m.actuator_ctrlrange[act, 1]
        path = np.asarray(arrays["path"], float).reshape(-1, 7)
        if req.get("gripper") is not None:  # -1 open / +1 closed, held while tracking
            g = float(np.sign(req["gripper"]) or -1.0)
            grip = r.gripper["right"]
            grip.current_action = np.array([-g, g])  # the Panda gripper's integrated command
            ga = r._ref_joint_gripper_actuator_indexes["right"]
            glo, ghi = m.actuator_ctrlrange[ga, 0], m.actuator_ctrlrange[ga, 1]
            d.ctrl[ga] = (glo + ghi) / 2 + (ghi - glo) / 2 * grip.current_action
        res, steps_per = float(req.get("resolution", 0.04)), int(req.get("steps_per", 8))

        def hold(target, n):
            for _ in range(n):
                tau = _KP * (target - d.qpos[qi]) - _KD * d.qvel[vi] + d.qfrc_bias[vi]
                d.ctrl[act] = np.clip(tau, lo, hi)
                sim.step()

        for a, b in zip(path[:-1], path[1:], strict=True):
            k = max(1, int(np.ceil(np.max(np.abs(b - a)) / res)))
            for t in np.arange(1, k + 1) / k:
                hold(a + t * (b - a), steps_per)
        hold(path[-1], int(req.get("settle", 150)))
        tol, extra = req.get("settle_tol"), int(req.get("settle_max", 0))
        while tol is not None and extra > 0 and np.abs(path[-1] - d.qpos[qi]).max() > tol:
            hold(path[-1], min(50, extra))
            extra -= 50
        sim.forward()
        self._controller_at_current()
        return self._robot_state(), {}

    def _controller_at_current(self) -> None:
        """OSC's nullspace posture and goal at the current joints/pose: a reached posture is
        not pulled back towards robosuite's initial joints on the next `step`."""
        q = np.array(self.env.sim.data.qpos[self.robot._ref_joint_pos_indexes])
        for c in self.robot.composite_controller.part_controllers.values():
            if hasattr(c, "update_initial_joints") and len(getattr(c, "joint_index", q)) == 7:
                c.update(force=True)
                c.update_initial_joints(q)  # OSC's also resets its goal to the current pose

    def op_psl_set_joints(self, req, arrays):
        """Teleports the arm to joints q [7] (qpos + forward, zero velocity): the documented
        alternative to tracking for a planned reach."""
        sim, r = self.env.sim, self.robot
        sim.data.qpos[r._ref_joint_pos_indexes] = np.asarray(arrays["q"], float)
        sim.data.qvel[r._ref_joint_vel_indexes] = 0.0
        sim.forward()
        self._controller_at_current()
        return self._robot_state(), {}


class Peer(PSLMixin):
    def __init__(self, task: str, seed: int, render, psl: dict | None = None):
        """`psl`: {"cameras": [...], "size": [h, w]} enables the PSL ops (offscreen GL)."""
        import robosuite

        if task not in TASKS:
            raise ValueError(f"task: robosuite task {task!r} not in {TASKS}")
        self.task, self.size = task, tuple(render) if render else None
        kw = dict(
            robots="Panda",
            has_renderer=False,
            has_offscreen_renderer=bool(render) or psl is not None,
            use_camera_obs=False,
            reward_shaping=False,
            control_freq=20,
            horizon=100000,
            ignore_done=True,
            hard_reset=False,
        )
        try:
            self.env = robosuite.make(task, seed=seed, **kw)
        except TypeError:  # older signature without seed
            self.env = robosuite.make(task, **kw)
        self.robot = self.env.robots[0]
        site = self.robot.eef_site_id
        self.site = site["right"] if isinstance(site, dict) else site
        self.obs = self._flat(self.env.reset())
        self._psl_setup(*((psl or {}).get(k) for k in ("cameras", "size", "success_objects")))

    def describe(self) -> dict:
        return {
            "obs_size": int(self.obs.size),
            "action_size": int(self.env.action_dim),
            "max_episode_steps": 500,
            "dt": 1.0 / 20,
        }

    @staticmethod
    def _flat(o: dict) -> np.ndarray:
        return np.concatenate([o["robot0_proprio-state"], o.get("object-state", np.zeros(0))])

    def reset(self, seed: int) -> np.ndarray:
        """Episode `seed` whatever came before: robosuite 1.5's placement samplers draw
        from the env's own `rng` (a Generator they hold a reference to, so it is re-seeded
        in place); older code used the global generator."""
        np.random.seed(seed)
        rng = getattr(self.env, "rng", None)
        if isinstance(rng, np.random.Generator):
            rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        self.obs = self._flat(self.env.reset())
        return self.obs

    def step(self, action: np.ndarray):
        o, r, done, _ = self.env.step(np.clip(action, -1.0, 1.0))
        self.obs = self._flat(o)
        return self.obs, float(r), self.success(), False

    def ee_pose(self):
        d = self.env.sim.data
        return np.array(d.site_xpos[self.site]), np.array(d.site_xmat[self.site]).reshape(3, 3)

    def low_level(self, target_pos, target_rot, grip):
        pos, rot = self.ee_pose()
        a = np.zeros(self.env.action_dim)
        a[:3] = np.clip((target_pos - pos) / POS_SCALE, -1, 1)
        a[3:6] = np.clip(orientation_error(target_rot, rot) / ROT_SCALE, -1, 1)
        a[-1] = -grip
        return self.step(a)

    def render(self) -> np.ndarray:
        h, w = self.size or (128, 128)
        return self.env.sim.render(camera_name="frontview", width=w, height=h)[::-1]
