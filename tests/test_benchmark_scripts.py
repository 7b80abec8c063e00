"""Helpers the GPU benchmark scripts run on their logs (checked here, on CPU)."""

from __future__ import annotations

import pathlib
import shutil
import subprocess

import pytest

AWK = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "log_filter.awk"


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
    import importlib.util
    import json

    spec = importlib.util.spec_from_file_location(
        "multi_handle_memory", AWK.parent / "multi_handle_memory.py"
    )
    mh = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mh)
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
