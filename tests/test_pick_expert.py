"""`PickEnv.expert_action`, the scripted reaching teacher: over the 120-step episode it brings
the TCP to within millimetres of the pre-grasp it targets, its actions inside [-1, 1]."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from envs_mjx.robots.panda.kinematics import orientation_error
from envs_mjx.skills.pick import _GRIPPER_KEYPOINTS

# Slow: compiling the batched pick reset+step (2 clutter, 1 wall) is minutes on a 2-core CPU
# (218 s measured in a cold suite run after tests/test_pick.py, whose programs it does not
# reuse); warm-cache runs take ~45 s.
pytestmark = pytest.mark.slow

B = 4  # the batch size and keys of tests/test_pick.py's `rollout`


def _target_error(env, state):
    """(position m, rotation rad) error of the TCP to the pre-grasp the expert heads for: the
    one nearest in gripper key-point distance (unbatched)."""
    p, r, _, _ = env._tcp(state.data)
    obj_pos, obj_quat = env._object_pose(state.data.qpos)
    gp, gr = env._grasps_world(obj_pos, obj_quat, env._object_id(state.data))
    kp = jnp.asarray(_GRIPPER_KEYPOINTS)
    gk = gp[:, None, :] + jnp.einsum("gij,kj->gki", gr, kp)
    i = jnp.argmin(jnp.mean(jnp.linalg.norm(gk - (p + kp @ r.T)[None], axis=-1), axis=-1))
    # the expert aims at the nearer of the grasp's two half-turn twins (same grasp)
    twin = gr[i] * jnp.array([-1.0, -1.0, 1.0])
    rot_err = jnp.minimum(jnp.linalg.norm(orientation_error(gr[i], r)),
                          jnp.linalg.norm(orientation_error(twin, r)))  # fmt: skip
    return jnp.linalg.norm(p - gp[i]), rot_err


@pytest.fixture(scope="module")
def expert_run(pick_env):
    """Every action of one expert episode [T, B, 6], the target errors after each step
    ([T-1, B] each) and the state after the last step (terminal close+lift, then reset)."""
    benv = envs_mjx.wrap_for_training(pick_env)
    step = jax.jit(benv.step)
    probe = jax.jit(jax.vmap(lambda s: (pick_env.expert_action(s), *_target_error(pick_env, s))))
    s = jax.jit(benv.reset)(jax.random.split(jax.random.PRNGKey(0), B))
    actions, pos_err, rot_err = [], [], []
    for t in range(pick_env.episode_length):
        a, dp, dr = probe(s)
        actions.append(np.asarray(a))
        if t:  # errors of the state the previous action led to
            pos_err.append(np.asarray(dp))
            rot_err.append(np.asarray(dr))
        s = step(s, a)
    return np.stack(actions), np.stack(pos_err), np.stack(rot_err), s


def test_expert_reaches_its_pre_grasp(pick_env, expert_run):
    _, pos_err, rot_err, _ = expert_run
    assert pos_err.shape == (pick_env.episode_length - 1, B)
    start, end = pos_err[0], pos_err[-1]
    assert np.all(start > 0.05)  # starts on the 8-13 cm half-sphere around the object top
    # Measured (menagerie Panda, seed 0): 7.2, 6.1, 29.2, 0.7 mm and 0.018, 0.016, 0.57,
    # 0.001 rad; world 2 is held off by its wall obstacle (obstacle_prob 1).
    reached = end < 0.010
    assert reached.sum() >= B - 1, end.tolist()
    assert np.all(rot_err[-1][reached] < 0.05), rot_err[-1].tolist()
    assert np.all(end < 0.5 * start), end.tolist()


def test_expert_actions_in_bounds_saturate_then_settle(pick_env, expert_run):
    actions, pos_err, *_ = expert_run
    assert actions.shape == (pick_env.episode_length, B, pick_env.action_size)
    assert np.all(np.isfinite(actions)) and np.all(np.abs(actions) <= 1.0)
    # Far from the target the action is clipped; at the pre-grasp it is a small correction
    # (measured: max |a| 0.30, 0.31, -, 0.016 in the last step).
    assert np.all(np.abs(actions[0]).max(-1) == 1.0), actions[0].tolist()
    reached = pos_err[-1] < 0.010
    assert np.all(np.abs(actions[-1, reached]).max(-1) < 0.5), actions[-1].tolist()


def test_expert_episode_ends_in_a_lift(expert_run):
    """The 120th step runs the scripted close+lift on the expert's pose (measured: 3 of 4
    worlds lift the object, the obstacle-blocked one does not)."""
    *_, s = expert_run
    assert np.all(np.asarray(s.done) == 1.0)
    assert np.all(np.asarray(s.metrics["diverged"]) == 0.0)
    assert np.asarray(s.metrics["success"]).sum() >= B - 1, np.asarray(s.metrics["success"])
