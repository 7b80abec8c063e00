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
