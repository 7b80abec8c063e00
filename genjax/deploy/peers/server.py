"""Peer-side bridge server: run *inside a peer venv* as `python server.py` (no genjax import).

Reads requests from stdin and writes replies to stdout in the `protocol.py` format; the
suite's own prints go to stderr. The suite module (`suite_<name>.py`, next to this file)
provides `Peer(task, seed, render)` with `reset(seed) -> obs`, `step(action) -> (obs, reward,
success, done)`, `ee_pose() -> (pos [3], rot [3, 3])`, `low_level(target_pos, target_rot,
grip) -> (obs, reward, success, done)` (one step of the suite's own controller towards the
target) and `render() -> uint8 [h, w, 3]`. A suite may add ops as `op_<name>(req, arrays) ->
(header, arrays)` methods (robosuite's PSL ops); `make`'s `options` go to `Peer` as keywords.

RAPS primitives run here with the phase tables our process sends in `make` (built by
`envs_mjx.raps.make_tables`): the same phase semantics as the JAX `RapsWrapper` - targets are
recomputed from the end-effector pose at each phase start, positions clipped to the
workspace, reward summed and success latched over the executed low-level steps.
"""

from __future__ import annotations

import importlib
import os
import sys
import traceback

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import protocol  # noqa: E402


def axis_angle_to_mat(v: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(v))
    if theta < 1e-9:
        return np.eye(3)
    k = v / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def orientation_error(r_target: np.ndarray, r: np.ndarray) -> np.ndarray:
    """World-frame rotation vector taking `r` onto `r_target`."""
    e = r_target @ r.T
    angle = np.arccos(np.clip((np.trace(e) - 1) / 2, -1.0, 1.0))
    if angle < 1e-6:
        return np.zeros(3)
    axis = np.array([e[2, 1] - e[1, 2], e[0, 2] - e[2, 0], e[1, 0] - e[0, 1]])
    n = np.linalg.norm(axis)
    if n < 1e-9:  # angle ~ pi: axis from the symmetric part
        w, v = np.linalg.eigh((e + e.T) / 2)
        axis, n = v[:, np.argmax(w)], 1.0
    return axis / n * angle


class Primitives:
    """Numpy executor of the RAPS phase tables (see module docstring)."""

    def __init__(self, spec: dict):
        self.t = {k: np.asarray(v) for k, v in spec["tables"].items()}
        self.low = np.asarray(spec["workspace_low"], float)
        self.high = np.asarray(spec["workspace_high"], float)
        self.grip = 1.0

    def reset(self) -> None:
        self.grip = 1.0

    def target(self, idx: int, phase: int, args: np.ndarray, pos, rot):
        t = self.t
        tp = np.clip(pos + t["move"][idx, phase] @ args, self.low, self.high)
        a_i = int(t["angle_arg"][idx, phase])
        angle = args[a_i] if a_i >= 0 else 0.0
        tr = axis_angle_to_mat(t["axis"][idx, phase] * angle) @ rot
        g_i = int(t["grip_arg"][idx, phase])
        if g_i >= 0:
            self.grip = float(np.clip(-args[g_i], -1.0, 1.0))
        return tp, tr

    def run(self, peer, idx: int, args: np.ndarray):
        starts = [int(s) for s in self.t["starts"][idx]]
        n = int(self.t["steps"][idx])
        rsum, succ, done, steps = 0.0, False, False, 0
        tp = tr = obs = None
        for i in range(n):
            if i in starts:
                pos, rot = peer.ee_pose()
                tp, tr = self.target(idx, starts.index(i), args, pos, rot)
            obs, r, s, d = peer.low_level(tp, tr, self.grip)
            rsum, succ, done, steps = rsum + float(r), succ or bool(s), bool(d), steps + 1
            if done:
                break
        return obs, rsum, succ, done, steps


def main() -> int:
    out = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # library prints must not hit the pipe
    inp = os.fdopen(os.dup(sys.stdin.fileno()), "rb")
    peer, prims = None, None
    while True:
        try:
            req, arrays = protocol.read_message(inp)
        except EOFError:
            return 0
        op = req.get("op")
        try:
            if op == "make":
                suite = importlib.import_module(f"suite_{req['suite']}")
                opts = req.get("options") or {}  # suite-specific keyword options (e.g. psl)
                peer = suite.Peer(req["task"], int(req.get("seed", 0)), req.get("render"), **opts)
                prims = Primitives(req["raps"]) if req.get("raps") else None
                protocol.write_message(out, {"ok": True, **peer.describe()})
            elif op == "reset":
                obs = peer.reset(int(req.get("seed", 0)))
                if prims is not None:
                    prims.reset()
                protocol.write_message(out, {"ok": True}, {"obs": np.asarray(obs, np.float32)})
            elif op == "step":
                obs, r, s, d = peer.step(np.asarray(arrays["action"], np.float64))
                ee = [float(x) for x in peer.ee_pose()[0]]
                protocol.write_message(
                    out,
                    {
                        "ok": True,
                        "reward": float(r),
                        "success": bool(s),
                        "done": bool(d),
                        "ee_pos": ee,
                    },
                    {"obs": np.asarray(obs, np.float32)},
                )
            elif op == "primitive":
                if prims is None:
                    raise RuntimeError("primitive: the peer was made without RAPS tables")
                obs, r, s, d, n = prims.run(peer, int(req["index"]), np.asarray(req["args"], float))
                ee = [float(x) for x in peer.ee_pose()[0]]
                protocol.write_message(
                    out,
                    {"ok": True, "reward": r, "success": s, "done": d, "steps": n, "ee_pos": ee},
                    {"obs": np.asarray(obs, np.float32)},
                )
            elif op == "render":
                protocol.write_message(
                    out, {"ok": True}, {"frame": np.asarray(peer.render(), np.uint8)}
                )
            elif op == "close":
                protocol.write_message(out, {"ok": True})
                return 0
            elif isinstance(op, str) and hasattr(peer, f"op_{op}"):
                # suite extension ops: `op_<name>(req, arrays) -> (header, arrays)`
                hdr, out_arrays = getattr(peer, f"op_{op}")(req, arrays)
                protocol.write_message(out, {"ok": True, **hdr}, out_arrays)
            else:
                raise ValueError(f"op: unknown {op!r}")
        except Exception as e:  # noqa: BLE001 - every failure becomes a one-line reply
            traceback.print_exc(file=sys.stderr)
            msg = f"{type(e).__name__}: {e}".splitlines()[0] if str(e) else type(e).__name__
            protocol.write_message(out, {"ok": False, "error": msg})


if __name__ == "__main__":
    sys.exit(main())
