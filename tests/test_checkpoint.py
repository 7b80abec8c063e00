"""Checkpoints: atomic Orbax save/restore, keep-last-k, and bit-exact kill/resume of PPO."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_ppo_pointmass import PointMass, small_config

from genjax.checkpoint import Checkpointer, restore_latest, save_checkpoint
from genjax.rl.ppo import train


def _assert_trees_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_save_restore_keep_last(tmp_path):
    tree = {
        "w": jnp.arange(6.0).reshape(2, 3),
        "n": (jnp.int32(7), jnp.zeros(2, jnp.uint32)),
        "key": jax.random.key(3),
    }
    ckpt = Checkpointer(tmp_path, keep=2)
    for step in (1, 2, 3):
        ckpt.save(
            step,
            jax.tree.map(lambda x, s=step: x + s if x.dtype == jnp.float32 else x, tree),
            {"step": step},
        )
    assert ckpt.all_steps() == [2, 3]
    ckpt.close()
    assert not any("tmp" in name for name in os.listdir(tmp_path))  # no half-written steps
    step, restored, meta = restore_latest(tmp_path, target=tree)
    assert step == 3 and meta == {"step": 3}
    np.testing.assert_array_equal(restored["w"], np.arange(6.0).reshape(2, 3) + 3)
    assert jax.dtypes.issubdtype(restored["key"].dtype, jax.dtypes.prng_key)
    step, flat, _ = restore_latest(tmp_path)  # no target: {key path: array}
    np.testing.assert_array_equal(flat["['n'][0]"], 7)
    assert restore_latest(tmp_path / "missing") is None
    save_checkpoint(tmp_path / "one", 5, {"a": jnp.ones(2)})
    assert restore_latest(tmp_path / "one")[0] == 5


class _Killed(Exception):
    pass


def test_kill_and_resume_is_bit_exact(tmp_path):
    config = small_config(num_updates=4, updates_per_call=2, checkpoint_every=2)
    straight = train(PointMass(), config)

    def kill_after_first_call(step, metrics):
        if metrics["update"] >= 2:
            raise _Killed  # the checkpoint of update 2 is already on disk

    with pytest.raises(_Killed):
        train(PointMass(), config, kill_after_first_call, checkpoint_dir=str(tmp_path), resume=True)
    assert Checkpointer(tmp_path).all_steps() == [2]
    seen = []
    resumed = train(
        PointMass(), config, lambda s, m: seen.append(s), checkpoint_dir=str(tmp_path), resume=True
    )
    assert seen == [4 * 64 * 16]  # only the remaining call ran
    assert int(resumed.state.update_step) == 4
    _assert_trees_equal(straight.state, resumed.state)
    for name in ("loss/policy", "loss/value", "kl", "lr"):
        assert straight.metrics[name] == resumed.metrics[name]
    assert Checkpointer(tmp_path).all_steps() == [2, 4]
    # A resumed run with different shapes is refused, naming the field.
    from envs_mjx.core.config import ConfigError

    with pytest.raises(ConfigError, match="^num_envs:"):
        train(
            PointMass(),
            small_config(num_envs=32, minibatch_size=128, num_updates=6),
            checkpoint_dir=str(tmp_path),
            resume=True,
        )


def test_restore_keeps_the_target_uncommitted_so_jit_does_not_recompile(tmp_path):
    # A fresh state is uncommitted; Orbax restores committed arrays, which lower to another
    # module (sharding annotations): a resumed run missed jit's and the persistent XLA cache.
    tree = {"w": jnp.arange(6.0).reshape(2, 3), "key": jax.random.key(3), "n": jnp.int32(2)}
    save_checkpoint(tmp_path, 1, tree)
    _, restored, _ = restore_latest(tmp_path, target=tree)
    _assert_trees_equal(jax.random.key_data(restored["key"]), jax.random.key_data(tree["key"]))
    f = jax.jit(lambda t: t["w"] * t["n"] + jax.random.uniform(t["key"], (2, 3)))
    np.testing.assert_array_equal(np.asarray(f(tree)), np.asarray(f(restored)))
    assert f._cache_size() == 1
    assert f.lower(tree).as_text() == f.lower(restored).as_text()  # the persistent cache's key
    # a committed target (placed on a device on purpose) gets committed arrays back
    placed = jax.device_put(tree, jax.devices()[0])
    _, back, _ = restore_latest(tmp_path, target=placed)
    f(placed), f(back)
    assert f._cache_size() == 2  # one entry for committed inputs, shared by both


def test_zero_size_leaves_round_trip(tmp_path):
    """mjx.Data of a scene without mocap bodies has (0, 3) arrays; Orbax cannot store them."""
    tree = {"a": jnp.arange(3.0), "empty": jnp.zeros((0, 3)), "key": jax.random.key(1)}
    save_checkpoint(tmp_path / "c", 1, tree)
    ckpt = Checkpointer(tmp_path / "c")
    out, _ = ckpt.restore(1, tree)
    assert out["empty"].shape == (0, 3)
    np.testing.assert_array_equal(out["a"], tree["a"])
    np.testing.assert_array_equal(jax.random.key_data(out["key"]), jax.random.key_data(tree["key"]))
    flat, _ = ckpt.restore(1)
    assert flat["['empty']"].shape == (0, 3)
    ckpt.close()


def test_checkpoint_without_env_state_moves_to_another_run_dir(tmp_path):
    """`checkpoint_env_state=False` (what `benchmarks/ppo_pick_gpu.sh` ships between
    machines): the newest step directory alone, copied elsewhere, resumes the learner state
    (parameters, optimiser, update count) with fresh worlds; it holds no env-state leaves."""
    import shutil

    config = small_config(num_updates=4, updates_per_call=2, checkpoint_every=2,
                          checkpoint_env_state=False)  # fmt: skip

    def kill_after_first_call(step, metrics):
        if metrics["update"] >= 2:
            raise _Killed

    with pytest.raises(_Killed):
        train(PointMass(), config, kill_after_first_call, checkpoint_dir=str(tmp_path / "a"))
    ckpt = Checkpointer(tmp_path / "a")
    assert ckpt.all_steps() == [2] and ckpt.metadata(2)["has_env_state"] is False
    _, flat, _ = restore_latest(tmp_path / "a")
    assert not any("data" in k for k in flat)  # no env state was written
    shutil.copytree(tmp_path / "a" / "2", tmp_path / "b" / "2")  # the step dir alone moves
    seen = []
    resumed = train(PointMass(), config, lambda s, m: seen.append(m["update"]),
                    checkpoint_dir=str(tmp_path / "b"), resume=True)  # fmt: skip
    assert seen == [4] and int(resumed.state.update_step) == 4  # only the remaining call ran
    assert Checkpointer(tmp_path / "b").all_steps() == [2, 4]
    assert np.isfinite(resumed.metrics["loss/value"])


def test_final_checkpoint_is_written_before_the_final_evaluation(tmp_path, monkeypatch):
    """An evaluation that fails (on the GPU a warp FFI error ended a resumed grasp_handle
    run there) must not lose the training since the last periodic checkpoint: the final
    checkpoint is saved before the final evaluation runs."""
    from genjax.rl.ppo import acting

    class _EvalFailed(Exception):
        pass

    def failing_evaluator(*args, **kwargs):
        def run(params, key):
            raise _EvalFailed

        return run

    monkeypatch.setattr(acting, "make_evaluator", failing_evaluator)
    config = small_config(num_updates=3, updates_per_call=1, checkpoint_every=50,
                          num_eval_episodes=8, eval_every=0)  # fmt: skip
    with pytest.raises(_EvalFailed):
        train(PointMass(), config, checkpoint_dir=str(tmp_path))
    ckpt = Checkpointer(tmp_path)
    assert ckpt.all_steps() == [3]  # all three updates are kept
    assert ckpt.metadata(3)["update"] == 3
