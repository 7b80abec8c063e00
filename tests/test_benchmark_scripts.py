"""Helpers the GPU benchmark scripts run on their logs (checked here, on CPU)."""

from __future__ import annotations

import pathlib
import shutil
import subprocess

import pytest

AWK = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "log_filter.awk"


def _load(name: str):
    """benchmarks/NAME.py as a module (the folder is not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, AWK.parent / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.skipif(shutil.which("awk") is None, reason="no awk")
def test_log_filter_keeps_evidence_once_and_counts_repeats():
    """skills_gpu.sh's filter drops warp's module-load lines, keeps every other line, and
    keeps each warning / overflow line at most three times, counting the rest."""
    lines = ["start", "Module mjwarp_x 1a2b load on device 'cuda:0' took 1.0 ms"]
    lines += ["Warning: nconmax overflow (increase nconmax)"] * 5 + [
        "solver iterations limit reached"
    ] * 2
    lines += ["[genjax] final evaluation: success_rate=0.9"]
    out = subprocess.run(
        ["awk", "-f", str(AWK)],
        input="\n".join(lines) + "\n",
        capture_output=True,
        text=True,
        check=True,
    ).stdout.splitlines()
    assert "Module" not in "".join(out)
    assert out.count("Warning: nconmax overflow (increase nconmax)") == 3
    assert out.count("solver iterations limit reached") == 2
    assert out[0] == "start" and "[genjax] final evaluation: success_rate=0.9" in out
    assert out[-1] == "[log_filter] 5 x: Warning: nconmax overflow (increase nconmax)"


def test_multi_handle_memory_keeps_the_rows_of_a_cut_run(tmp_path, monkeypatch):
    """A run stopped by a time limit after its first row leaves that row on disk."""
    import json

    mh = _load("multi_handle_memory")
    calls = []

    def fake_run(n, a):
        if calls:
            raise KeyboardInterrupt  # the cap ends the call during the second row
        calls.append(n)
        return {"handles": n, "step_ms": 4.0}

    monkeypatch.setattr(mh, "run", fake_run)
    out = tmp_path / "mh.json"
    with pytest.raises(KeyboardInterrupt):
        mh.main(["--handles", "100,500", "--baseline", "--out", str(out)])
    rec = json.loads(out.read_text())
    assert rec["complete"] is False and [r["handles"] for r in rec["results"]] == [0]


@pytest.mark.skipif(shutil.which("bash") is None or shutil.which("tar") is None, reason="no bash/tar")
def test_ckpt_carry_moves_the_newest_checkpoint_and_keeps_existing_runs(tmp_path):
    """ckpt_carry.sh: a run's newest checkpoint (+ config, metrics) travels as NAME.tar and
    unpacks into a fresh root; a run the root already holds is left as it is."""
    root, dest, fresh = tmp_path / "root", tmp_path / "ckpt", tmp_path / "fresh"
    run = root / "gh"
    for step in ("25", "100", "50"):
        (run / "checkpoints" / step).mkdir(parents=True)
        (run / "checkpoints" / step / "state").write_text(step)
    (run / "config.json").write_text("{}")
    (run / "metrics.jsonl").write_text('{"update": 100}\n')
    (fresh / "kept").mkdir(parents=True)
    (fresh / "kept" / "config.json").write_text("mine")
    script = AWK.parent / "ckpt_carry.sh"
    sh = (f"source {script}; ckpt_carry_out {root} {dest} gh nothing_here; "
          f"mkdir -p {tmp_path}/other/kept && echo theirs > {tmp_path}/other/kept/config.json && "
          f"(cd {tmp_path}/other && tar -cf {dest}/kept.tar kept/config.json); "
          f"ckpt_carry_in {fresh} {dest}")  # fmt: skip
    out = subprocess.run(["bash", "-c", sh], capture_output=True, text=True, check=True).stdout
    assert "carried out: gh (checkpoint 100)" in out
    assert sorted(p.name for p in dest.iterdir()) == ["gh.tar", "kept.tar"]
    assert sorted(p.name for p in (fresh / "gh" / "checkpoints").iterdir()) == ["100"]
    assert (fresh / "gh" / "checkpoints" / "100" / "state").read_text() == "100"
    assert (fresh / "gh" / "metrics.jsonl").read_text() == '{"update": 100}\n'
    assert (fresh / "kept" / "config.json").read_text() == "mine"


def test_asset_sampling_benchmark_checks_threads_against_serial(tmp_path):
    """asset_sampling.py times the same handle set serial and on threads and reports
    whether the grasps are identical (they must be: per-handle seeds)."""
    import json

    out = tmp_path / "a.json"
    report = _load("asset_sampling").main(
        ["--handles", "3", "--grasps", "8", "--workers", "2", "--json", str(out)]
    )
    assert report["handles"] == 3 and report["serial_s"] > 0
    assert [r["workers"] for r in report["rows"]] == [2]
    assert report["rows"][0]["identical_to_serial"] is True
    assert json.loads(out.read_text())["rows"] == report["rows"]


def _stub_gpu_scripts(tmp_path, scripts, python3: str):
    """tmp_path/benchmarks with copies of `scripts` and stand-in GPU setup scripts, and
    tmp_path/bin/python3 = the bash script `python3` (put bin first on PATH)."""
    bench = tmp_path / "benchmarks"
    bench.mkdir()
    for f in scripts:
        shutil.copy(AWK.parent / f, bench)
    (bench / "gpu_setup.sh").write_text("mkdir -p $OUT\n")
    (bench / "warp_setup.sh").write_text("warp_cache_out() { echo cache out; }\n")
    fake = tmp_path / "bin" / "python3"
    fake.parent.mkdir()
    fake.write_text(python3)
    fake.chmod(0o755)
    return fake


@pytest.mark.skipif(shutil.which("bash") is None or shutil.which("tar") is None, reason="no bash/tar")
def test_resume_probe_second_call_only_resumes_probes_that_checkpointed(tmp_path):
    """warp_resume_probe.sh run again on the same machine (its first call cut by the time
    limit): a probe whose fresh leg left checkpoints only resumes; one without starts fresh.
    A `+norefcount` mode runs without warp's counted streams. The GPU setup scripts and
    `python3` are stand-ins that log each launch."""
    # logs "NAME fresh|resume MODE REFCOUNT"; a fresh leg checkpoints only when told to
    fake = _stub_gpu_scripts(tmp_path, ("warp_resume_probe.sh", "log_filter.awk"),
        "#!/bin/bash\nout=''; leg=fresh\n"
        'while [ $# -gt 0 ]; do [ "$1" = --out ] && out=$2; [ "$1" = --resume ] && leg=resume\n'
        '  [ "$1" = --env.warp_graph_mode ] && mode=$2; shift; done\n'
        'echo "$(basename $out) $leg $mode $GENJAX_WARP_STREAM_REFCOUNT" >> "$LAUNCHES"\n'
        'case " $CKPT " in *" $(basename $out) "*) mkdir -p $out/checkpoints/5;; esac\n'
    )  # fmt: skip
    env = {"PATH": f"{fake.parent}:/usr/bin:/bin", "OUT": str(tmp_path / "out"),
           "PROBE_ROOT": str(tmp_path / "probe"), "LAUNCHES": str(tmp_path / "launches"),
           "CKPT": "a"}  # fmt: skip

    def call():
        subprocess.run(["bash", "benchmarks/warp_resume_probe.sh", "1",
                        "a:on:auto;b:off:warp+norefcount"],
                       cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, check=True)  # fmt: skip (its bundler's sleep outlives it)
        launches = sorted((tmp_path / "launches").read_text().split("\n")[:-1])
        (tmp_path / "launches").unlink()
        return launches

    a, b = " auto 1", " warp 0"
    assert call() == ["a fresh" + a, "a resume" + a, "b fresh" + b, "b resume" + b]
    assert call() == ["a resume" + a, "b fresh" + b, "b resume" + b]  # a checkpointed, b not
    assert (tmp_path / "out" / "probe.tar").is_file()


def test_neural_mp_fps_only_benchmark_times_each_kernel_and_checks_indices(tmp_path):
    """`neural_mp_policy.py --fps-only`: one row per implementation (interpreted Pallas on
    CPU), each with its timings and whether it gives the first row's indices."""
    import json
    import sys

    out = tmp_path / "fps.json"
    subprocess.run(
        [sys.executable, str(AWK.parent / "neural_mp_policy.py"), "--small", "--fps-only",
         "jax,pallas,pallas_load", "--repeats", "1", "--json", str(out)],
        check=True, capture_output=True,
    )  # fmt: skip
    fps = json.loads(out.read_text())["fps"]
    assert list(fps["rows"]) == ["jax", "pallas", "pallas_load"]
    assert (fps["batch"], fps["num_centres"], fps["calls"]) == (8, 16, 10)
    for row in fps["rows"].values():
        assert row["same_indices_as_first"] is True and len(row["s_all"]) == 1
        assert row["s_median"] > 0


