"""A tiny pure-JAX env following the `envs_mjx` contract, and PPO learning it.

`PointMass`: a 2-D point in [-1.5, 1.5]^2 steered by a velocity command toward a random
goal. Reaching within 0.1 of the goal *terminates* (success); the time limit *truncates*.
Other PPO tests import this module (pytest puts `tests/` on `sys.path`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx.core.env import Env, State

GOAL_RADIUS = 0.1
SPEED = 0.1


class PointMass(Env):
    """obs float32 [6] = (pos, goal, goal - pos); action float32 [2] velocity in [-1, 1]."""

    def __init__(self, episode_length: int = 40):
        self._length = episode_length

    def reset(self, key: jax.Array) -> State:
        key, k_pos, k_goal = jax.random.split(key, 3)
        pos = jax.random.uniform(k_pos, (2,), minval=-1.0, maxval=1.0)
        goal = jax.random.uniform(k_goal, (2,), minval=-1.0, maxval=1.0)
        data = {"pos": pos, "goal": goal}
        dist = jnp.linalg.norm(goal - pos)
        return State(
            data=data,
            obs=self._obs(data),
            reward=jnp.zeros(()),
            done=jnp.zeros(()),
            metrics={"success": jnp.zeros(()), "dist": dist},
            info={"rng": key},
        )

    def policy_step(self, state: State, action: jax.Array) -> State:
        a = jnp.clip(action, -1.0, 1.0)
        pos = jnp.clip(state.data["pos"] + SPEED * a, -1.5, 1.5)
        goal = state.data["goal"]
        prev = jnp.linalg.norm(goal - state.data["pos"])
        dist = jnp.linalg.norm(goal - pos)
        success = (dist < GOAL_RADIUS).astype(jnp.float32)
        reward = 10.0 * (prev - dist) + success
        data = {"pos": pos, "goal": goal}
        return state.replace(
            data=data,
            obs=self._obs(data),
            reward=reward,
            done=success,
            metrics={"success": success, "dist": dist},
            info={**state.info, "rng": jax.random.split(state.info["rng"])[0]},
        )

    @staticmethod
    def _obs(data: dict) -> jax.Array:
        return jnp.concatenate([data["pos"], data["goal"], data["goal"] - data["pos"]])

    @property
    def action_size(self) -> int:
        return 2

    @property
    def episode_length(self) -> int:
        return self._length


def small_config(**overrides):
    """A PPOConfig sized for CPU tests."""
    from envs_mjx.core.config import apply_overrides
    from genjax.rl.ppo import PPOConfig

    base = {
        "num_envs": 64,
        "unroll_length": 16,
        "minibatch_size": 256,
        "num_epochs": 4,
        "num_updates": 4,
        "updates_per_call": 2,
        "learning_rate": 3e-3,
        "network.policy_hidden": (32, 32),
        "network.value_hidden": (32, 32),
        "checkpoint_every": 2,
    }
    base.update(overrides)
    return apply_overrides(PPOConfig(), base)


def test_pointmass_contract():
    from envs_mjx.core.wrappers import wrap_for_training

    env = wrap_for_training(PointMass(episode_length=5), None)
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 3))
    step = jax.jit(env.step)
    for _ in range(5):
        state = step(state, jnp.zeros((3, 2)))
    # Zero action never reaches the goal: all truncate at t=5 and hold the final obs.
    assert state.obs.shape == (3, 6)
    assert jnp.all(state.info["truncation"] == 1.0)
    assert jnp.all(state.info["episode_metrics"]["length"] == 5.0)


def test_ppo_learns_pointmass():
    from genjax.rl.ppo import evaluate, train

    history = []
    config = small_config(
        num_envs=128,
        minibatch_size=512,
        num_updates=40,
        updates_per_call=10,
        num_eval_episodes=256,
    )
    result = train(PointMass(), config, progress_fn=lambda s, m: history.append((s, m)))
    assert len(history) == 4 and history[-1][0] == 40 * 128 * 16
    m = result.metrics
    for name in ("loss/policy", "loss/value", "kl", "lr", "time/sps", "episode/reward"):
        assert name in m and jnp.isfinite(m[name]), name
    assert m["eval/success_rate"] > 0.9, m
    # The public evaluate() on the returned policy agrees with the in-training evaluation.
    from envs_mjx.core.wrappers import wrap_for_training

    policy = result.make_policy(result.params, deterministic=True)
    ev = evaluate(wrap_for_training(PointMass(), None), policy, 256, jax.random.PRNGKey(1))
    assert ev["eval/success_rate"] > 0.9 and ev["eval/num_episodes"] == 256


class FarIsSuccess(PointMass):
    """PointMass whose *reported* success is being far (> 0.9) from the goal, while the
    reward still pays for approaching it: learning lowers the success rate, so the best
    held-out evaluation is an early one."""

    def policy_step(self, state: State, action: jax.Array) -> State:
        s = super().policy_step(state, action)
        far = (s.metrics["dist"] > 0.9).astype(jnp.float32)
        return s.replace(metrics={**s.metrics, "success": far})


def test_keep_best_returns_the_best_evaluations_policy():
    from envs_mjx.core.wrappers import wrap_for_training
    from genjax.rl.ppo import evaluate, train

    history = []
    env = FarIsSuccess()
    config = small_config(num_envs=128, minibatch_size=512, num_updates=12, updates_per_call=1,
                          eval_every=1, num_eval_episodes=256)  # fmt: skip
    result = train(env, config, progress_fn=lambda s, m: history.append(m))
    evals = [(m["eval/success_rate"], m["eval/episode_reward"], m["update"]) for m in history]
    best = max(evals)
    assert best[2] < 12 and result.best_metrics["update"] == best[2]
    assert result.best_metrics["eval/success_rate"] == best[0] > history[-1]["eval/success_rate"]
    # The returned policy is that earlier one, not the final state's.
    ev_env = wrap_for_training(env, None)
    key = jax.random.PRNGKey(3)
    got = evaluate(ev_env, result.make_policy(result.params, True), 256, key)
    last = evaluate(ev_env, result.make_policy((result.state.obs_stats,
                                                result.state.params["policy"]), True), 256, key)  # fmt: skip
    assert got["eval/success_rate"] > last["eval/success_rate"] + 0.05, (got, last)
    # ...and it is scored again on fresh episodes (its selecting score is the best of 12).
    b = result.best_metrics
    assert b["rescored/eval/num_episodes"] == 256
    assert abs(b["rescored/eval/success_rate"] - got["eval/success_rate"]) < 0.15, (b, got)
    # keep_best off: the last policy, no best metrics.
    off = train(env, dataclasses.replace(config, keep_best=False))
    assert off.best_metrics is None


class AlwaysSuccess(PointMass):
    """PointMass that reports success on every step."""

    def policy_step(self, state: State, action: jax.Array) -> State:
        s = super().policy_step(state, action)
        return s.replace(metrics={**s.metrics, "success": jnp.ones(())})


def test_evaluator_runs_on_eval_base_env():
    """`eval_base_env` is the task the evaluator wraps (training stays on `env`)."""
    from genjax.rl.ppo import train

    config = small_config(num_updates=2, num_eval_episodes=32)
    own = train(PointMass(), config)
    other = train(PointMass(), config, eval_base_env=AlwaysSuccess())
    assert own.metrics["eval/success_rate"] < 0.5
    assert other.metrics["eval/success_rate"] == 1.0
    jax.tree.map(np.testing.assert_array_equal, own.params, other.params)  # same training


@pytest.mark.parametrize(
    "override, name",
    [
        ({"gamma": 1.5}, "gamma"),
        ({"lr_schedule": "cosine"}, "lr_schedule"),
        ({"num_envs": "many"}, "num_envs"),
        ({"network.activation": "gelu"}, "activation"),
    ],
)
def test_bad_config_names_field(override, name):
    from envs_mjx.core.config import ConfigError

    with pytest.raises(ConfigError, match=rf"^{name}:"):
        small_config(**override)


def test_cross_field_config_error():
    from envs_mjx.core.config import ConfigError
    from genjax.rl.ppo import train

    with pytest.raises(ConfigError, match=r"^minibatch_size:"):
        train(PointMass(), small_config(minibatch_size=300))


def test_max_seconds_stops_early_and_still_evaluates(tmp_path):
    """A wall-clock budget ends training after the call that crosses it; that call gets the
    final evaluation and checkpoint, and the run can be resumed to the full length."""
    from genjax.checkpoint import restore_latest
    from genjax.rl.ppo import train

    history = []
    config = small_config(
        num_updates=400,
        updates_per_call=2,
        num_eval_episodes=16,
        checkpoint_every=1000,
        max_seconds=1e-3,
    )
    result = train(PointMass(), config, lambda s, m: history.append(m), str(tmp_path))
    assert len(history) == 1 and history[0]["update"] == 2.0  # one call, not 200
    assert "eval/success_rate" in result.metrics and result.metrics["eval/num_episodes"] == 16
    step, _, _ = restore_latest(str(tmp_path))
    assert step == 2
    more = []
    config = dataclasses.replace(config, num_updates=4, max_seconds=0.0)
    train(PointMass(), config, lambda s, m: more.append(m["update"]), str(tmp_path), resume=True)
    assert more == [4.0]


def test_early_stop_after_patience_updates_without_a_better_evaluation(tmp_path):
    """The thesis' early stop: training ends once `early_stop_patience` updates have passed
    since the best held-out evaluation; the count survives a resume (`best_eval.json`)."""
    import json

    from genjax.rl.ppo import train

    history = []
    config = small_config(num_envs=128, minibatch_size=512, num_updates=40, updates_per_call=1,
                          eval_every=1, num_eval_episodes=256, early_stop_patience=3,
                          checkpoint_every=1)  # fmt: skip
    ckpt = str(tmp_path / "ckpt")
    result = train(FarIsSuccess(), config, lambda s, m: history.append(m), checkpoint_dir=ckpt)
    evals = [(m["eval/success_rate"], m["eval/episode_reward"], int(m["update"])) for m in history]
    best = max(evals)
    stopped = int(history[-1]["update"])
    assert stopped == best[2] + 3 < 40, evals  # stopped early, three updates after the best
    assert history[-1]["early_stop/best_update"] == best[2]
    assert result.best_metrics["update"] == best[2]
    with open(tmp_path / "ckpt" / "best_eval.json") as f:
        assert json.load(f)["update"] == best[2]
    # Resumed, the run keeps counting from the stored best: one more update, then it stops,
    # and returns the earlier process's best policy (checkpointed in `best/`).
    more = []
    resumed = train(FarIsSuccess(), config, lambda s, m: more.append(m), checkpoint_dir=ckpt,
                    resume=True)  # fmt: skip
    assert [int(m["update"]) for m in more] == [stopped + 1], more
    assert resumed.best_metrics["update"] == best[2]
    jax.tree.map(np.testing.assert_array_equal, resumed.params, result.params)
    # `genjax export --best` reads the same policy back without training.
    from genjax.rl.ppo.train import restore_policy

    back = restore_policy(ckpt, FarIsSuccess(), config, best=True)
    assert back.best_metrics["update"] == best[2]
    jax.tree.map(np.testing.assert_array_equal, back.params, result.params)
    newest = restore_policy(ckpt, FarIsSuccess(), config)
    assert newest.best_metrics is None and int(newest.metrics["update"]) == stopped + 1
    # Patience 0 (the default): no early stop.
    plain = []
    train(FarIsSuccess(), dataclasses.replace(config, early_stop_patience=0, num_updates=8),
          lambda s, m: plain.append(m))  # fmt: skip
    assert int(plain[-1]["update"]) == 8


def test_kl_at_zero_learning_rate_is_zero_with_rollout_statistics():
    """With `loss_obs_stats='rollout'` the SGD epochs see the policy that acted: at a zero
    learning rate KL and clipping are exactly 0 even while the observation statistics move
    (their first update jumps from the prior mean 0 / var 1); with 'updated' (Brax,
    rl_games) the statistics' drift alone shows up as KL and clipped samples."""
    from genjax.rl.ppo import train

    config = small_config(learning_rate=1e-12, lr_schedule="fixed", num_updates=2,
                          updates_per_call=1)  # fmt: skip
    got = {}
    for mode in ("rollout", "updated"):
        history = []
        train(PointMass(), dataclasses.replace(config, loss_obs_stats=mode),
              lambda s, m, h=history: h.append(m))  # fmt: skip
        got[mode] = (history[0]["kl"], history[0]["clip_fraction"])
    assert got["rollout"][0] < 1e-9 and got["rollout"][1] == 0.0, got
    assert got["updated"][0] > 1e-3 and got["updated"][1] > 0.0, got
