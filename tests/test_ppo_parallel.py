"""Data-parallel PPO on 2 forced CPU devices equals 1 device on the same global batch.

Runs in a subprocess because `--xla_force_host_platform_device_count` must be set before
jax is imported. With one minibatch per epoch (the whole rollout) the only difference
between the runs is float summation order, so parameters agree to ~1e-5.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SCRIPT = textwrap.dedent("""
    import os
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    import json, sys
    import jax
    import numpy as np
    assert jax.device_count() == 2, jax.devices()
    from test_ppo_pointmass import PointMass, small_config
    from genjax.rl.ppo import train

    out = {}
    full = dict(num_envs=64, unroll_length=16, minibatch_size=64 * 16, num_epochs=3,
                num_updates=3, updates_per_call=3)
    runs = {n: train(PointMass(), small_config(num_devices=n, **full)) for n in (1, 2)}
    p1, p2 = (jax.tree.leaves(jax.device_get(runs[n].state.params)) for n in (1, 2))
    out["shapes_equal"] = [a.shape for a in p1] == [b.shape for b in p2]
    out["finite"] = all(bool(np.all(np.isfinite(b))) for b in p2)
    out["max_param_diff"] = max(float(np.max(np.abs(a - b))) for a, b in zip(p1, p2))
    s1, s2 = (jax.device_get(runs[n].state.obs_stats) for n in (1, 2))
    out["obs_mean_diff"] = float(np.max(np.abs(s1.mean - s2.mean)))
    out["count"] = [float(s1.count), float(s2.count)]
    out["metrics"] = {k: [runs[1].metrics[k], runs[2].metrics[k]]
                      for k in ("kl", "lr", "loss/value", "episode/reward")}
    # Several minibatches per epoch: shuffles are per device, so only check sanity.
    r = train(PointMass(), small_config(num_devices=2, num_updates=2, updates_per_call=2))
    out["multi_mb_finite"] = all(np.isfinite(v) for v in r.metrics.values())
    out["sharding"] = str(r.state.params["policy"]["params"]["log_std"].sharding)
    print("RESULT" + json.dumps(out))
""")


def test_two_devices_match_one():
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([ROOT, os.path.join(ROOT, "tests")]),
        "JAX_PLATFORMS": "cpu",
    }
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT"))
    out = json.loads(line[len("RESULT") :])
    assert out["shapes_equal"] and out["finite"] and out["multi_mb_finite"], out
    assert out["count"][0] == out["count"][1] == 3 * 64 * 16
    assert out["obs_mean_diff"] < 1e-5, out
    assert out["max_param_diff"] < 1e-5, out
    for name, (a, b) in out["metrics"].items():
        assert abs(a - b) <= 1e-4 * max(1.0, abs(a)), (name, a, b)