def test_raps_mjx_set_overrides_name_the_bad_field():
    """`raps_mjx.py --set SECTION.FIELD=VALUE`: a malformed item and an unknown field are
    one-line errors naming them, raised before any env is built or trained."""
    from envs_mjx.core.config import ConfigError

    mod = _load("raps_mjx")
    with pytest.raises(ConfigError, match="--set: expected SECTION.FIELD=VALUE"):
        mod.main(["--small", "--tasks", "raps_lift", "--set", "init_log_std=-1"])
    with pytest.raises(ConfigError, match="init_log_stdd: unknown field"):
        mod.main(["--small", "--tasks", "raps_lift", "--set", "ppo.network.init_log_stdd=-1"])
    with pytest.raises(ConfigError, match="horizon"):
        mod.main(["--small", "--tasks", "raps_lift", "--set", "raps.horizon=0"])


def test_raps_precision_bounds_the_updates_log_std_needs(tmp_path, monkeypatch):
    """raps_precision.py's update bound: log_std falls by at most lr per Adam step, 50 steps
    per update (5 epochs x 10 minibatches) at lr 3e-4: sigma 0.1 needs ceil(ln 10 / 0.015)
    = 154 updates (the noisy-oracle rollouts themselves are stubbed here)."""
    import json

    mod = _load("raps_precision")
    rows = [{"sigma": s, "success": 1.0 - s, "worlds": 4, "wall_s": 0.0} for s in (0.0, 0.1, 0.5, 1.0)]
    monkeypatch.setattr(mod, "run", lambda worlds, sigmas, seed: rows)
    out = tmp_path / "p.json"
    mod.main(["--worlds", "4", "--sigmas", "0,0.1,0.5,1", "--json", str(out)])
    doc = json.loads(out.read_text())
    assert doc["ppo_adam_steps_per_update"] == 50 and doc["ppo_learning_rate"] == 3e-4
    assert doc["updates_to_reach_sigma"] == {"0.1": 154, "0.5": 47}
    assert doc["rows"] == rows


