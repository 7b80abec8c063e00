"""Neural MP policy: GMM likelihood golden values, LSTM history, TTO choice, learning,
checkpoint resume and export round trip (small widths)."""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from genjax.nets.gmm import (
    GMMParams,
    gmm_log_prob,
    gmm_mode_mean,
    gmm_sample,
    gmm_sampled_mode_mean,
)
from genjax.neural_mp.model import NeuralMP, PolicyConfig, count_params, init_params, small_config
from genjax.neural_mp.rollout import select_best
from genjax.neural_mp.spheres import RobotSDF
from genjax.neural_mp.train import ShardSource, TrainConfig, WindowStream, train


def test_gmm_log_prob_matches_scipy():
    rng = np.random.default_rng(0)
    k, d = 5, 7
    logits = rng.normal(size=(3, k))
    means = rng.normal(size=(3, k, d))
    stds = rng.uniform(0.2, 1.5, size=(3, k, d))
    x = rng.normal(size=(3, d))
    w = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    ref = [
        np.log(
            sum(
                w[b, j] * stats.multivariate_normal(means[b, j], np.diag(stds[b, j] ** 2)).pdf(x[b])
                for j in range(k)
            )
        )
        for b in range(3)
    ]
    p = GMMParams(*(jnp.asarray(a, jnp.float32) for a in (logits, means, stds)))
    np.testing.assert_allclose(
        np.asarray(gmm_log_prob(p, jnp.asarray(x, jnp.float32))), ref, rtol=1e-4
    )


def test_gmm_one_mode_golden_and_sampling():
    # One 1-D standard normal: log p(0) = -0.5 log(2 pi) = -0.918939.
    p = GMMParams(jnp.zeros((1,)), jnp.zeros((1, 1)), jnp.ones((1, 1)))
    assert float(gmm_log_prob(p, jnp.zeros((1,)))) == pytest.approx(-0.9189385, abs=1e-6)
    # Two separated modes with weights 0.8/0.2: sample shares and the top-mode mean.
    p = GMMParams(jnp.log(jnp.array([0.8, 0.2])), jnp.array([[-5.0], [5.0]]), jnp.full((2, 1), 0.1))
    pb = jax.tree.map(lambda a: jnp.broadcast_to(a, (20000,) + a.shape), p)
    s = np.asarray(gmm_sample(GMMParams(*pb), jax.random.PRNGKey(0)))[:, 0]
    assert abs(np.mean(s < 0) - 0.8) < 0.02
    assert float(gmm_mode_mean(p)[0]) == -5.0
    # robomimic's low-noise evaluation: a mode drawn by weight, its mean exactly (no noise).
    m = np.asarray(gmm_sampled_mode_mean(GMMParams(*pb), jax.random.PRNGKey(1)))[:, 0]
    assert set(np.unique(m)) == {-5.0, 5.0} and abs(np.mean(m < 0) - 0.8) < 0.02


@pytest.fixture(scope="module")
def tiny():
    cfg = small_config(
        num_robot_points=64,
        num_obstacle_points=64,
        sa1_centres=16,
        sa2_centres=8,
        sa1_samples=8,
        sa2_samples=8,
        lstm_features=32,
        dropout_rate=0.0,
    )
    return cfg, jax.jit(lambda k: init_params(cfg, k))(jax.random.PRNGKey(0))


