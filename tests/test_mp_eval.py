"""Motion-planning evaluator: M-piNets success on known-good, known-colliding, off-goal and
out-of-limit paths (exact MuJoCo checks), the report, the CLI, and planners end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from envs_mjx.assets.scenes.problems import CollisionChecker, Problem, write_problems
from genjax.neural_mp.evaluate import (
    _TCP,
    EvalConfig,
    evaluate_path,
    interpolate,
    pose_error,
    run_evaluation,
)

HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def _q(j0: float) -> np.ndarray:
    q = HOME.copy()
    q[0] = j0
    return q


@pytest.fixture(scope="module")
def scene():
    # A 10 cm cube centred on the TCP of HOME with joint 0 at -1.0 rad (TCP there at
    # (0.166, -0.258, 0.490) m). Start HOME (j0 = 0), goal j0 = +0.5: turning straight
    # there keeps the hand ~0.3 m from the cube; a detour through j0 = -1.0 hits it.
    tcp = _TCP()
    centre = tcp(_q(-1.0))[0]
    box = {
        "type": "box",
        "position": [float(v) for v in centre],
        "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0],
        "half_extents": [0.05, 0.05, 0.05],
    }
    problem = Problem("cube", tuple(HOME), tuple(_q(0.5)), (box,), None)
    checker = CollisionChecker(problem.obstacles, None, 0.0)
    return problem, checker, tcp


def test_interpolate_resolution_keeps_waypoints():
    path = np.array([np.zeros(7), np.full(7, 0.1), np.full(7, 0.1)])
    dense = interpolate(path, 0.03)
    assert len(dense) == 1 + 4 + 1  # ceil(0.1 / 0.03) = 4 steps, then a zero-length step
    np.testing.assert_allclose(dense[4], path[1])
    assert np.max(np.abs(np.diff(dense, axis=0))) <= 0.03 + 1e-12


def test_pose_error_golden(scene):
    _, _, tcp = scene
    pos, ang = pose_error(tcp, HOME, HOME)
    assert pos == pytest.approx(0.0, abs=1e-6) and ang == pytest.approx(0.0, abs=0.05)
    # Turning joint 7 (about the flange axis) by 20 deg rotates the TCP by 20 deg in place.
    q = HOME.copy()
    q[6] += np.radians(20.0)
    pos, ang = pose_error(tcp, q, HOME)
    assert pos < 1e-4 and ang == pytest.approx(20.0, abs=0.05)


def test_good_and_colliding_paths(scene):
    problem, checker, tcp = scene
    cfg = EvalConfig()
    good = evaluate_path(problem, np.stack([HOME, _q(0.5)]), checker, tcp, cfg)
    assert good["success"] and not good["collision"] and good["reached_goal"]
    assert good["num_checked_states"] == 51  # 0.5 rad at 0.01 rad per state
    bad = evaluate_path(problem, np.stack([HOME, _q(-1.0), _q(0.5)]), checker, tcp, cfg)
    assert bad["collision"] and not bad["success"] and bad["reached_goal"]
    assert 0 < bad["first_collision_state"] < 100  # hit on the way to j0 = -1.0 (state 100)
    # Stopping 0.1 rad short of the goal: no collision but ~3 cm off -> not a success.
    short = evaluate_path(problem, np.stack([HOME, _q(0.4)]), checker, tcp, cfg)
    assert not short["collision"] and not short["reached_goal"] and not short["success"]
    assert 0.02 < short["position_error_m"] < 0.05  # 0.1 rad of joint 1 at ~0.4 m reach (either Franka)
    # Leaving the joint limits (joint 4 above its -0.0698 rad upper limit) fails.
    q = _q(0.25)
    q[3] = 0.1
    over = evaluate_path(problem, np.stack([HOME, q, _q(0.5)]), checker, tcp, cfg)
    assert over["joint_limit_violation"] and not over["success"]
    none = evaluate_path(problem, None, checker, tcp, cfg)
    assert not none["found_path"] and not none["success"] and not none["collision"]


def test_run_evaluation_report(scene, tmp_path):
    problem, _, _ = scene
    paths = {"a": np.stack([HOME, _q(0.5)]), "b": np.stack([HOME, _q(-1.0), _q(0.5)]), "c": None}
    problems = [Problem(n, problem.start, problem.goal, problem.obstacles, None) for n in paths]
    planner = lambda p, budget: (paths[p.name], {"budget_seen": budget})
    out = tmp_path / "report.json"
    rep = run_evaluation(problems, planner, 2.0, EvalConfig(warmup=False), out, "fixed")
    on_disk = json.loads(out.read_text())
    assert on_disk["aggregate"] == rep["aggregate"]
    agg = rep["aggregate"]
    assert agg["num_problems"] == 3
    assert agg["success_rate"] == pytest.approx(1 / 3) and agg["collision_rate"] == pytest.approx(
        1 / 3
    )
    assert agg["found_path_rate"] == pytest.approx(2 / 3)
    assert [r["success"] for r in rep["problems"]] == [True, False, False]
    assert all(r["budget_seen"] == 2.0 and r["within_budget"] for r in rep["problems"])


def test_run_evaluation_resumes_from_done(scene, tmp_path):
    # An interrupted report's results are kept and their problems not planned again.
    problem, _, _ = scene
    paths = {"a": np.stack([HOME, _q(0.5)]), "b": np.stack([HOME, _q(-1.0), _q(0.5)]), "c": None}
    problems = [Problem(n, problem.start, problem.goal, problem.obstacles, None) for n in paths]
    seen = []
    planner = lambda p, budget: seen.append(p.name) or (paths[p.name], {})
    cfg = EvalConfig(warmup=False)
    first = run_evaluation(problems[:2], planner, 2.0, cfg, None, "fixed")
    stale = {"name": "gone", "success": True, "planning_time_s": 0.0}  # not in this file
    rep = run_evaluation(problems, planner, 2.0, cfg, None, "fixed", done=first["problems"] + [stale])
    assert seen == ["a", "b", "c"]
    assert [r["name"] for r in rep["problems"]] == ["a", "b", "c"]
    assert rep["aggregate"]["num_problems"] == 3
    assert rep["aggregate"]["success_rate"] == pytest.approx(1 / 3)


def test_cli_shard_and_resume_errors(tmp_path, capsys):
    from genjax.cli import main

    pf = tmp_path / "p.json"
    write_problems(pf, [Problem("x", tuple(HOME), tuple(_q(0.5)), (), None)])
    out = tmp_path / "r.json"
    base = ["mp-eval", "--problems", str(pf), "--planner", "ompl:RRTConnect", "--out", str(out)]
    assert main(base + ["--shard", "4/4"]) == 2 and "shard" in capsys.readouterr().err
    assert main(base + ["--shard", "a/b"]) == 2 and "shard" in capsys.readouterr().err
    out.write_text(json.dumps({"planner": "ompl:BITstar", "budget_s": 10.0, "problems": []}))
    assert main(base + ["--resume"]) == 2
    err = capsys.readouterr().err
    assert "out:" in err and "ompl:BITstar" in err


def test_cli_shard_and_resume_keep_done_problems(tmp_path):
    # `--shard 1/2` takes problems 1 and 3 of four; with `--resume` and both already in the
    # report nothing is planned, and the kept results of this shard (not p0's) make the
    # new report.
    from genjax.cli import main

    pf = tmp_path / "p.json"
    write_problems(pf, [Problem(f"p{i}", tuple(HOME), tuple(_q(0.5)), (), None) for i in range(4)])
    out = tmp_path / "r.json"
    done = [
        {"name": f"p{i}", "success": i == 1, "collision": False, "planning_time_s": 0.5}
        for i in (0, 1, 3)
    ]
    out.write_text(json.dumps({"planner": "ompl:RRTConnect", "budget_s": 2.0, "problems": done}))
    argv = ["mp-eval", "--problems", str(pf), "--planner", "ompl:RRTConnect", "--budget", "2"]
    assert main(argv + ["--out", str(out), "--shard", "1/2", "--resume"]) == 0
    rep = json.loads(out.read_text())
    assert [r["name"] for r in rep["problems"]] == ["p1", "p3"]
    assert rep["aggregate"]["num_problems"] == 2 and rep["aggregate"]["success_rate"] == 0.5


def test_cli_errors_and_help(tmp_path, capsys):
    from genjax.cli import main

    assert main(["mp-eval", "--help"]) == 0
    assert "--eval.position_tolerance" in capsys.readouterr().out
    assert main(["train-mp", "--help"]) == 0
    assert "--model.lstm_features" in capsys.readouterr().out
    pf = tmp_path / "p.json"
    write_problems(pf, [Problem("x", tuple(HOME), tuple(_q(0.5)), (), None)])
    rc = main(
        ["mp-eval", "--problems", str(pf), "--planner", "rrt", "--out", str(tmp_path / "r.json")]
    )
    assert rc == 2 and "planner" in capsys.readouterr().err
    rc = main(
        [
            "mp-eval",
            "--problems",
            str(pf),
            "--planner",
            "ompl:NoSuch",
            "--out",
            str(tmp_path / "r.json"),
        ]
    )
    assert rc == 2 and "NoSuch" in capsys.readouterr().err


@pytest.mark.slow
def test_ompl_planner_cli_end_to_end(scene, tmp_path):
    from genjax.cli import main

    problem, _, _ = scene
    pf = tmp_path / "p.json"
    write_problems(pf, [problem])
    out = tmp_path / "r.json"
    # Warm-up on (default): the sphere checker's compilation is not timed.
    argv = ["mp-eval", "--problems", str(pf), "--planner", "ompl:RRTConnect", "--budget", "2"]
    assert main(argv + ["--out", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["aggregate"]["success_rate"] == 1.0 and rep["problems"][0]["planning_time_s"] < 5


@pytest.mark.slow
def test_neural_planner_end_to_end(scene, tmp_path):
    # An exported policy whose GMM ignores its input and always steps 0.05 rad on joint 0:
    # from HOME it reaches the goal (j0 = 0.5) after ~9 steps, is snapped onto it, and the
    # evaluator scores the path a success; TTO reports every rollout reaching the goal.
    import jax
    import jax.numpy as jnp

    from genjax.neural_mp.evaluate import neural_planner
    from genjax.neural_mp.export import export_policy
    from genjax.neural_mp.model import init_params, small_config
    from genjax.neural_mp.rollout import TTOConfig

    cfg = small_config(num_robot_points=64, num_obstacle_points=64, lstm_features=32)
    params = jax.jit(lambda k: init_params(cfg, k))(jax.random.PRNGKey(0))
    gmm = params["params"]["gmm"]
    step = np.zeros((cfg.num_modes, 7), np.float32)
    step[:, 0] = 0.05 / cfg.delta_scale
    gmm["means"] = {
        "kernel": jnp.zeros_like(gmm["means"]["kernel"]),
        "bias": jnp.asarray(step.ravel()),
    }
    gmm["stds"] = {
        "kernel": jnp.zeros_like(gmm["stds"]["kernel"]),
        "bias": jnp.full_like(gmm["stds"]["bias"], -12.0),
    }
    export_policy(str(tmp_path / "export"), params, cfg, "spheres", platforms=("cpu",))
    problem, _, _ = scene
    plan = neural_planner(str(tmp_path / "export"), tto=TTOConfig(num_rollouts=4, max_steps=20))
    path, info = plan(problem, 1.0)
    assert info["tto_reached"] and info["tto_num_reached"] == 4 and info["tto_score"] == 0
    np.testing.assert_allclose(path[-1], problem.goal, atol=1e-6)
    assert 10 <= len(path) <= 12
    rep = run_evaluation([problem], plan, 1.0, EvalConfig(warmup=False))
    assert rep["aggregate"]["success_rate"] == 1.0