def test_raps_mjx_makes_the_primitive_logits_the_network_head():
    """raps_mjx.py's PPO network head is the one-hot primitive block: head_size follows the
    primitive count (also after a `raps.primitives` override), an explicit size is kept, and
    `--set ppo.head_entropy_coef` is accepted because a head exists."""
    from experiments.raps import EXPERIMENTS

    mod = _load("raps_mjx")
    preset = EXPERIMENTS["raps_lift"].presets()["small"]
    cfg, raps = mod.configs(preset, sets={"ppo": {"head_entropy_coef": "0.02"}})
    assert raps.num_primitives == len(preset["raps"]["primitives"]) > 2
    assert cfg.network.head_size == raps.num_primitives and cfg.head_entropy_coef == 0.02
    # The preset's exploration split, measured on a GPU (lift 99.9 %, door 100 %): the head
    # keeps log-std 0 and the entropy bonus, the arguments start at log-std -1 without one.
    cfg, _ = mod.configs(EXPERIMENTS["raps_door"].presets()["full"])
    assert (cfg.num_envs, cfg.entropy_coef, cfg.head_entropy_coef) == (2048, 0.0, 0.01)
    assert (cfg.network.init_log_std, cfg.network.head_init_log_std) == (-1.0, 0.0)
    sub = {"primitives": "grasp,lift", "steps": "20,20"}
    cfg, raps = mod.configs(preset, num_envs=8, sets={"raps": sub})
    assert (raps.num_primitives, cfg.network.head_size, cfg.num_envs) == (2, 2, 8)
    cfg, _ = mod.configs(preset, sets={"ppo": {"network.head_size": "1"}})
    assert cfg.network.head_size == 1


