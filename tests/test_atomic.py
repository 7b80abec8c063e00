"""genjax.atomic: a failed write keeps the old file and leaves no temp file behind."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from genjax import atomic


def test_write_json_round_trip_and_creates_parent(tmp_path):
    path = tmp_path / "a" / "b" / "r.json"
    atomic.write_json(path, {"x": 1, "arr": np.float32(0.5)}, indent=1)
    assert json.loads(path.read_text()) == {"x": 1, "arr": "0.5"}
    assert os.listdir(path.parent) == ["r.json"]


def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "policy.bin"
    atomic.write_bytes(path, b"old")

    def boom(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError, match="disk full"):
        atomic.write_bytes(path, b"new contents")
    assert path.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["policy.bin"]
