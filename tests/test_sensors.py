"""Wrist depth/segmentation: JAX ray caster vs MuJoCo's C `mj_multiRay` on the same scene
(every primitive type + a convex mesh, and the pick scene), image shape/range, and the
student wrapper's one-frame latency and first-frame bookkeeping."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs_mjx.core.env import Env, State
from envs_mjx.robots.panda.model import MENAGERIE_HOME, panda_spec
from envs_mjx.sensors import (
    CameraConfig,
    ReferenceRenderer,
    StudentObsWrapper,
    make_ray_scene,
    pixel_directions,
    render,
)

G = mujoco.mjtGeom


def _mjx_data(m, d):
    return mjx.forward(mjx.put_model(m), mjx.put_data(m, d))


def test_pixel_directions_intrinsics():
    d, f = pixel_directions(84, 84, 46.0)
    # f = 42 / tan(23 deg) = 98.95 px; the top-left pixel centre is (-41.5, +41.5) / f.
    assert f == pytest.approx(42.0 / np.tan(np.radians(23.0)), rel=1e-6)
    np.testing.assert_allclose(d[0], [-41.5 / f, 41.5 / f, -1.0], rtol=1e-6)
    np.testing.assert_allclose(d[-1], [41.5 / f, -41.5 / f, -1.0], rtol=1e-6)


@pytest.fixture(scope="module")
def primitive_scene():
    """A camera looking down at one geom of every type on a plane (no robot). contype 1 and
    conaffinity 0 everywhere: rendered (collision geoms) but no pair collides, so MJX's
    missing cylinder-box collision function is never needed."""
    spec = mujoco.MjSpec()
    spec.default.geom.contype, spec.default.geom.conaffinity = 1, 0
    wb = spec.worldbody
    wb.add_geom(name="floor", type=G.mjGEOM_PLANE, size=[1.0, 1.0, 0.01])
    parts = [
        ("sphere", G.mjGEOM_SPHERE, [0.03, 0, 0], (-0.06, -0.06)),
        ("capsule", G.mjGEOM_CAPSULE, [0.02, 0.03, 0], (0.0, -0.07)),
        ("cylinder", G.mjGEOM_CYLINDER, [0.025, 0.02, 0], (0.07, -0.05)),
        ("ellipsoid", G.mjGEOM_ELLIPSOID, [0.03, 0.02, 0.015], (-0.07, 0.05)),
        ("box", G.mjGEOM_BOX, [0.02, 0.03, 0.025], (0.06, 0.06)),
    ]
    for name, t, size, (x, y) in parts:
        b = wb.add_body(name=name, pos=[x, y, 0.04], quat=[0.9, 0.3, 0.2, 0.1])
        b.add_freejoint()
        b.add_geom(name=f"{name}_geom", type=t, size=size)
    # An irregular convex mesh as the segmentation target.
    rng = np.random.default_rng(0)
    verts = rng.normal(size=(20, 3)) * np.array([0.03, 0.02, 0.02])
    spec.add_mesh(name="rock", uservert=verts.reshape(-1).tolist())
    b = wb.add_body(name="object", pos=[0.0, 0.01, 0.03])
    b.add_freejoint()
    b.add_geom(name="rock_geom", type=G.mjGEOM_MESH, meshname="rock")
    wb.add_camera(name="cam", pos=[0.0, 0.0, 0.25], fovy=46.0)  # looks down -z
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d


def test_primitive_parity_with_mujoco(primitive_scene):
    m, d = primitive_scene
    cfg = CameraConfig(camera="cam", height=48, width=48, far=0.30, target_body="object")
    scene = make_ray_scene(m, cfg)
    assert len(scene.geom_ids) == 7
    depth, seg = jax.jit(lambda dd: render(scene, dd))(_mjx_data(m, d))
    depth, seg = np.asarray(depth), np.asarray(seg)
    ref_depth, ref_seg = ReferenceRenderer(m, scene)(d)
    assert depth.shape == seg.shape == (48, 48)
    assert 0.0 <= depth.min() and depth.max() <= 1.0
    # The floor is 0.25 m below the camera: z-depth 0.25 / 0.30 = 0.8333 where nothing else is.
    assert np.isclose(depth, 0.25 / 0.30, atol=1e-4).mean() > 0.3
    assert depth.min() < 0.7  # the geoms are closer than the floor
    close = np.abs(depth - ref_depth) < 1e-3
    assert close.mean() > 0.995, np.abs(depth - ref_depth).max()  # edge pixels may flip
    assert 0.02 < ref_seg.mean() < 0.2  # the target rock is in view
    assert (seg != ref_seg).mean() < 0.005


def test_auto_target_is_the_object_else_the_handle():
    # pick/place segment the free 'object'; grasp_handle/open/close models have none, and
    # their target is the 'handle' body (ManipGen's handle mask).
    def model(body):
        spec = mujoco.MjSpec()
        w = spec.worldbody
        w.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.1])
        b = w.add_body(name=body, pos=[0, 0, 0.05])
        b.add_joint(type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0])  # MJX needs a dof
        b.add_geom(size=[0.02, 0.02, 0.02])
        w.add_camera(name="cam", pos=[0.0, 0.0, 0.25], fovy=46.0)
        return spec.compile()

    cfg = CameraConfig(camera="cam", height=16, width=16)
    assert cfg.target_body == "auto"
    assert make_ray_scene(model("object"), cfg).config.target_body == "object"
    scene = make_ray_scene(model("handle"), cfg)
    assert scene.config.target_body == "handle"
    m = model("handle")
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    _, seg = render(scene, _mjx_data(m, d))
    assert 0.0 < float(np.asarray(seg).mean()) < 0.5  # the handle box is the target
    with pytest.raises(ValueError, match="^target_body: 'auto' found none"):
        make_ray_scene(model("door"), cfg)


@pytest.fixture(scope="module")
def pick_frames(pick_env):
    scene = make_ray_scene(pick_env.mj_model)
    states = jax.jit(jax.vmap(pick_env.reset))(jax.random.split(jax.random.PRNGKey(0), 4))
    depth, seg = jax.jit(jax.vmap(lambda d: render(scene, d)))(states.data)
    return scene, states, np.asarray(depth), np.asarray(seg)


@pytest.mark.slow  # builds the pick env and compiles its reset (minutes on 2 busy cores)
def test_pick_render_shape_range_and_parity(pick_env, pick_frames):
    scene, states, depth, seg = pick_frames
    assert depth.shape == seg.shape == (4, 84, 84)
    assert depth.min() >= 0.0 and depth.max() <= 1.0
    assert set(np.unique(seg)) <= {0.0, 1.0}
    m = pick_env.mj_model
    ref = ReferenceRenderer(m, scene)
    ok = np.asarray(states.info["ik_error"]) < 1e-2  # start pose reached: object in view
    assert ok.any()
    for i in range(4):
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(states.data.qpos[i])
        d.mocap_pos[:] = np.asarray(states.data.mocap_pos[i])
        d.mocap_quat[:] = np.asarray(states.data.mocap_quat[i])
        mujoco.mj_forward(m, d)
        rd, rs = ref(d)
        assert (np.abs(depth[i] - rd) < 1e-3).mean() > 0.995
        assert (seg[i] != rs).mean() < 0.005
        if ok[i]:
            assert seg[i].mean() > 0.01  # the gripper points at the object: it is seen
            assert depth[i].min() < 0.9


class _PandaScene(Env):
    """Panda above a free box: `policy_step` is one mjx.step with joint torques = action."""

    def __init__(self):
        spec, _ = panda_spec("auto")
        spec.worldbody.add_geom(name="table", type=G.mjGEOM_PLANE, size=[1, 1, 0.01])
        b = spec.worldbody.add_body(name="object", mocap=True, pos=[0.55, 0.0, 0.03])
        b.add_geom(name="box", type=G.mjGEOM_BOX, size=[0.03, 0.03, 0.03])
        self.mj_model = m = spec.compile()
        self.mjx_model = mjx.put_model(m)
        q = np.array(m.qpos0)
        q[:7] = MENAGERIE_HOME
        d = mujoco.MjData(m)
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        cam = m.camera("wrist_cam").id
        # The box sits 0.2 m along the camera's optical axis (-z of the camera frame).
        self.box = d.cam_xpos[cam] - 0.2 * d.cam_xmat[cam].reshape(3, 3)[:, 2]
        self.q0 = jnp.asarray(q, jnp.float32)

    def reset(self, key):
        d = mjx.make_data(self.mjx_model)
        d = d.replace(qpos=self.q0, mocap_pos=jnp.asarray(self.box, jnp.float32)[None])
        d = mjx.forward(self.mjx_model, d)
        return State(
            data=d,
            obs=jnp.zeros(1),
            reward=jnp.zeros(()),
            done=jnp.zeros(()),
            metrics={},
            info={"rng": key},
        )

    def policy_step(self, state, action):
        d = state.data.replace(ctrl=jnp.zeros(self.mjx_model.nu).at[:7].set(action))
        return state.replace(data=mjx.step(self.mjx_model, d))

    @property
    def action_size(self):
        return 7


@pytest.mark.slow  # compiles a Panda mjx.step (~1 min on 2 busy cores)
def test_student_wrapper_latency_and_first_frame():
    env = StudentObsWrapper(_PandaScene())
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    s0 = reset(jax.random.PRNGKey(0))
    st0 = s0.info["student"]
    assert st0["depth"].shape == (84, 84) and st0["proprio"].shape == (15,)
    f0 = np.asarray(st0["depth"])
    assert f0.min() == pytest.approx((0.2 - 0.03) / 0.3, abs=0.01)  # the box top face
    assert 0.05 < float(st0["seg0"].mean()) < 0.9
    np.testing.assert_allclose(np.asarray(st0["proprio"][:3]), 0.0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(st0["proprio"][3:9]), [1, 0, 0, 0, 1, 0], atol=1e-5)
    push = jnp.array([0.0, 40.0, 0.0, 30.0, 0.0, 0.0, 0.0])  # big torques: the view moves
    s1 = step(s0, push)
    s2 = step(s1, push)
    s3 = step(s2, push)
    # One frame of latency: at step t the student sees the frame rendered after step t-1.
    np.testing.assert_array_equal(np.asarray(s1.info["student"]["depth"]), f0)
    frame1 = np.asarray(render(env.scene, s1.data)[0])
    np.testing.assert_array_equal(np.asarray(s2.info["student"]["depth"]), frame1)
    frame2 = np.asarray(render(env.scene, s2.data)[0])
    np.testing.assert_array_equal(np.asarray(s3.info["student"]["depth"]), frame2)
    assert not np.array_equal(frame2, f0)  # the camera moved, so the lag is observable
    # First-frame depth and mask are kept; the pose is relative to the first TCP frame.
    np.testing.assert_array_equal(np.asarray(s3.info["student"]["depth0"]), f0)
    np.testing.assert_array_equal(np.asarray(s3.info["student"]["seg0"]), np.asarray(st0["seg0"]))
    assert np.linalg.norm(np.asarray(s3.info["student"]["proprio"][:3])) > 1e-4
