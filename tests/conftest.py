"""Shared fixtures. The menagerie Panda comes from MENAGERIE_ROOT (CI unpacks
../shared/menagerie there); without it the tests use the PyPI (gymnasium-robotics) Franka."""

from __future__ import annotations

import os
import pathlib
import tarfile
import tempfile

import pytest

os.environ.setdefault("GENJAX_QUIET_SOURCE", "1")
# The suite's programs run a few worlds for a few steps: its time is XLA's CPU compiles. LLVM
# at -O0 compiles the MJX pick step ~27 % faster (69.8 vs 95.5 s here) and runs it 1.5x
# slower (23.6 vs 15.7 ms); results agree to float rounding. Set before JAX starts.
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0"
).strip()
os.environ.setdefault("GENJAX_CACHE", os.path.join(tempfile.gettempdir(), "genjax_test_cache"))

import jax  # noqa: E402

# Identical programs compiled twice in the suite (e.g. a resumed training run) hit this cache.
# One per pytest-xdist worker: JAX writes entries in place, unlocked, so a worker could read
# another's half-written one.
_XLA = "xla" + (f"-{os.environ['PYTEST_XDIST_WORKER']}" if "PYTEST_XDIST_WORKER" in os.environ else "")
jax.config.update("jax_compilation_cache_dir", os.path.join(os.environ["GENJAX_CACHE"], _XLA))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)


def _ensure_menagerie() -> bool:
    if os.environ.get("MENAGERIE_ROOT"):
        return pathlib.Path(os.environ["MENAGERIE_ROOT"], "franka_emika_panda").is_dir()
    tar = pathlib.Path(__file__).resolve().parents[2] / "shared" / "menagerie" / "franka_emika_panda.tar.xz"
    if not tar.is_file():
        return False
    root = pathlib.Path(tempfile.gettempdir()) / "genjax_menagerie"
    if not (root / "franka_emika_panda").is_dir():
        root.mkdir(parents=True, exist_ok=True)
        with tarfile.open(tar) as t:
            t.extractall(root, filter="data")
    os.environ["MENAGERIE_ROOT"] = str(root)
    return True


HAVE_MENAGERIE = _ensure_menagerie()
SOURCES = ["gymnasium_robotics"] + (["menagerie"] if HAVE_MENAGERIE else [])


@pytest.fixture(scope="session")
def pick_env():
    """A small pick env (no clutter/obstacle randomisation cost) shared by the pick tests."""
    import envs_mjx

    return envs_mjx.make("pick", grasp_check=False, num_clutter=2, num_obstacles=1,
                         obstacle_prob=1.0, grasp_candidates=128)
