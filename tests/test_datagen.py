"""Neural MP data engine: crash-safe shards, exact resume, determinism, Ray, the CLI."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from genjax.datagen import (
    DatagenConfig,
    ShardWriter,
    generate,
    read_dataset,
    read_manifest,
    run_unit,
)
from genjax.datagen.cli import main as datagen_main

ROOT = Path(__file__).resolve().parents[1]

# ----------------------------------------------------------------------------- shards

_WRITER = textwrap.dedent("""
    import sys, numpy as np
    from genjax.datagen.shards import ShardWriter
    w = ShardWriter(sys.argv[1], config={"kind": "test"})
    for u in range(w.units_done, 40):
        n = 1 + u % 3  # rows of unit u: a pure function of u
        rows = np.arange(n, dtype=np.float32)[:, None, None] + u * 10
        w.write((u, u + 1), {"x": np.broadcast_to(rows, (n, 20000, 3)).copy(), "u": np.full(n, u)},
                {"u": np.array([u])}, complete=u == 39)
""")


def _rows(u: int) -> np.ndarray:
    return np.arange(1 + u % 3, dtype=np.float32) + u * 10


def test_shard_writer_killed_mid_write_resumes_exactly(tmp_path):
    d = tmp_path / "ds"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(d)], env=env)
    # Kill it while a shard is being written: a temp file exists and shards are listed.
    deadline = time.time() + 60
    while time.time() < deadline:
        m = read_manifest(d) if (d / "manifest.json").exists() else None
        if m and len(m["shards"]) >= 3 and list(d.glob(".shard_*.tmp")):
            break
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    m = read_manifest(d)
    assert 3 <= len(m["shards"]) < 40 and not m["complete"]
    # Every listed shard opens and holds exactly its units; nothing half-written is listed.
    for s in m["shards"]:
        with h5py.File(d / s["file"], "r") as f:
            (u,) = range(*s["units"])
            np.testing.assert_array_equal(f["trajectories/x"][:, 0, 0], _rows(u))
    w = ShardWriter(d, config={"kind": "test"})  # resume: cleans the killed writer's temp file
    assert not list(d.glob(".*.tmp")) and w.units_done == len(m["shards"])
    with pytest.raises(ValueError, match="kind: differs"):
        ShardWriter(d, config={"kind": "other"})
    subprocess.run([sys.executable, "-c", _WRITER, str(d)], env=env, check=True)
    ds = read_dataset(d)
    # Equal to an uninterrupted run: every unit once, in order.
    want = np.concatenate([_rows(u) for u in range(40)])
    np.testing.assert_array_equal(ds["x"][:, 0, 0], want)
    np.testing.assert_array_equal(
        ds["u"], np.concatenate([np.full(1 + u % 3, u) for u in range(40)])
    )
    m = read_manifest(d)
    assert m["complete"] and m["units_done"] == 40 and m["num_trajectories"] == len(want)
    assert read_dataset(d, "problems")["u"].tolist() == list(range(40))


# ----------------------------------------------------------------------------- datagen

#: Small, fast work units: 1 problem per scene, small deterministic planning budgets.
SMALL = dict(
    workers=0,
    tight_space_ratio=0.0,  # no IK compile in the fast tests (tight goals: test_scenes, benchmark)
    seed=3,
    problems_per_scene=1,
    problem_tries=2,
    max_checks=2500,
    simplify_checks=800,
    shard_size=1,
    obstacle_points=512,
    in_hand_points=32,
    budget=60.0,
)


@pytest.mark.slow  # ~60 s: 10 scenes of IK + checker compiles
def test_unit_problem_types_follow_the_ratios():
    # 10 units x 4 problems of the default (thesis) ratios, no planning: every slot is
    # filled with its seed-decided type, so tight and in-hand shares are 0.5 +- 0.15 (the
    # old fall-back-to-free sampler gave 21% tight), every problem passes the expert's
    # checker and every tight goal puts the TCP inside a task region of its own scene.
    from envs_mjx.assets.scenes import generate_scene, problem_type, problem_types
    from envs_mjx.robots.panda.kinematics import PandaKinematics
    from envs_mjx.robots.panda.model import panda_spec
    from genjax.datagen import sample_unit_problems, unit_seed
    from genjax.datagen.neural_mp import _problem_config
    from genjax.planning import CheckerConfig, CollisionChecker, Obstacles
    from genjax.planning.collision import held_object

    cfg = DatagenConfig(seed=1, problems_per_scene=4)
    fk = PandaKinematics.from_model(panda_spec("auto")[0].compile()).fk
    probs, tight_ok = [], 0
    for u in range(10):
        got = sample_unit_problems(cfg, u)
        want = problem_types(4, unit_seed(1, u), _problem_config(cfg))
        assert [problem_type(p) for p in got] == [
            ("tight" if t else "free") + ("_inhand" if h else "") for t, h in want
        ]
        for p in got:
            ck = CollisionChecker(
                Obstacles.from_shapes(list(p.obstacles)), CheckerConfig(), **held_object(p.in_hand)
            )
            assert ck.check(np.stack([p.start, p.goal])).all(), p.name
            if "_tight" in p.name:
                k = p.name.split("_")[0]
                seed = (
                    unit_seed(1, u)
                    if k == f"unit{u}"
                    else unit_seed(unit_seed(1, u), int(k.split("s")[-1]))
                )
                sc = generate_scene(seed)
                assert list(p.obstacles) == sc.obstacles()
                tcp = np.asarray(fk(np.asarray(p.goal, np.float32))[0], float)
                assert any(r.contains(tcp, tol=0.005) for _, r in sc.regions), p.name
                tight_ok += 1
        probs += got
    assert len(probs) == 40
    tight = np.mean(["_tight" in p.name for p in probs])
    held = np.mean([p.in_hand is not None for p in probs])
    assert abs(tight - 0.5) <= 0.15 and abs(held - 0.5) <= 0.15, (tight, held)
    assert tight_ok == round(tight * 40) > 0


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("ref")
    cfg = DatagenConfig(num_trajectories=4, out=str(d), **SMALL)
    summary = generate(cfg, progress=False)
    return cfg, summary, read_dataset(d), read_dataset(d, "problems")


def _assert_same(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for k in a:
        if k in ("planner_time", "cpu_s"):  # timings
            continue
        if a[k].dtype == object:
            assert list(a[k]) == list(b[k]), k
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_datagen_records_are_valid_trajectories(reference):
    from envs_mjx.assets.scenes import validate_problem

    cfg, summary, ds, probs = reference
    n = len(ds["start"])
    assert n >= cfg.num_trajectories and n % 2 == 0
    assert ds["trajectory"].shape == (n, 50, 7) and ds["obstacle_points"].shape == (n, 512, 3)
    assert ds["in_hand_points"].shape == (n, 32, 3) and ds["seed"].dtype == np.int64
    np.testing.assert_array_equal(ds["trajectory"][:, 0], ds["start"])
    np.testing.assert_array_equal(ds["trajectory"][:, -1], ds["goal"])  # relabelled goal
    assert np.abs(np.diff(ds["trajectory"], axis=1)).max() <= 0.1 + 1e-6
    # Forward then reversed, mirrored.
    assert not ds["reversed"][0::2].any() and ds["reversed"][1::2].all()
    np.testing.assert_array_equal(ds["trajectory"][1::2], ds["trajectory"][0::2, ::-1])
    for i in range(n):
        p = validate_problem(json.loads(ds["scene_json"][i]))
        np.testing.assert_allclose(p.start, ds["start"][i], atol=1e-6)
        np.testing.assert_allclose(p.goal, ds["goal"][i], atol=1e-6)
        assert (p.in_hand is not None) == ds["has_in_hand"][i]
        if not ds["has_in_hand"][i]:
            assert not ds["in_hand_points"][i].any()
    assert probs["accepted"].sum() * 2 == n and summary["accepted"] == probs["accepted"].sum()
    assert (ds["path_length"] > 0).all() and (probs["cpu_s"] > 0).all()


def test_units_are_pure_functions_of_seed_and_index(reference):
    # Work units are what workers compute in any order and process: recomputing two of them
    # here, in reverse order, gives exactly the stored rows.
    cfg, _, ds, _ = reference
    units = sorted(set(ds["unit"].tolist()))[:2]
    for u in reversed(units):
        r = run_unit(cfg, u)
        rows = ds["unit"] == u
        _assert_same(
            {k: v for k, v in r["trajectories"].items()}, {k: v[rows] for k, v in ds.items()}
        )


def test_datagen_extends_and_resumes_in_process(reference, tmp_path):
    cfg, _, ds, _ = reference
    first = generate(
        dataclasses.replace(cfg, out=str(tmp_path), num_trajectories=2), progress=False
    )
    assert first["trajectories"] >= 2
    again = generate(
        dataclasses.replace(cfg, out=str(tmp_path), num_trajectories=2), progress=False
    )
    assert again["new_units"] == 0  # already complete: nothing recomputed
    generate(dataclasses.replace(cfg, out=str(tmp_path)), progress=False)
    _assert_same(read_dataset(tmp_path), ds)
    with pytest.raises(ValueError, match="max_checks: differs"):
        generate(dataclasses.replace(cfg, out=str(tmp_path), max_checks=9), progress=False)


def test_cli_help_and_bad_value(capsys, tmp_path):
    with pytest.raises(SystemExit):
        datagen_main(["neural-mp", "--help"])
    out = capsys.readouterr().out
    assert "--max-checks" in out and "deterministic planning budget" in out
    assert datagen_main(["neural-mp", "--out", str(tmp_path), "--planner", "AIT"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "planner" in err[0]


@pytest.mark.slow
def test_cli_killed_job_resumes_to_the_uninterrupted_dataset(reference, tmp_path):
    cfg, _, ds, _ = reference
    args = [
        sys.executable,
        "-m",
        "genjax.cli",
        "datagen",
        "neural-mp",
        "--out",
        str(tmp_path),
        "--num-trajectories",
        str(cfg.num_trajectories),
        "--quiet",
    ]
    for k, v in SMALL.items():
        args += [f"--{k.replace('_', '-')}", str(v)]
    proc = subprocess.Popen(
        args,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        m = read_manifest(tmp_path) if (tmp_path / "manifest.json").exists() else None
        if m and m["units_done"] >= 1:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    m = read_manifest(tmp_path)
    assert m["units_done"] >= 1 and not m["complete"]
    generate(dataclasses.replace(cfg, out=str(tmp_path)), progress=False)
    _assert_same(read_dataset(tmp_path), ds)


@pytest.mark.slow
def test_ray_two_workers_give_the_same_dataset(reference, tmp_path):
    cfg, _, ds, probs = reference
    summary = generate(dataclasses.replace(cfg, out=str(tmp_path), workers=2), progress=False)
    assert summary["new_units"] >= read_manifest(tmp_path)["units_done"]
    _assert_same(read_dataset(tmp_path), ds)
    _assert_same(read_dataset(tmp_path, "problems"), probs)


def test_process_workers_give_the_same_dataset(reference, tmp_path):
    # The stdlib backend (machines without Ray, e.g. the GPU machine): two spawned worker
    # processes compute the units out of order; the shards equal the in-process reference.
    cfg, _, ds, probs = reference
    generate(
        dataclasses.replace(cfg, out=str(tmp_path), workers=2, backend="processes"),
        progress=False,
    )
    _assert_same(read_dataset(tmp_path), ds)
    _assert_same(read_dataset(tmp_path, "problems"), probs)


def test_backend_auto_uses_processes_without_ray(monkeypatch, tmp_path):
    import importlib.util

    from envs_mjx.core.config import ConfigError
    from genjax.datagen import neural_mp as nm

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "ray" else real(n, *a)
    )
    ex = nm._executor(DatagenConfig(workers=3, out=str(tmp_path)))
    try:
        assert isinstance(ex, nm._Processes) and ex.capacity() == 3 * ex.cfg.inflight_per_worker
    finally:
        ex.close()
    assert isinstance(nm._executor(DatagenConfig(workers=0, out=str(tmp_path))), nm._InProcess)
    with pytest.raises(ConfigError, match="^backend: "):
        nm._executor(DatagenConfig(workers=1, backend="processes", ray_address="auto"))


def test_problem_set_is_deterministic_held_out_and_loads(tmp_path, capsys):
    # `genjax datagen neural-mp-problems`: 3 problems of seed 7 (one unit of 4), the same
    # file twice, loadable by mp-eval's reader, names unique and per-unit; the training
    # dataset's own seed is refused with one line naming the field.
    from envs_mjx.assets.scenes.problems import load_problems
    from genjax.datagen.shards import ShardWriter

    a, b = tmp_path / "a.json", tmp_path / "b.json"
    args = ["neural-mp-problems", "--num-problems", "3", "--seed", "7"]
    assert datagen_main([*args, "--out", str(a)]) == 0
    assert datagen_main([*args, "--out", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()
    probs = load_problems(a)
    assert len(probs) == 3 and len({p.name for p in probs}) == 3
    assert all(p.name.startswith("unit0") for p in probs) and all(p.obstacles for p in probs)
    ds = tmp_path / "train"
    ShardWriter(ds, config={"seed": 7})
    capsys.readouterr()
    assert datagen_main([*args, "--out", str(a), "--exclude-dataset", str(ds)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "seed" in err[0] and "held-out" in err[0]