def test_lstm_history_window(tiny):
    cfg, params = tiny
    model = NeuralMP(cfg)
    emb = jax.random.normal(
        jax.random.PRNGKey(1), (2, 3, cfg.pcd_head[-1] + 2 * cfg.joint_encoder[-1])
    )
    win = model.apply(params, emb[:, :2], method=NeuralMP.decode_window)
    step = lambda prev, cur, first: model.apply(
        params, prev, cur, jnp.full((2,), first), method=NeuralMP.decode_step
    )
    # Step t > 0 sees exactly (emb_{t-1}, emb_t) from the zero state = the training window.
    np.testing.assert_allclose(step(emb[:, 0], emb[:, 1], False).means, win.means[:, 1], atol=1e-5)
    # Step 0 sees emb_0 alone = the window's first output; prev is then ignored.
    np.testing.assert_allclose(step(emb[:, 2], emb[:, 0], True).means, win.means[:, 0], atol=1e-5)
    # The previous step matters when t > 0 (history 2 is used, not ignored).
    diff = np.abs(np.asarray(step(emb[:, 2], emb[:, 1], False).means - win.means[:, 1])).max()
    assert diff > 1e-4


def test_thesis_model_size():
    p = jax.eval_shape(lambda k: init_params(PolicyConfig(), k), jax.random.PRNGKey(0))
    n = count_params(p)
    assert 2.0e7 < n < 2.4e7, n  # thesis: ~20M (PointNet++ 4M + LSTM 16M)
    assert 1.6e7 < count_params(p["params"]["lstm"]) < 1.8e7


def test_select_best_golden():
    reached = jnp.array([False, True, True, True])
    score = jnp.array([0, 7, 2, 2])
    dist = jnp.array([0.5, 0.05, 0.08, 0.01])
    assert int(select_best(reached, score, dist)) == 2  # fewest among reached, first on ties
    assert int(select_best(jnp.zeros(4, bool), score, dist)) == 3  # none reached: nearest


def _box_points(centre, half, n, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-1, 1, (n, 3))
    axis = rng.integers(3, size=n)
    p[np.arange(n), axis] = np.sign(p[np.arange(n), axis])
    return (np.asarray(centre) + p * np.asarray(half)).astype(np.float32)


def test_tto_scores_pick_the_collision_free_rollout():
    # Three joint paths from the same start: path 0 swings the arm (joint 1 forward)
    # through a box of points in front of the robot, path 1 turns away (joint 0 to +1.2
    # rad) and reaches its goal, path 2 turns the same way but stops short. TTO must pick 1.
    sdf = RobotSDF()
    home = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785], np.float32)
    p_ee = np.asarray(sdf.kin.fk(jnp.asarray(home))[0])
    obstacles = jnp.asarray(_box_points(p_ee + np.array([0.15, 0.0, -0.1]), [0.08, 0.3, 0.1], 1024))
    t = np.linspace(0, 1, 21)[:, None]
    forward = home + t * np.array([0, 0.9, 0, 0.6, 0, 0, 0], np.float32)
    away = home + t * np.array([1.2, 0, 0, 0, 0, 0, 0], np.float32)
    paths = np.stack([forward, away, away * 0.0 + away[10]])
    count = jax.jit(jax.vmap(jax.vmap(lambda q: sdf.count_inside(q, obstacles, 0.01))))
    score = np.asarray(count(jnp.asarray(paths[:, 1:]))).sum(1)
    assert score[0] > 50 and score[1] == 0 and score[2] == 0
    goal_dist = np.linalg.norm(paths[:, -1] - away[-1], axis=1)
    reached = goal_dist < 0.1
    reached[0] = True  # even if the colliding path had reached its goal, it loses
    assert int(select_best(jnp.asarray(reached), jnp.asarray(score), jnp.asarray(goal_dist))) == 1
    # The in-hand cuboid counts too: a 20 cm box in the hand of the "away" path hits
    # points placed where the hand passes.
    p_hand, r_hand = (np.asarray(a) for a in sdf.hand_pose(jnp.asarray(away[10])))
    pts = jnp.asarray(_box_points(p_hand + r_hand @ np.array([0, 0, 0.25]), [0.02] * 3, 64))
    box = (
        jnp.array([0.0, 0.0, 0.2]),
        jnp.array([1.0, 0, 0, 0]),
        jnp.full(3, 0.1),
        jnp.asarray(True),
    )
    bare = int(sdf.count_inside(jnp.asarray(away[10]), pts, 0.01))
    held = int(sdf.count_inside(jnp.asarray(away[10]), pts, 0.01, box))
    assert bare == 0 and held == 64


