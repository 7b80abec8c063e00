"""Host-side memo keys (`envs_mjx.core.cache`): keyed by the compiled model's numbers."""

from __future__ import annotations

import os

import numpy as np
import pytest

from envs_mjx.core.cache import cache_root, model_fingerprint, save_npy, save_npz
from envs_mjx.robots.panda.model import panda_spec


def test_model_fingerprint_tracks_physics_not_identity():
    spec, _ = panda_spec()
    a, b = spec.compile(), spec.compile()
    assert model_fingerprint(a) == model_fingerprint(b)  # same numbers, new object
    pad = a.geom("left_finger_pad0").id
    b.geom_friction[pad, 0] *= 1.1
    assert model_fingerprint(b) != model_fingerprint(a)
    c = spec.compile()
    c.jnt_range[5, 1] -= 0.1
    assert model_fingerprint(c) != model_fingerprint(a)
    d = spec.compile()
    d.opt.iterations += 1
    assert model_fingerprint(d) != model_fingerprint(a)


def test_cache_root_env(monkeypatch, tmp_path):
    default = os.path.join(os.path.expanduser("~"), ".cache", "genjax")
    monkeypatch.setenv("GENJAX_CACHE", str(tmp_path))
    assert cache_root() == str(tmp_path)
    monkeypatch.setenv("GENJAX_CACHE", "")  # empty means unset, not the working directory
    assert cache_root() == default
    monkeypatch.delenv("GENJAX_CACHE")
    assert cache_root() == default


def test_memo_files_round_trip_and_a_failed_write_keeps_the_old_one(tmp_path, monkeypatch):
    """Grasp-check and start-state memos are written atomically: the parent is created, the
    arrays load back without pickle, and a write that fails leaves the previous memo and no
    temp file."""
    npy = tmp_path / "grasp_checks" / "k.npy"
    save_npy(npy, np.array([True, False, True]))
    np.testing.assert_array_equal(np.load(npy, allow_pickle=False), [True, False, True])
    npz = tmp_path / "starts" / "k.npz"
    save_npz(npz, q=np.arange(6.0).reshape(2, 3), n=np.int32(4))
    with np.load(npz, allow_pickle=False) as z:
        np.testing.assert_array_equal(z["q"], np.arange(6.0).reshape(2, 3))
        assert int(z["n"]) == 4

    def boom(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError, match="disk full"):
        save_npy(npy, np.zeros(7, bool))
    assert np.load(npy, allow_pickle=False).shape == (3,)
    assert os.listdir(npy.parent) == ["k.npy"]