def test_mp_carry_split_moves_every_shard_into_carry_sized_folders(tmp_path):
    """mp_carry_split.py: shards in manifest order into folders under --max-mb (one shard
    may stand alone above it), the manifest in the last folder, nothing left behind."""
    import json
    import sys

    src = tmp_path / "mp_carry"
    src.mkdir()
    sizes = [400_000, 400_000, 300_000, 900_000, 100_000]
    shards = []
    for i, b in enumerate(sizes):
        (src / f"shard_{i:05d}.h5").write_bytes(b"x" * b)
        shards.append({"file": f"shard_{i:05d}.h5"})
    (src / "manifest.json").write_text(json.dumps({"shards": shards}))
    script = AWK.parent / "mp_carry_split.py"
    subprocess.run([sys.executable, str(script), str(src), "--max-mb", "1"], check=True,
                   capture_output=True)  # fmt: skip
    got = {p.name: sorted(f.name for f in p.iterdir()) for p in sorted(tmp_path.iterdir())}
    assert got == {
        "mp_carry1": ["shard_00000.h5", "shard_00001.h5"],
        "mp_carry2": ["shard_00002.h5"],
        "mp_carry3": ["manifest.json", "shard_00003.h5", "shard_00004.h5"],
    }


def test_mp_eval_report_merges_parts_once_by_problem_type(tmp_path):
    """mp_eval_report.py: the `--shard` parts of one planner merge (a problem in two parts
    counts once), broken down by the name's type suffix; another planner's part is refused."""
    import json

    mod = _load("mp_eval_report")
    assert [mod.type_from_name(n) for n in ("u0_0000_free_inhand", "u1_0002_tight", "x")] == [
        "free_inhand",
        "tight",
        "other",
    ]

    def row(name, success):
        return {"name": name, "success": success, "collision": not success, "planning_time_s": 1.0}

    parts = [
        [row("u0_0000_free", True), row("u0_0001_tight_inhand", False)],
        [row("u0_0002_free", False), row("u0_0000_free", False)],  # a repeat: the first counts
    ]
    paths = []
    for i, rows in enumerate(parts):
        p = tmp_path / f"r{i}.json"
        p.write_text(json.dumps({"planner": "ompl:X", "budget_s": 1.0, "problems": rows}))
        paths.append(str(p))
    m = mod.merge(paths)
    assert m["aggregate"]["num_problems"] == 3 and m["num_parts"] == 2
    assert m["by_type"]["free"] == {
        "n": 2, "success_rate": 0.5, "collision_rate": 0.5, "reached_goal_rate": 0.0
    }  # fmt: skip
    assert m["by_type"]["tight_inhand"]["success_rate"] == 0.0 and "tto" not in m
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"planner": "ompl:Y", "budget_s": 1.0, "problems": []}))
    with pytest.raises(SystemExit, match="planner"):
        mod.merge(paths + [str(other)])


@pytest.mark.skipif(shutil.which("split") is None, reason="no coreutils split")
def test_student_fetch_round_trip_in_pieces(tmp_path):
    """student_fetch.sh: `out` parts (four pieces each, student.json with part 0) joined in
    any order give the weights back, checked against student.json's sha256; a missing piece
    is refused and leaves no student behind."""
    import hashlib
    import json
    import os

    script = AWK.parent / "student_fetch.sh"
    exp = tmp_path / "skills" / "st" / "export"
    exp.mkdir(parents=True)
    data = os.urandom(10_000)
    (exp / "student.safetensors").write_bytes(data)
    sha = hashlib.sha256(data).hexdigest()
    (exp / "student.json").write_text(json.dumps({"sha256": {"student.safetensors": sha}}))
    env = dict(os.environ, SKILLS_ROOT=str(tmp_path / "skills"), PIECE_BYTES="1000")
    parts = []
    for part in range(3):  # 10 pieces: parts of 4, 4 and 2
        out = tmp_path / f"out{part}"
        out.mkdir()
        r = subprocess.run(["bash", str(script), "out", "st", str(part)], env=dict(env, OUT=str(out)),
                           capture_output=True, text=True, check=True)  # fmt: skip
        assert "10 pieces, 3 parts" in r.stdout
        parts.append(out)
    assert sorted(os.listdir(parts[0])) == ["st.student.json"] + [f"st.w.{i:02d}" for i in range(4)]
    dest = tmp_path / "joined"
    subprocess.run(["bash", str(script), "join", str(dest), *map(str, parts[::-1])], check=True,
                   capture_output=True)  # fmt: skip
    assert (dest / "student.safetensors").read_bytes() == data
    os.remove(parts[1] / "st.w.05")
    r = subprocess.run(["bash", str(script), "join", str(tmp_path / "bad"), *map(str, parts)],
                       capture_output=True, text=True)  # fmt: skip
    assert r.returncode != 0 and "sha256" in r.stderr
    assert not (tmp_path / "bad" / "student.safetensors").exists()


