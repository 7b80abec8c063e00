"""Peer bridges: the wire format round trip, and for each installed suite venv a real peer
process that constructs a task, steps raw actions and runs RAPS primitives (a `lift` raises
the end-effector; the suite's own controller). Suites whose venv is absent are skipped with
the install command in the reason."""

from __future__ import annotations

import io

import numpy as np
import pytest

from genjax.deploy import peers
from genjax.deploy.peers import PeerEnv, PeerError, protocol
from genjax.deploy.raps import parse, peer_config, random_primitive

CASES = [("metaworld", "drawer-close"), ("kitchen", "microwave"), ("robosuite", "Lift")]


def test_protocol_round_trip_and_no_pickle():
    buf = io.BytesIO()
    arrays = {
        "obs": np.arange(6, dtype=np.float32).reshape(2, 3),
        "ids": np.array([3, -1], np.int64),
    }
    protocol.write_message(buf, {"op": "step", "x": [1, 2.5]}, arrays)
    buf.seek(0)
    header, out = protocol.read_message(buf)
    assert header == {"op": "step", "x": [1, 2.5]}
    np.testing.assert_array_equal(out["obs"], arrays["obs"])
    assert out["ids"].dtype == np.int64 and out["ids"].tolist() == [3, -1]
    # object arrays (which would need pickle) are refused on read
    bad = b'{"arrays": [["a", "|O", [1]]]}'
    stream = io.BytesIO(len(bad).to_bytes(4, "big") + bad + b"\0" * 8)
    with pytest.raises(ValueError, match="not numeric"):
        protocol.read_message(stream)


def test_pins_and_status_are_consistent():
    assert set(peers.PINS) == {"robosuite", "metaworld", "kitchen"}
    assert any(p.startswith("numpy==1.") for p in peers.PINS["robosuite"])  # numpy < 2 for mink
    assert "mujoco==3.3.0" in peers.PINS["metaworld"]
    with pytest.raises(ValueError, match="suite"):
        peers.install("nosuchsuite")


def _lift_action(cfg, amount):
    a = np.zeros(cfg.action_size, np.float32)
    a[cfg.primitives.index("lift")] = 1.0
    a[cfg.arg_slices()["lift"]] = amount
    return a


@pytest.mark.parametrize("suite,task", CASES, ids=[c[0] for c in CASES])
def test_peer_constructs_steps_and_runs_primitives(suite, task):
    if not peers.venv_python(suite).exists():
        pytest.skip(
            f"{suite} venv absent at {peers.peers_root() / suite}: run `genjax peers install {suite}`"
        )
    cfg = peer_config(suite)
    with PeerEnv(suite, task, seed=0, raps=cfg) as env:
        assert env.obs_size > 0 and env.action_size in (4, 7, 9)
        obs = env.reset(1)
        assert obs.shape == (env.obs_size,) and np.all(np.isfinite(obs))
        obs1, r, s, d = env.step(np.zeros(env.action_size))
        assert obs1.shape == obs.shape and isinstance(r, float) and not d
        ee1 = env.ee_pos.copy()
        idx, args = parse(cfg, _lift_action(cfg, 0.4))
        assert cfg.primitives[idx] == "lift" and args[0] == pytest.approx(0.4 * cfg.pos_scale)
        obs2, r2, s2, d2, n = env.primitive(idx, args)
        assert n == cfg.primitive_steps()[idx] and np.all(np.isfinite(obs2))
        dz = env.ee_pos[2] - ee1[2]  # the suite's own controller lifted the hand
        assert 0.5 * args[0] < dz < 1.3 * args[0], (dz, args[0])
        assert np.all(np.abs(env.ee_pos[:2] - ee1[:2]) < 0.05)
        rng = np.random.default_rng(0)
        out = env.primitive(*parse(cfg, random_primitive(rng, cfg)))
        assert out[4] > 0
        with pytest.raises(PeerError, match="op"):
            env._call({"op": "fly"})
