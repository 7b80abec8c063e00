"""`genjax` CLI end to end on a tiny pick run: outputs, resume, export round trip, errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from genjax import cli

TINY = ["--num-envs", "4", "--env.grasp_check", "false", "--env.num_clutter", "0",
        "--env.num_obstacles", "0", "--env.grasp_candidates", "64", "--env.episode_length", "6",
        "--env.close_steps", "2", "--env.lift_steps", "2", "--ppo.unroll_length", "4",
        "--ppo.minibatch_size", "16", "--ppo.num_epochs", "1", "--ppo.updates_per_call", "1",
        "--ppo.checkpoint_every", "1", "--ppo.num_eval_episodes", "4",
        "--ppo.network.policy_hidden", "16,16", "--ppo.network.value_hidden", "16,16"]


def test_bad_values_fail_with_one_line_naming_the_field(capsys):
    assert cli.main(["train", "pick", "--out", "/tmp/never", "--env.object_x", "0.9,0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "object_x:" in err[0]
    assert cli.main(["train", "pick", "--out", "/tmp/never", "--ppo.num_envs", "many"]) == 2
    assert "num_envs:" in capsys.readouterr().err
    assert cli.main(["train", "pick", "--out", "/tmp/never", "--env.no_such_field", "1"]) == 2
    assert "no_such_field:" in capsys.readouterr().err


def test_full_pick_preset_without_mujoco_warp_names_impl(capsys, monkeypatch, tmp_path):
    # pick's full preset steps on MuJoCo Warp; without it the run stops on one line naming impl
    monkeypatch.setitem(sys.modules, "mujoco_warp", None)  # import mujoco_warp -> ImportError
    monkeypatch.delenv("XLA_PYTHON_CLIENT_PREALLOCATE", raising=False)
    assert cli.main(["train", "pick", "--preset", "full", "--out", str(tmp_path / "r")]) == 2
    assert os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] == "false"  # JAX leaves Warp GPU memory
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "impl: 'warp' needs the mujoco-warp" in err[0], err
    assert json.load(open(tmp_path / "r" / "config.json"))["env"]["impl"] == "warp"


def test_help_lists_field_docs(capsys):
    assert cli.main(["train", "pick", "--help"]) == 0
    out = capsys.readouterr().out
    assert "--env.num_clutter" in out and "clutter capsules per world" in out
    assert "--ppo.kl_threshold" in out and "adaptive-lr KL target" in out


def test_resume_may_change_budgets_not_the_learning_config():
    from envs_mjx.core.config import ConfigError

    old = {"env": {"init_radius": 0.08, "warp_graph_mode": "auto"},
           "ppo": {"learning_rate": 5e-4, "max_seconds": 525.0, "num_eval_episodes": 0,
                   "num_updates": 650}}  # fmt: skip
    budgets = {"env": {"init_radius": 0.08, "warp_graph_mode": "warp_staged"},
               "ppo": {"learning_rate": 5e-4, "max_seconds": 300.0, "num_eval_episodes": 1024,
                       "num_updates": 900}}  # fmt: skip
    # a second call's wall-clock budget, eval size and warp kernel-launch mode
    cli.check_resume(budgets, old, "run")
    lr = {"env": {"init_radius": 0.08}, "ppo": {**old["ppo"], "learning_rate": 1e-3}}
    with pytest.raises(ConfigError, match="learning_rate: differs from the run being resumed"):
        cli.check_resume(lr, old, "run")
    # a tuple field added after the old run (absent from its config.json) at its default ()
    # resumes (this refused a grasp_handle run of 2026-12-24 on `grasp_keep`), a set one not
    newer = {**budgets, "env": {**budgets["env"], "grasp_keep": ()}}
    cli.check_resume(newer, old, "run")
    with pytest.raises(ConfigError, match="grasp_keep: differs"):
        cli.check_resume(newer, {**old, "env": {**old["env"], "grasp_keep": [3, 4]}}, "run")
    cli.check_resume({**newer, "env": {**newer["env"], "grasp_keep": (3, 4)}},
                     {**old, "env": {**old["env"], "grasp_keep": [3, 4]}}, "run")
    # pick's teacher inputs were off before the fields existed and are on by default now: an
    # old run resumes only with them switched off
    inputs = {"obs_grasp_target": True, "obs_arm_joints": True}
    with pytest.raises(ConfigError, match="obs_grasp_target: differs"):
        cli.check_resume({**budgets, "env": {**budgets["env"], **inputs}}, old, "run")
    off = {k: False for k in inputs}
    cli.check_resume({**budgets, "env": {**budgets["env"], **off}}, old, "run")
    from genjax.runs import with_predated

    assert with_predated({"init_radius": 0.08}, {"init_radius", "obs_arm_joints"}) == {
        "init_radius": 0.08, "obs_arm_joints": False}
    assert with_predated({"obs_arm_joints": True}, {"obs_arm_joints"}) == {"obs_arm_joints": True}


def test_a_runs_grasp_set_rebuilds_its_env_and_travels_with_its_export(tmp_path):
    """A run's recorded pre-grasps (`grasp_keep.json`) rebuild its env on resume / export /
    as a teacher, unless the config names its own; an export's env record carries them;
    a fresh run writes the record, a resumed one keeps the first."""
    import dataclasses
    import types

    import envs_mjx
    from genjax import runs

    cfg = envs_mjx.default_config("grasp_handle")
    assert runs.with_run_grasps(str(tmp_path), cfg) is cfg  # no record: unchanged
    runs.record_run_grasps(str(tmp_path), types.SimpleNamespace(grasp_keep=None), False, "cpu")
    assert not (tmp_path / runs.GRASP_KEEP).exists()  # no check ran: nothing to record
    runs.record_run_grasps(str(tmp_path), types.SimpleNamespace(grasp_keep=np.array([1, 4, 9])),
                           False, "gpu")  # fmt: skip
    assert json.loads((tmp_path / runs.GRASP_KEEP).read_text())["grasp_keep"] == [1, 4, 9]
    runs.record_run_grasps(str(tmp_path), types.SimpleNamespace(grasp_keep=np.array([2])),
                           True, "cpu")  # fmt: skip
    assert runs.with_run_grasps(str(tmp_path), cfg).grasp_keep == (1, 4, 9)  # resumed: kept
    own = dataclasses.replace(cfg, grasp_keep=(2,))
    assert runs.with_run_grasps(str(tmp_path), own).grasp_keep == (2,)
    record = {"grasp_keep": [], "num_grasps": 128}
    env = types.SimpleNamespace(grasp_keep=np.array([3, 7]))
    assert runs.env_record_with_grasps(record, env) == {"grasp_keep": [3, 7], "num_grasps": 128}
    none = types.SimpleNamespace(grasp_keep=None)
    assert runs.env_record_with_grasps(record, none) == record


def test_train_resume_export_round_trip(tmp_path):
    run = str(tmp_path / "run")
    assert cli.main(["train", "pick", "--preset", "quick", "--out", run, "--updates", "2", *TINY]) == 0
    for name in ("config.json", "metrics.jsonl", "curve.png", "eval.json", "export/policy.json"):
        assert os.path.exists(os.path.join(run, name)), name
    assert os.listdir(os.path.join(run, "tensorboard"))
    steps = sorted(int(s) for s in os.listdir(os.path.join(run, "checkpoints")) if s.isdigit())
    assert steps[-1] == 2
    lines = [json.loads(x) for x in open(os.path.join(run, "metrics.jsonl"))]
    assert [r["update"] for r in lines] == [1.0, 2.0]
    ev = json.load(open(os.path.join(run, "eval.json")))
    assert 0.0 <= ev["eval/success_rate"] <= 1.0
    assert ev["policy"] == "last"  # one (final) evaluation: keep_best has nothing earlier

    # Resume continues at update 3 (a killed run restarts from its newest checkpoint); a
    # wall-clock budget already spent stops it after that update, of the 5 asked for.
    assert cli.main(["train", "pick", "--preset", "quick", "--out", run, "--updates", "5", "--resume",
                     *TINY, "--ppo.max_seconds", "0.001"]) == 0  # fmt: skip
    lines = [json.loads(x) for x in open(os.path.join(run, "metrics.jsonl"))]
    assert [r["update"] for r in lines] == [1.0, 2.0, 3.0]
    ev = json.load(open(os.path.join(run, "eval.json")))
    # the steps run (3 updates), not the 5 planned
    assert ev["env_steps"] == lines[-1]["env_steps"] == 3 * lines[0]["env_steps"]

    # `genjax export` from the checkpoint equals the export written at the end of training.
    out = str(tmp_path / "exported")
    assert cli.main(["export", run, "--out", out]) == 0
    from genjax.export import load_policy

    a, b = load_policy(out), load_policy(os.path.join(run, "export"))
    obs = np.random.default_rng(0).normal(size=(5, a.config["obs_size"])).astype(np.float32)
    np.testing.assert_allclose(np.asarray(a(obs)), np.asarray(b(obs)), atol=1e-6)
    assert np.asarray(a(obs)).shape == (5, 6)
    assert (a.config["metadata"]["policy"], a.config["metadata"]["update"]) == ("last", 3.0)
    # --best: the best evaluation's policy, checkpointed by keep_best (updates 2 and 3 evaluated)
    assert cli.main(["export", run, "--out", out + "_best", "--best"]) == 0
    best = load_policy(out + "_best").config["metadata"]
    assert best["policy"] == "best" and best["update"] in (2.0, 3.0)

    # A changed env config cannot silently resume the run.
    assert cli.main(["train", "pick", "--out", run, "--resume", *TINY, "--env.init_radius", "0.2"]) == 2


@pytest.mark.slow
def test_console_script_quick_preset(tmp_path):
    """The README's main job (quick preset on CPU), as a user runs it."""
    r = subprocess.run([sys.executable, "-m", "genjax.cli", "train", "pick", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=3600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "final evaluation" in r.stdout


def test_resumed_warp_gpu_runs_evaluate_without_cuda_graphs(capsys, monkeypatch):
    """`eval_base_env`: with warp's stream registration reference counted (the default) every
    run evaluates on its own task; without the counts only a resumed articulated-skill run
    (grasp_handle / open / close) on MuJoCo Warp on a GPU with `warp_graph_mode` 'auto'
    evaluates on a copy of the task without CUDA graphs, and says so."""
    pytest.importorskip("mujoco_warp")
    import warp as wp
    from test_core import _WarpTask

    from envs_mjx.core import warp_streams
    from envs_mjx.skills.articulate import ArticulateConfig
    from envs_mjx.skills.grasp_handle import GraspHandleConfig
    from envs_mjx.skills.pick import PickConfig

    task, cfg = _WarpTask(), GraspHandleConfig(impl="warp")
    monkeypatch.setattr(warp_streams, "active", lambda: True)
    assert cli.eval_base_env(task, cfg, True, "gpu") is None  # counted streams: graphs kept
    monkeypatch.setattr(warp_streams, "active", lambda: False)
    got = cli.eval_base_env(task, cfg, True, "gpu")
    assert got is not task and got.mjx_model.opt._impl.graph_mode == wp.JaxCallableGraphMode.NONE
    assert "evaluating without CUDA graphs" in capsys.readouterr().out
    assert cli.eval_base_env(task, ArticulateConfig(impl="warp"), True, "gpu") is not None
    assert cli.eval_base_env(task, cfg, False, "gpu") is None  # fresh run
    assert cli.eval_base_env(task, cfg, True, "cpu") is None  # no CUDA graphs on CPU
    explicit = GraspHandleConfig(impl="warp", warp_graph_mode="warp")
    assert cli.eval_base_env(task, explicit, True, "gpu") is None  # the user's choice
    assert cli.eval_base_env(task, GraspHandleConfig(impl="jax"), True, "gpu") is None
    assert cli.eval_base_env(task, PickConfig(impl="warp"), True, "gpu") is None  # resumes fine


def test_full_presets_stop_early_as_the_thesis():
    """The full PPO presets carry the thesis' early stop: 200 updates without a better
    held-out evaluation for pick/place, 100 for the others; quick runs never stop early."""
    from experiments.manipgen import SKILLS

    got = {name: mod.presets()["full"]["ppo"]["early_stop_patience"] for name, mod in SKILLS.items()}
    assert got == {"pick": 200, "place": 200, "grasp_handle": 100, "open": 100, "close": 100}
    assert all("early_stop_patience" not in m.presets()["quick"]["ppo"] for m in SKILLS.values())


def test_early_stop_summary_reports_the_stop_and_its_best_update():
    """eval.json's `early_stop` entry and the log line come from the trainer's last metrics
    (`early_stop/best_update`); a run that did not stop early has none."""
    got = cli.early_stop_summary({"update": 150.0, "early_stop/best_update": 50.0}, 100)
    assert got is not None
    entry, line = got
    assert entry == {"update": 150, "best_update": 50}
    assert "update 150" in line and "100 updates since update 50" in line
    assert cli.early_stop_summary({"update": 500.0}, 100) is None