@pytest.mark.skipif(shutil.which("awk") is None, reason="no awk")
def test_skills_gpu_teachers_of_the_same_call_start_the_distill_when_they_end(tmp_path):
    """skills_gpu.sh `NAME=distill:SKILL --teachers @A,B`: the DAgger run waits until runs A
    and B of the same call have ended, then starts on a folder of links to their exports (the
    run folder itself where a run left none), with its own time budget; the GPU setup scripts
    and `python3` are stand-ins that log each launch."""
    # logs "NAME start|end NS" and, for a distill, "NAME teacher T TARGET" and its command;
    # a PPO run takes 1 s and writes an export when it is named in $EXPORTS
    fake = _stub_gpu_scripts(tmp_path, ("skills_gpu.sh", "ckpt_carry.sh", "log_filter.awk"),
        "#!/bin/bash\nout=''; teachers=''; cmd=\"$3 $4\"\n"
        'for a in "$@"; do [ "$p" = --out ] && out=$a; [ "$p" = --teachers ] && teachers=$a\n'
        '  [ "$p" = --dagger.max_seconds ] && cmd="$cmd $a"; p=$a; done\nn=$(basename $out)\necho "$n start $(date +%s%N)" >> "$LAUNCHES"\n'
        'if [ -n "$teachers" ]; then echo "$n cmd $cmd" >> "$LAUNCHES"\n'
        '  for t in $teachers/*; do echo "$n teacher $(basename $t) $(readlink $t)" >> "$LAUNCHES"\n'
        "  done\nelse sleep 1\n"
        '  case " $EXPORTS " in *" $n "*) mkdir -p $out/export; echo {} > $out/export/policy.json;; esac\n'
        'fi\necho "$n end $(date +%s%N)" >> "$LAUNCHES"\n'
    )  # fmt: skip
    root = tmp_path / "skills"
    env = {"PATH": f"{fake.parent}:/usr/bin:/bin", "OUT": str(tmp_path / "out"),
           "SKILLS_ROOT": str(root), "LAUNCHES": str(tmp_path / "launches"), "EXPORTS": "a",
           "STAGGER": "0", "EVAL_S": "5"}  # fmt: skip
    subprocess.run(["bash", "benchmarks/skills_gpu.sh", "40",
                    "d=distill:pick --teachers @a,b --dagger.buffer_k 10;a=pick;b=place"],
                   cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   check=True)  # fmt: skip (its bundler's sleep outlives it)
    log = [line.split() for line in (tmp_path / "launches").read_text().splitlines()]
    t = {(r[0], r[1]): int(r[2]) for r in log if r[1] in ("start", "end")}
    assert set(t) == {(n, e) for n in "abd" for e in ("start", "end")}
    assert t["d", "start"] > max(t["a", "end"], t["b", "end"])  # listed first, started last
    cmd = next(r[2:] for r in log if r[1] == "cmd")
    assert cmd[:2] == ["distill", "pick"] and 0 < int(cmd[2]) < 40 - 5  # the call's time left
    teachers = sorted(r[2:] for r in log if r[1] == "teacher")
    assert teachers == [["a", str(root / "a" / "export")], ["b", str(root / "b")]]
    assert (root / "d" / ".done").is_file() and (tmp_path / "out" / "skills.tar").is_file()


