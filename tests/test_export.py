"""Export round trip: `load_policy` (exported program and weights fallback) equals the
in-process inference function, also in a process where Flax and `genjax.rl` can't load."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from genjax.export import export_policy, load_policy
from genjax.normalize import init_stats, update_stats
from genjax.rl.ppo.networks import NetworkConfig, make_ppo_networks

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OBS, ACT = 11, 3


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    config = NetworkConfig(policy_hidden=(32, 16), value_hidden=(8,))
    nets = make_ppo_networks(OBS, ACT, config)
    params = nets.init(jax.random.PRNGKey(3))
    rng = np.random.default_rng(0)
    stats = update_stats(init_stats(OBS), rng.normal(2.0, 3.0, size=(500, OBS)))
    obs = rng.normal(2.0, 4.0, size=(37, OBS)).astype(np.float32)
    policy = nets.make_inference_fn((stats, params["policy"]), deterministic=True)
    expected = np.asarray(policy(jnp.asarray(obs), jax.random.PRNGKey(0))[0])
    out = str(tmp_path_factory.mktemp("export"))
    export_policy(out, params["policy"], stats, config, OBS, ACT, metadata={"env": "test"})
    return out, obs, expected


def test_export_files_and_config(exported):
    out, _, expected = exported
    assert sorted(os.listdir(out)) == ["policy.jaxexport", "policy.json", "weights.safetensors"]
    cfg = json.load(open(os.path.join(out, "policy.json")))
    assert cfg["obs_size"] == OBS and cfg["action_size"] == ACT
    assert cfg["layers"] == ["policy.hidden_0", "policy.hidden_1", "policy.hidden_2"]
    assert "cpu" in cfg["platforms"] and len(cfg["normaliser"]["mean"]) == OBS
    assert cfg["metadata"] == {"env": "test"} and "jax" in cfg["versions"]
    assert np.all(np.abs(expected) <= 1.0) and np.any(np.abs(expected) < 1.0)


@pytest.mark.parametrize("prefer", ["exported", "weights"])
def test_export_round_trip(exported, prefer):
    out, obs, expected = exported
    policy = load_policy(out, prefer=prefer)
    assert policy.backend == prefer
    got = np.asarray(policy(obs))
    assert got.dtype == np.float32 and got.shape == (37, ACT)
    assert np.max(np.abs(got - expected)) < 1e-5
    # symbolic batch: any batch size works
    assert np.max(np.abs(np.asarray(policy(obs[:1])) - expected[:1])) < 1e-5


def test_fallback_when_exported_program_is_corrupt(exported, tmp_path):
    out, obs, expected = exported
    for name in os.listdir(out):
        data = open(os.path.join(out, name), "rb").read()
        if name == "policy.jaxexport":
            data = b"not a program"
        open(tmp_path / name, "wb").write(data)
    policy = load_policy(tmp_path)
    assert policy.backend == "weights" and policy.fallback_reason
    assert np.max(np.abs(np.asarray(policy(obs)) - expected)) < 1e-5


def test_interrupted_export_over_an_older_one_is_refused(exported, tmp_path, monkeypatch):
    """Each file is replaced whole and `policy.json` (with the others' sha256) last: a second
    export killed before its `policy.json` leaves the first one's config beside the second
    one's weights and program, and loading refuses the mix instead of running it."""
    import shutil

    import genjax.export as E

    out, obs, expected = exported
    run = tmp_path / "export"
    shutil.copytree(out, run)
    config = NetworkConfig(policy_hidden=(32, 16), value_hidden=(8,))
    params = make_ppo_networks(OBS, ACT, config).init(jax.random.PRNGKey(4))  # other weights
    real = E.write_bytes

    def killed_at_config(path, data):
        if os.path.basename(path) == "policy.json":
            raise KeyboardInterrupt  # the job is killed here
        real(path, data)

    monkeypatch.setattr(E, "write_bytes", killed_at_config)
    with pytest.raises(KeyboardInterrupt):
        export_policy(run, params["policy"], init_stats(OBS), config, OBS, ACT)
    assert sorted(os.listdir(run)) == sorted(os.listdir(out))  # no temp files left
    for prefer in ("exported", "weights"):
        with pytest.raises(ValueError, match="weights.safetensors: not the file policy.json"):
            load_policy(run, prefer=prefer)
    monkeypatch.setattr(E, "write_bytes", real)  # the export run again completes and loads
    export_policy(run, params["policy"], init_stats(OBS), config, OBS, ACT)
    assert load_policy(run).backend == "exported"


def test_load_policy_without_flax_or_trainer(exported, tmp_path):
    out, obs, expected = exported
    np.save(tmp_path / "obs.npy", obs)
    script = textwrap.dedent(f"""
        import sys
        for name in ("flax", "genjax.rl", "optax", "orbax"):
            sys.modules[name] = None  # any import of these now raises ImportError
        import numpy as np
        from genjax.export import load_policy
        for prefer in ("exported", "weights"):
            policy = load_policy({out!r}, prefer=prefer)
            assert policy.backend == prefer, policy.fallback_reason
            np.save({str(tmp_path)!r} + f"/act_{{prefer}}.npy", np.asarray(policy(np.load({str(tmp_path / "obs.npy")!r}))))
        assert not any(m.startswith(("flax", "genjax.rl")) and sys.modules[m] is not None
                       for m in list(sys.modules))
    """)
    env = {**os.environ, "PYTHONPATH": ROOT, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    for prefer in ("exported", "weights"):
        got = np.load(tmp_path / f"act_{prefer}.npy")
        assert np.max(np.abs(got - expected)) < 1e-5
