"""Host-side memo keys (`envs_mjx.core.cache`): keyed by the compiled model's numbers."""

from __future__ import annotations

import os

from envs_mjx.core.cache import cache_root, model_fingerprint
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