@pytest.mark.skipif(shutil.which("awk") is None, reason="no awk")
def test_dagger_k_ablation_runs_one_distill_per_k_and_the_extra_specs(tmp_path):
    """dagger_k_ablation.sh: one `distill SKILL` per K with the same B and SGD steps for every
    K (only `--dagger.buffer_k` differs), trajectories per object = B x the teacher folders, and
    `EXTRA` specs launched beside them through skills_gpu.sh (stand-in `python3` logs them)."""
    fake = _stub_gpu_scripts(tmp_path, ("dagger_k_ablation.sh", "skills_gpu.sh", "ckpt_carry.sh",
                                        "log_filter.awk"),
        '#!/bin/bash\nout=""; p=""\nfor a in "$@"; do [ "$p" = --out ] && out=$a; p=$a; done\n'
        'echo "$(basename $out) $*" >> "$LAUNCHES"\n'
    )  # fmt: skip
    for obj in ("box", "cylinder", "ellipsoid"):
        (tmp_path / "teach" / obj).mkdir(parents=True)
    env = {"PATH": f"{fake.parent}:/usr/bin:/bin", "OUT": str(tmp_path / "out"),
           "SKILLS_ROOT": str(tmp_path / "skills"), "LAUNCHES": str(tmp_path / "launches"),
           "TEACHERS": "teach", "SKILL": "pick", "B_OBJ": "8", "SGD_STEPS": "4", "EVAL_S": "5",
           "STAGGER": "0",
           "EXTRA": "pl=distill:place --teachers other"}  # fmt: skip
    subprocess.run(["bash", "benchmarks/dagger_k_ablation.sh", "30", "1", "100"], cwd=tmp_path,
                   env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)  # fmt: skip
    runs = {r.split()[0]: r.split()[1:] for r in (tmp_path / "launches").read_text().splitlines()}
    assert set(runs) == {"k1", "k100", "pl"}

    def flag(argv, name):
        return argv[argv.index(name) + 1]

    for k in ("1", "100"):
        argv = runs["k" + k]
        assert argv[:2] == ["-m", "genjax.cli"] and argv[2:4] == ["distill", "pick"]
        assert flag(argv, "--dagger.buffer_k") == k and flag(argv, "--teachers") == "teach"
        assert flag(argv, "--dagger.envs_per_group") == "8"
        assert flag(argv, "--dagger.trajectories_per_object") == "24"  # 8 x 3 teacher folders
        assert flag(argv, "--dagger.max_sgd_steps") == flag(argv, "--dagger.epochs_per_iteration") == "4"
    assert runs["pl"][2:4] == ["distill", "place"] and flag(runs["pl"], "--teachers") == "other"
    assert "--dagger.buffer_k" not in runs["pl"]


@pytest.mark.skipif(shutil.which("bash") is None, reason="no bash")
def test_psl_noise_runs_one_psl_training_per_sigma(tmp_path):
    """psl_noise_gpu.sh: one `train psl_pick_place` per sigma through skills_gpu.sh, each with
    its `--env.pose_noise` and the uniform `approach_noise` off, the same FLAGS for all."""
    fake = _stub_gpu_scripts(tmp_path, ("psl_noise_gpu.sh", "skills_gpu.sh", "ckpt_carry.sh",
                                        "log_filter.awk"),
        '#!/bin/bash\nout=""; p=""\nfor a in "$@"; do [ "$p" = --out ] && out=$a; p=$a; done\n'
        'echo "$(basename $out) $*" >> "$LAUNCHES"\n'
    )  # fmt: skip
    env = {"PATH": f"{fake.parent}:/usr/bin:/bin", "OUT": str(tmp_path / "out"),
           "SKILLS_ROOT": str(tmp_path / "skills"), "LAUNCHES": str(tmp_path / "launches"),
           "EVAL_S": "5", "STAGGER": "0", "FLAGS": "--impl warp --num-envs 64"}  # fmt: skip
    subprocess.run(["bash", "benchmarks/psl_noise_gpu.sh", "30", "0 0.025 0.1"], cwd=tmp_path,
                   env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)  # fmt: skip
    runs = {r.split()[0]: r.split()[1:] for r in (tmp_path / "launches").read_text().splitlines()}
    assert set(runs) == {"noise_0", "noise_0p025", "noise_0p1"}
    for name, sigma in (("noise_0", "0"), ("noise_0p025", "0.025"), ("noise_0p1", "0.1")):
        argv = runs[name]
        assert argv[2:4] == ["train", "psl_pick_place"]
        assert argv[argv.index("--env.pose_noise") + 1] == sigma
        assert argv[argv.index("--env.approach_noise") + 1] == "0"
        assert argv[argv.index("--num-envs") + 1] == "64" and "warp" in argv


