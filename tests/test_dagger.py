"""Multitask DAgger: FIFO buffer semantics under jit, learning to imitate a scripted teacher on
a small visual reaching problem, checkpoint/resume/export round trips, and (slow) a pick
rollout with wrist rendering and a PPO-export teacher."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx.core.env import Env, State
from genjax.augment import AugmentConfig
from genjax.imitation import buffer as rb
from genjax.imitation.dagger import (
    Dagger,
    DaggerConfig,
    TeacherGroup,
    export_student,
    load_student,
    train,
)
from genjax.nets.resnet import ResNetConfig

# ----------------------------------------------------------------------------- buffer


def _buf(capacity=5, horizon=3):
    sd = jax.ShapeDtypeStruct
    return rb.init_buffer(
        capacity, horizon, {"x": sd((2,), jnp.float32)}, {"id": sd((), jnp.int32)}
    )


def _batch(ids, horizon=3):
    ids = jnp.asarray(ids, jnp.int32)
    x = jnp.broadcast_to(ids[:, None, None].astype(jnp.float32), (len(ids), horizon, 2))
    return {"x": x + jnp.arange(horizon)[None, :, None] / 10}, {"id": ids}


def test_buffer_fifo_under_jit():
    ins = jax.jit(rb.insert)
    buf = _buf()
    buf = ins(buf, *_batch([1, 2]))
    assert int(buf.count) == 2 and int(buf.ptr) == 2
    buf = ins(buf, *_batch([3, 4]))
    buf = ins(buf, *_batch([5, 6]))  # capacity 5: trajectory 1 (the oldest) is overwritten
    assert int(buf.count) == 5 and int(buf.ptr) == 1 and int(buf.inserted) == 6
    np.testing.assert_array_equal(np.asarray(buf.traj["id"]), [6, 2, 3, 4, 5])
    buf = ins(buf, *_batch([7, 8, 9]))  # overwrites 2, 3, 4 (next oldest), keeps 5, 6
    np.testing.assert_array_equal(np.asarray(buf.traj["id"]), [6, 7, 8, 9, 5])
    assert sorted(np.asarray(buf.traj["id"]).tolist()) == [5, 6, 7, 8, 9]  # the newest 5
    # Per-step data travels with its trajectory: slot 1 holds trajectory 7, t = 0..2.
    np.testing.assert_allclose(np.asarray(buf.steps["x"][1, :, 0]), [7.0, 7.1, 7.2], atol=1e-6)
    with pytest.raises(ValueError, match="capacity"):
        rb.insert(buf, *_batch(list(range(6))))


def test_epoch_permutation_covers_valid_steps_once():
    buf = jax.jit(rb.insert)(_buf(capacity=6, horizon=4), *_batch([1, 2, 3], horizon=4))
    perm = np.asarray(jax.jit(rb.epoch_permutation)(jax.random.PRNGKey(0), buf))
    n = int(rb.num_valid_steps(buf))
    assert n == 12
    assert sorted(perm[:n].tolist()) == list(range(12))  # each valid step exactly once
    assert np.all(perm[n:] >= 12)
    steps, traj = rb.gather(buf, jnp.asarray([5, 11]))  # slot 1 t=1, slot 2 t=3
    np.testing.assert_allclose(np.asarray(steps["x"][:, 0]), [2.1, 3.3], atol=1e-6)
    np.testing.assert_array_equal(np.asarray(traj["id"]), [2, 3])


# ----------------------------------------------------------------------------- toy problem


class VisualReach(Env):
    """2-D point reaching a goal it sees only in a 16x16 "depth" image (a dark blob at the
    goal's position relative to the point, like a wrist camera). The privileged teacher
    observation is [pos, goal]; the scripted teacher is clip(2 (goal - pos)). Success: within
    0.1 of the goal at the end of the 8-step episode."""

    size = 16

    def _image(self, rel):
        px = jnp.clip((rel + 1.0) / 2.0, 0.0, 1.0) * (self.size - 1)
        r, c = jnp.meshgrid(jnp.arange(self.size), jnp.arange(self.size), indexing="ij")
        blob = jnp.exp(-((r - px[1]) ** 2 + (c - px[0]) ** 2) / (2 * 1.5**2))
        return 1.0 - 0.5 * blob, (blob > 0.5).astype(jnp.float32)

    def _state(self, pos, goal, pos0, depth0, seg0, rng, reward, success, info=None):
        depth, _ = self._image(goal - pos)
        student = {
            "depth": depth,
            "depth0": depth0,
            "seg0": seg0,
            "proprio": jnp.concatenate([pos - pos0, jnp.zeros(2)]),
        }
        info = {
            **(info or {}),
            "rng": rng,
            "pos": pos,
            "goal": goal,
            "pos0": pos0,
            "student": student,
            "truncation": jnp.zeros(()),
        }
        return State(
            data=jnp.zeros(()),
            obs=jnp.concatenate([pos, goal]),
            reward=reward,
            done=jnp.zeros(()),
            metrics={"success": success},
            info=info,
        )

    def reset(self, key):
        k1, k2, k3 = jax.random.split(key, 3)
        pos = jax.random.uniform(k1, (2,), minval=-0.4, maxval=0.4)
        goal = jax.random.uniform(k2, (2,), minval=-0.7, maxval=0.7)
        depth0, seg0 = self._image(goal - pos)
        return self._state(pos, goal, pos, depth0, seg0, k3, jnp.zeros(()), jnp.zeros(()))

    def policy_step(self, state, action):
        i = state.info
        pos = jnp.clip(i["pos"] + 0.25 * jnp.clip(action, -1, 1), -1.0, 1.0)
        dist = jnp.linalg.norm(i["goal"] - pos)
        s = i["student"]
        return self._state(
            pos,
            i["goal"],
            i["pos0"],
            s["depth0"],
            s["seg0"],
            i["rng"],
            -dist,
            (dist < 0.1).astype(jnp.float32),
            info=i,
        )

    @property
    def action_size(self):
        return 2

    @property
    def episode_length(self):
        return 8


def scripted_teacher(obs):
    return jnp.clip(2.0 * (obs[:, 2:4] - obs[:, 0:2]), -1.0, 1.0)


SMALL_NET = ResNetConfig(
    widths=(8, 16),
    blocks=(1, 1),
    stem_width=8,
    stem_pool=False,
    norm_groups=4,
    keypoints=8,
    mlp_hidden=(64, 64),
)
TOY = DaggerConfig(
    envs_per_group=32,
    trajectories_per_object=32,
    buffer_k=8,
    iterations=40,
    batch_size=128,
    learning_rate=3e-3,
    max_sgd_steps=8,
    eval_every=0,
    checkpoint_every=0,
    network=SMALL_NET,
    augment=AugmentConfig(enabled=False, crop=0),
)


@pytest.fixture(scope="module")
def toy_run():
    groups = [TeacherGroup("reach", VisualReach(), scripted_teacher)]
    d = Dagger(groups, TOY)
    ts0, _ = d.init(jax.random.PRNGKey(TOY.seed))
    mse = jax.jit(d.action_mse)
    mse0 = float(mse(ts0.params, jax.random.PRNGKey(99)))
    res = train(groups, TOY, dagger=d)
    mse1 = float(mse(res.params, jax.random.PRNGKey(99)))
    return d, res, mse0, mse1


def test_dagger_learns_scripted_teacher(toy_run):
    d, res, mse0, mse1 = toy_run
    m = res.metrics
    # The scripted teacher reaches every goal (|goal - pos| <= 1.56 m, 8 steps of up to
    # 0.25 m); the untrained student is far off (MSE of ~1 per action pair).
    assert m["eval/teacher_success"] == pytest.approx(1.0)
    assert mse0 > 0.3
    assert mse1 < 0.05, (mse0, mse1)
    assert m["eval/student_success"] >= 0.8, m
    assert m["buffer/trajectories"] == 256  # K x B = 8 x 32: full, FIFO since iteration 8
    assert m["train/sgd_steps"] == 8
    assert res.history[0]["train/loss"] > 3 * res.history[-1]["train/loss"]


def test_checkpoint_resume_and_export(tmp_path, toy_run):
    d, _, _, _ = toy_run
    groups = d.groups
    cfg = dataclasses.replace(TOY, iterations=2, checkpoint_every=1)
    ck = str(tmp_path / "ck")
    a = train(groups, cfg, checkpoint_dir=ck, dagger=d)
    b = train(
        groups,
        dataclasses.replace(cfg, iterations=3, checkpoint_buffer=True, resume_refill=0),
        checkpoint_dir=ck,
        resume=True,
        dagger=d,
    )
    assert [h["iteration"] for h in b.history] == [3]  # resumed after iteration 2
    # A fresh 3-iteration run differs from the resumed one only in the buffer (not
    # checkpointed by default): without a refill the resumed buffer holds iteration 3's
    # trajectories alone.
    assert b.metrics["buffer/trajectories"] == 32
    assert "resume/refill_collections" not in b.metrics
    c = train(
        groups,
        dataclasses.replace(cfg, iterations=4, checkpoint_buffer=True),
        checkpoint_dir=ck,
        resume=True,
        dagger=d,
    )
    assert c.metrics["buffer/trajectories"] == 64  # buffer restored from iteration 3: no refill
    assert "resume/refill_collections" not in c.metrics
    # The default refill: the resumed run first collects as many collections as its buffer
    # held at the checkpoint (2 iterations: 2 by the restored student, no SGD step; at most
    # 256 / 32 = 8, a full buffer), then iterates as before: its buffer holds what an
    # uninterrupted run's would.
    ck2 = str(tmp_path / "ck2")
    train(groups, cfg, checkpoint_dir=ck2, dagger=d)
    r = train(groups, dataclasses.replace(cfg, iterations=3), checkpoint_dir=ck2, resume=True,
              dagger=d)  # fmt: skip
    assert [h["iteration"] for h in r.history] == [3]
    assert r.metrics["resume/refill_collections"] == 2
    assert r.metrics["buffer/trajectories"] == 3 * 32
    assert r.metrics["env_steps"] == 3 * 32 * d.horizon  # iterations' steps, as before
    assert r.metrics["resume/refill_env_steps"] == 2 * 32 * d.horizon
    assert d.refill_collections(cfg, 20) == 8  # never more than a full buffer
    # The refill is the iteration's own compiled program (collect-only by a traced flag):
    # fresh, resumed and refilling runs share one executable (and persistent-cache entry).
    assert d._iterate_jit._cache_size() == 1
    with pytest.raises(Exception, match="learning_rate"):
        train(groups, dataclasses.replace(cfg, learning_rate=1.0), dagger=d)

    out = str(tmp_path / "student")
    export_student(out, d.student, a.params, TOY.network, metadata={"skill": "toy"})
    image = jax.random.uniform(jax.random.PRNGKey(0), (5, 16, 16, 3))
    proprio = jax.random.normal(jax.random.PRNGKey(1), (5, 4))
    want = np.asarray(d.student.make_inference_fn(a.params)(image, proprio))
    for prefer in ("exported", "weights"):
        got = np.asarray(load_student(out, prefer=prefer)(image, proprio))
        np.testing.assert_allclose(got, want, atol=1e-5)
    assert np.abs(want).max() <= 1.0


def test_interrupted_student_export_over_an_older_one_is_refused(tmp_path, toy_run, monkeypatch):
    """student.json is written last with the sha256 of the program and the weights: an
    export killed before it leaves the older student.json beside newer files, and loading
    refuses the mix (both ways) instead of running it; exporting again repairs it."""
    import os

    import genjax.imitation.dagger as D

    d, res, _, _ = toy_run
    out = str(tmp_path / "student")
    export_student(out, d.student, res.params, TOY.network, platforms=("cpu",))
    other = jax.tree.map(lambda x: x + 0.01, res.params)
    real = D.write_bytes

    def killed_at_config(path, data):
        if os.path.basename(path) == D.STUDENT_CONFIG:
            raise KeyboardInterrupt  # the job is killed here
        real(path, data)

    monkeypatch.setattr(D, "write_bytes", killed_at_config)
    with pytest.raises(KeyboardInterrupt):
        export_student(out, d.student, other, TOY.network, platforms=("cpu",))
    for prefer in ("exported", "weights"):
        with pytest.raises(ValueError, match="student.safetensors: not the file student.json"):
            load_student(out, prefer=prefer)
    monkeypatch.setattr(D, "write_bytes", real)
    export_student(out, d.student, other, TOY.network, platforms=("cpu",))
    image = jax.random.uniform(jax.random.PRNGKey(0), (2, 16, 16, 3))
    proprio = jax.random.normal(jax.random.PRNGKey(1), (2, 4))
    want = np.asarray(d.student.make_inference_fn(other)(image, proprio))
    np.testing.assert_allclose(np.asarray(load_student(out)(image, proprio)), want, atol=1e-5)


def test_max_seconds_stops_early_then_evaluates_and_checkpoints(tmp_path, toy_run):
    d, _, _, _ = toy_run
    # A budget of 1e-9 s is spent by the first iteration: the run stops there, evaluates and
    # checkpoints as on its last iteration, instead of running all 40.
    cfg = dataclasses.replace(TOY, max_seconds=1e-9, eval_every=0, checkpoint_every=0)
    ck = str(tmp_path / "ck")
    res = train(d.groups, cfg, checkpoint_dir=ck, dagger=d)
    assert [h["iteration"] for h in res.history] == [1]
    assert res.metrics["env_steps"] == d.n_collect * d.horizon  # one iteration's, not 40
    assert "eval/student_success" in res.metrics
    from genjax.checkpoint import Checkpointer

    assert Checkpointer(ck).latest_step() == 1


def test_teacher_export_refuses_an_env_of_another_observation_size(tmp_path):
    """An export's teacher checks the observation size its env config builds (an env field
    added later with an observation-changing default) with a one-line error."""
    from envs_mjx.core.config import ConfigError
    from genjax.export import export_policy
    from genjax.imitation.dagger import load_teacher
    from genjax.normalize import init_stats
    from genjax.rl.ppo.networks import NetworkConfig, make_ppo_networks

    nets = make_ppo_networks(5, 2, NetworkConfig(policy_hidden=(8,), value_hidden=(8,)))
    params = nets.init(jax.random.PRNGKey(0))
    path = export_policy(str(tmp_path / "t"), params["policy"], init_stats(5), nets.config, 5, 2,
                         metadata={"skill": "pick", "env_config": {}})  # fmt: skip
    _, _, teacher = load_teacher(path)
    assert teacher(jnp.zeros((3, 5))).shape == (3, 2)
    with pytest.raises(ConfigError, match=r"^teachers: .* exported for 5 observations .* 7"):
        jax.jit(teacher)(jnp.zeros((3, 7)))


# ----------------------------------------------------------------------------- pick (slow)


@pytest.mark.slow
def test_dagger_on_pick_with_rendering(pick_env, tmp_path):
    from envs_mjx.sensors import StudentObsWrapper
    from genjax.export import export_policy
    from genjax.imitation.dagger import load_teacher
    from genjax.normalize import init_stats
    from genjax.rl.ppo.networks import NetworkConfig, make_ppo_networks

    n_obs = pick_env.observation_size
    nets = make_ppo_networks(n_obs, 6, NetworkConfig())
    params = nets.init(jax.random.PRNGKey(0))
    path = export_policy(
        str(tmp_path / "teacher"),
        params["policy"],
        init_stats(n_obs),
        nets.config,
        n_obs,
        6,
        metadata={"skill": "pick", "env_config": {}},
    )
    skill, _, teacher = load_teacher(path)
    assert skill == "pick"
    env = StudentObsWrapper(pick_env)
    cfg = dataclasses.replace(
        TOY,
        envs_per_group=2,
        trajectories_per_object=2,
        buffer_k=2,
        episode_length=3,
        iterations=2,
        batch_size=4,
        max_sgd_steps=2,
        augment=AugmentConfig(crop=76),
    )
    res = train([TeacherGroup("pick", env, teacher)], cfg)
    assert np.isfinite(res.metrics["train/loss"])
    assert res.metrics["buffer/trajectories"] == 4
    assert 0.0 <= res.metrics["eval/teacher_success"] <= 1.0


def test_distill_env_config_puts_the_place_target_below_the_start():
    """`genjax distill`'s env per group: the teacher's config, then distillation's settings
    (place: `target_xy_noise` 0), then the user's `--env.FIELD` overrides; other skills keep
    their teacher's config."""
    from genjax.imitation.cli import distill_env_config

    assert distill_env_config("place", {"target_xy_noise": -1.0}, {}).target_xy_noise == 0.0
    assert distill_env_config("place", None, {"target_xy_noise": "0.05"}).target_xy_noise == 0.05
    assert distill_env_config("pick", {"num_clutter": 2}, {}).num_clutter == 2


def test_max_seconds_stops_before_an_iteration_that_would_overrun(toy_run, monkeypatch):
    """With every clock read 5 s after the last, iterations take 10 s: a 25 s budget stops
    after iteration 2 (20 s + the next 10 s > 25 s), not after iteration 3, past it."""
    import genjax.imitation.dagger as dg

    d = toy_run[0]
    ticks = iter(range(5, 10_000, 5))
    fake = type("Clock", (), {"perf_counter": staticmethod(lambda: float(next(ticks)))})
    monkeypatch.setattr(dg, "time", fake)
    res = train(d.groups, dataclasses.replace(TOY, iterations=6, max_seconds=25.0, eval_every=0),
                dagger=d)  # fmt: skip
    assert [h["iteration"] for h in res.history] == [1, 2]
    assert res.history[-1]["time/wall_s"] == 20.0