def _synthetic_shard(n: int, seed: int, num_obstacle: int) -> dict:
    """Straight-line trajectories (constant joint velocity) between random configurations:
    delta_q_t = q_t - q_{t-1}, learnable only from the 2-step history."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(-1.0, 1.0, (n, 7))
    g = s + rng.uniform(-1.5, 1.5, (n, 7))
    t = np.linspace(0.0, 1.0, 50)[None, :, None]
    traj = (s[:, None] + t * (g - s)[:, None]).astype(np.float32)
    obs = (rng.uniform(-0.3, 0.3, (n, num_obstacle, 3)) + np.array([0.5, 0.0, 0.3])).astype(
        np.float32
    )
    return {
        "trajectory": traj,
        "obstacle_points": obs,
        "in_hand_points": rng.normal(0, 0.03, (n, 256, 3)).astype(np.float32),
        "has_in_hand": rng.uniform(size=n) < 0.5,
        "seed": np.arange(n) + 1000 * seed,
        "scene_json": np.array([f"scene-{seed}-{i % 8}" for i in range(n)]),
    }


def _train_cfg(cfg, steps, **kw):
    return TrainConfig(
        model=cfg,
        batch_size=16,
        learning_rate=2e-3,
        num_steps=steps,
        log_every=10,
        eval_every=steps,
        eval_batches=2,
        checkpoint_every=40,
        robot_points="spheres",
        holdout_fraction=0.25,
        steps_per_block=1000,
        **kw,
    )


def test_window_stream_reads_a_whole_dataset_buffer_once(tiny):
    cfg, _ = tiny
    shards = [_synthetic_shard(16, i, 64) for i in range(3)]
    loads = []
    src = ShardSource(loader=lambda i: loads.append(i) or shards[i], num_shards=3)
    tc = dataclasses.replace(_train_cfg(cfg, 10, buffer_shards=8), steps_per_block=2)
    stream = WindowStream(src, tc)
    batches = [stream.batch(s) for s in range(7)]  # four blocks
    assert sorted(loads) == [0, 1, 2]
    resumed = WindowStream(ShardSource(shards), tc)  # starts in block 2: the same batches
    for s in (5, 6, 0):
        for k, v in resumed.batch(s).items():
            np.testing.assert_array_equal(batches[s][k], v)
    assert len({tuple(b["g"][0]) for b in batches}) > 1


def test_window_stream_is_deterministic_and_split(tiny):
    cfg, _ = tiny
    src = ShardSource([_synthetic_shard(16, i, 64) for i in range(3)])
    tc = _train_cfg(cfg, 10, buffer_shards=2)
    a, b = WindowStream(src, tc).batch(5), WindowStream(src, tc).batch(5)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert a["q"].shape == (16, 2, 7) and a["obstacles"].shape == (16, 64, 3)
    np.testing.assert_allclose(a["dq"][:, 0], a["q"][:, 1] - a["q"][:, 0], atol=1e-6)
    held = WindowStream(src, tc, holdout=True).batch(0)
    train_goals = {
        tuple(np.round(g, 5)) for s in range(10) for g in WindowStream(src, tc).batch(s)["g"]
    }
    assert not any(tuple(np.round(g, 5)) in train_goals for g in held["g"])


def test_nll_drops_on_tiny_dataset(tiny):
    cfg, _ = tiny
    src = ShardSource([_synthetic_shard(48, i, 64) for i in range(2)])
    kept = []
    best_fn = lambda step, params, nll: kept.append((step, nll, jax.tree.leaves(params)[0].shape))
    res = train(dataclasses.replace(_train_cfg(cfg, 60), eval_every=20), src, best_fn=best_fn)
    start_nll, end_nll = res.history[0]["train/nll"], res.history[-1]["train/nll"]
    assert [h["step"] for h in res.history] == [10, 20, 30, 40, 50, 60]
    # Every held-out evaluation that beats the best so far is handed on; the result names the best.
    evals = [(h["step"], h["eval/nll"]) for h in res.history if "eval/nll" in h]
    assert [s for s, _ in evals] == [20, 40, 60] and kept[0][0] == 20
    assert all(b[1] < a[1] for a, b in zip(kept, kept[1:], strict=False))
    assert res.best == {"step": min(evals, key=lambda e: e[1])[0], "eval/nll": min(n for _, n in evals)}
    # Scaled units (delta_q / 0.1): the untrained GMM sits near 4 nats; the 2-step history
    # makes the constant-velocity data predictable (measured: ~3.2 over steps 1-10 -> ~-3).
    assert end_nll < start_nll - 4.0, (start_nll, end_nll)
    assert res.metrics["eval/nll"] < start_nll - 3.0  # held-out scenes improve too


def test_max_seconds_stops_then_evaluates_and_checkpoints(tiny, tmp_path):
    from genjax.checkpoint import Checkpointer

    cfg, _ = tiny
    src = ShardSource([_synthetic_shard(48, i, 64) for i in range(2)])
    ckpt = str(tmp_path / "ckpt")
    # A budget the first step (its compile included) already exceeds: one step, then the
    # final record, held-out evaluation and checkpoint of a finished run.
    res = train(_train_cfg(cfg, 1000, max_seconds=1e-6), src, checkpoint_dir=ckpt)
    assert res.metrics["step"] == 1 and [h["step"] for h in res.history] == [1]
    assert "eval/nll" in res.metrics
    c = Checkpointer(ckpt)
    try:
        assert c.latest_step() == 1
    finally:
        c.close()


@pytest.mark.slow
def test_checkpoint_resume_continues(tiny, tmp_path):
    cfg, _ = tiny
    src = ShardSource([_synthetic_shard(48, i, 64) for i in range(2)])
    ckpt = str(tmp_path / "ckpt")
    first = train(_train_cfg(cfg, 10), src, checkpoint_dir=ckpt)
    res = train(_train_cfg(cfg, 30), src, checkpoint_dir=ckpt, resume=True)
    assert [h["step"] for h in res.history] == [20, 30]  # resumed after step 10
    assert res.history[0]["train/nll"] < first.history[0]["train/nll"]
    # The stream is a pure function of (seed, step): a straight 30-step run matches.
    straight = train(_train_cfg(cfg, 30), src)
    for a, b in zip(jax.tree.leaves(res.params), jax.tree.leaves(straight.params), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-4, atol=2e-5)


def test_export_round_trip(tiny, tmp_path):
    from genjax.neural_mp.export import export_policy, load_policy, policy_step_fn

    cfg, params0 = tiny
    out = export_policy(str(tmp_path / "export"), params0, cfg, "spheres", platforms=("cpu",))
    params, cfg2, kind = load_policy(out)
    assert cfg2 == cfg and kind == "spheres"
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(params0), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    meta = json.loads((tmp_path / "export" / "policy.json").read_text())
    assert meta["exported_file"] == "policy_step.jaxexport" and meta["platforms"] == ["cpu"]
    blob = (tmp_path / "export" / "policy_step.jaxexport").read_bytes()
    exported = jax.export.deserialize(bytearray(blob))
    rng = np.random.default_rng(0)
    xyz = jnp.asarray(rng.uniform(-0.5, 0.5, (3, cfg.num_points, 3)), jnp.float32)
    q = jnp.asarray(rng.uniform(-1, 1, (3, 7)), jnp.float32)
    e = jnp.zeros((3, cfg.pcd_head[-1] + 2 * cfg.joint_encoder[-1]))
    first = jnp.ones((3,), bool)
    got = exported.call(xyz, q, q, e, first)
    want = jax.jit(policy_step_fn(params0, cfg))(xyz, q, q, e, first)
    assert got[1].shape == (3, cfg.num_modes, 7) and got[3].shape == e.shape
    for a, b in zip(got, want, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


def test_interrupted_export_over_an_older_one_is_refused(tiny, tmp_path, monkeypatch):
    """policy.json goes last with the sha256 of the others: a second export killed before
    it leaves the first one's policy.json beside the second one's weights, and loading
    refuses the mix instead of running it."""
    import genjax.neural_mp.export as E

    cfg, params0 = tiny
    out = str(tmp_path / "export")
    E.export_policy(out, params0, cfg, "spheres", platforms=("cpu",))
    real = E.write_bytes

    def killed_at_config(path, data):
        if os.path.basename(path) == E.CONFIG_FILE:
            raise KeyboardInterrupt
        real(path, data)

    monkeypatch.setattr(E, "write_bytes", killed_at_config)
    with pytest.raises(KeyboardInterrupt):
        E.export_policy(out, jax.tree.map(lambda x: x + 1.0, params0), cfg, "spheres",
                        platforms=("cpu",))  # fmt: skip
    with pytest.raises(ValueError, match="weights.safetensors: not the file policy.json"):
        E.load_policy(out)


@pytest.mark.slow
def test_cli_train_resume_export_eval_on_shards(tmp_path):
    """Shards written by the data engine's `ShardWriter` -> `genjax train-mp` (mesh robot
    points) -> `--resume` -> export -> `genjax mp-eval neural-mp:EXPORT` -> report."""
    from envs_mjx.assets.scenes.problems import Problem, write_problems
    from genjax.cli import main
    from genjax.datagen.shards import ShardWriter

    box = {
        "type": "box",
        "position": [0.6, 0.0, 0.2],
        "quaternion_wxyz": [1.0, 0, 0, 0],
        "half_extents": [0.05, 0.2, 0.2],
    }
    writer = ShardWriter(tmp_path / "data", {"test": 1})
    for s in range(2):
        cols = _synthetic_shard(24, s, 4096)
        n = len(cols["trajectory"])
        scenes = [
            json.dumps(
                {
                    "name": f"p{s}_{i}",
                    "start": [0.0] * 7,
                    "goal": [0.0] * 7,
                    "obstacles": [dict(box, position=[0.6, 0.1 * (i % 5), 0.2])],
                    "in_hand": None,
                }
            )
            for i in range(n)
        ]
        cols = {**cols, "scene_json": np.array(scenes, dtype=object)}
        writer.write((s, s + 1), cols, {"unit": np.array([s])})
    run = tmp_path / "run"
    common = [
        "train-mp",
        "--data",
        str(tmp_path / "data"),
        "--out",
        str(run),
        "--small",
        "--train.log_every",
        "2",
        "--train.eval_every",
        "4",
        "--train.checkpoint_every",
        "2",
        "--train.eval_batches",
        "1",
        "--train.holdout_fraction",
        "0.3",
    ]
    assert main(common + ["--steps", "4"]) == 0
    assert main(common + ["--steps", "6", "--resume"]) == 0
    recs = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs] == [2, 4, 6] and "eval/nll" in recs[1]
    assert json.loads((run / "config.json").read_text())["train"]["robot_points"] == "mesh"
    assert (run / "export" / "weights.safetensors").exists() and list(
        (run / "tensorboard").iterdir()
    )
    # The export is the best held-out evaluation's (kept in best/ across the resume); the
    # last step's is in export_last/.
    meta = json.loads((run / "export" / "policy.json").read_text())["metadata"]
    best = json.loads((run / "eval.json").read_text())["best"]
    assert meta["selected"] == "best held-out NLL" and meta["steps"] == best["step"] in (4, 6)
    assert meta["last_step"] == 6 and (run / "export_last" / "policy_step.jaxexport").exists()
    assert not (run / "best" / "policy_step.jaxexport").exists()
    pf = tmp_path / "problems.json"
    home = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
    write_problems(pf, [Problem("p", home, tuple(np.add(home, 0.2)), (box,), None)])
    out = tmp_path / "report.json"
    assert (
        main(
            [
                "mp-eval",
                "--problems",
                str(pf),
                "--planner",
                f"neural-mp:{run / 'export'}",
                "--budget",
                "5",
                "--out",
                str(out),
                "--tto.num_rollouts",
                "4",
                "--tto.max_steps",
                "5",
            ]
        )
        == 0
    )
    rep = json.loads(out.read_text())
    assert rep["aggregate"]["num_problems"] == 1 and rep["problems"][0]["found_path"]
    assert rep["tto"]["num_rollouts"] == 4


def test_policy_side_imports_without_ompl():
    """The GPU machine has no OMPL: the policy, its SDF and rollouts must not import it."""
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['ompl'] = None\n"
        "import genjax.neural_mp.spheres, genjax.neural_mp.rollout, genjax.planning.pointcloud\n"
        "import genjax.planning as p\n"
        "try:\n    p.plan\nexcept ImportError:\n    print('lazy-ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "lazy-ok" in out.stdout


def test_base_rollout_draws_its_mode_by_weight(tiny):
    # A GMM that ignores its input: mode 0 steps +0.02 rad on joint 0 (weight 0.3), the
    # others -0.02 (0.7 together). The base rollout (not stochastic, deterministic_mode
    # "sample", the default) takes exactly one mode's mean per step, drawn by weight, so
    # both signs occur; "top" would take mode 0 (the heaviest single mode) every step.
    from genjax.neural_mp.rollout import NeuralMPPlanner, TTOConfig

    cfg, params = tiny
    params = jax.tree.map(lambda x: x, params)  # a copy: the fixture is shared
    gmm = params["params"]["gmm"]
    k = cfg.num_modes
    step = np.zeros((k, 7), np.float32)
    step[:, 0] = -0.02 / cfg.delta_scale
    step[0, 0] = 0.02 / cfg.delta_scale
    w = np.full(k, 0.7 / (k - 1))
    w[0] = 0.3
    zero = lambda name: jnp.zeros_like(gmm[name]["kernel"])
    gmm["means"] = {"kernel": zero("means"), "bias": jnp.asarray(step.ravel())}
    gmm["logits"] = {"kernel": zero("logits"), "bias": jnp.asarray(np.log(w), jnp.float32)}
    tto = TTOConfig(num_rollouts=1, stochastic=False, max_steps=40, goal_tolerance=0.0)
    planner = NeuralMPPlanner(params, cfg, tto, robot_points_kind="spheres")
    home = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785], np.float32)
    obstacles = np.full((cfg.num_obstacle_points, 3), 2.0, np.float32)
    qs = np.asarray(planner.run(home, home + 0.5, obstacles, seed=3).qs[0])
    dq = np.diff(qs[:, 0])
    np.testing.assert_allclose(np.abs(dq), 0.02, atol=1e-5)  # a mode's mean, no noise
    assert 0.1 < np.mean(dq > 0) < 0.55  # weight 0.3 over 40 draws


def test_resumed_best_restarts_when_the_data_grew(tmp_path, capsys):
    # The kept best (OUT/best/policy.json metadata) is resumed only on the data it was
    # scored on: the held-out batches come from the shards, so a grown dataset restarts it.
    from genjax.neural_mp.cli import _resumed_best

    best = tmp_path / "best"
    assert _resumed_best(str(best), 3) is None  # none kept yet
    best.mkdir()
    meta = {"metadata": {"step": 15000, "eval/nll": -3.98, "num_shards": 3}}
    (best / "policy.json").write_text(json.dumps(meta))
    assert _resumed_best(str(best), 3) == {"step": 15000, "eval/nll": -3.98}
    assert _resumed_best(str(best), 5) is None
    assert "restarts" in capsys.readouterr().err