@pytest.mark.skipif(shutil.which("bash") is None, reason="no bash")
def test_warp_gpu_orders_the_runs_and_skips_the_baselines_told_to(tmp_path):
    """warp_gpu.sh: warp at the first size, the impl="jax" baseline, warp at the other sizes,
    then Playground on warp; `JAX_S=0` / `PG_S=0` skip those baselines (stand-in `python3`)."""
    fake = _stub_gpu_scripts(tmp_path, ("warp_gpu.sh",),
        '#!/bin/bash\nimpl=jax; n=""; p=""\nfor a in "$@"; do [ "$p" = --env.impl ] && impl=$a\n'
        '  [ "$p" = --num-envs ] && n=$a; p=$a; done\n'
        'case "$*" in *playground_anchor*) echo "pg $1 $2 $NS" >> "$LAUNCHES";; *genjax.cli*)\n'
        '  echo "$impl $n" >> "$LAUNCHES";; esac\n'
    )  # fmt: skip
    (tmp_path / "benchmarks" / "warp_setup.sh").write_text("WARP_READY=1\nwarp_cache_out() { :; }\n")
    env = {"PATH": f"{fake.parent}:/usr/bin:/bin", "OUT": str(tmp_path / "out"),
           "LAUNCHES": str(tmp_path / "launches")}  # fmt: skip

    def call(**extra):
        subprocess.run(["bash", "benchmarks/warp_gpu.sh", "1024,4096"], cwd=tmp_path,
                       env={**env, **extra}, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                       check=True)  # fmt: skip
        runs = (tmp_path / "launches").read_text().splitlines()
        (tmp_path / "launches").unlink()
        return runs

    pg = "pg benchmarks/playground_anchor.py warp 1024,4096"
    assert call() == ["warp 1024", "jax 1024", "warp 4096", pg]
    assert call(JAX_S="0", PG_NS="4096") == ["warp 1024", "warp 4096", pg.replace("1024,", "")]
    assert call(JAX_S="0", PG_S="0") == ["warp 1024", "warp 4096"]


def test_tcp_response_steady_share_and_matching_scale():
    """tcp_response.py: a row's steady step is the mean of its second half; the matching
    motion_scale is the measured scale x MJX's steady step / robosuite's, per command and
    axis, and rows of other commands are refused."""
    import numpy as np

    tr = _load("tcp_response")
    row = tr._row(0.5, "up", np.array([0.0, 0.001, 0.002, 0.002]), 0.025)
    assert row["steady_m_per_step"] == 0.002 and row["steady_share_of_command"] == 0.08
    fast = tr._row(0.5, "up", np.array([0.01, 0.01]), 0.025)  # robosuite: 5x MJX's step
    assert tr.matching_scales([row], [fast], 0.5) == {"0.5/up": 0.1}
    with pytest.raises(ValueError, match="rows"):
        tr.matching_scales([row], [tr._row(1.0, "up", np.array([0.01]), 0.05)], 1.0)


@pytest.mark.slow
def test_place_expert_blind_policy_needs_the_target_below_the_start():
    """place_expert.py --policy blind (the held object lowered over its own start): it
    succeeds with the target below the start (target_xy_noise 0) and, with the picking-pose
    target, only where that target lies within the success radius of the start."""
    from types import SimpleNamespace

    import numpy as np

    pe = _load("place_expert")
    small = dict(impl="jax", grasp_check=False, num_clutter=1, num_obstacles=1,
                 grasp_candidates=64, num_start_states=8)  # fmt: skip
    a = SimpleNamespace(policy="blind", worlds=8, steps=0, states=8, object_family="box",
                        impl="jax")  # fmt: skip
    below = pe.run(a, {**small, "target_xy_noise": 0.0})
    assert below["success"] >= 0.75 and below["target_within_success_xy_of_start"] == 1.0
    pose = pe.run(a, {**small, "target_xy_noise": -1.0})
    ep = pose["per_episode"]
    far = np.asarray(ep["target_from_start_m"]) > 0.04 + 0.01
    assert far.any() and not np.asarray(ep["success"])[far].any()
