"""Benchmark suites whose pins clash with ours, each in its own managed venv behind a pipe.

`install(suite)` creates `${GENJAX_PEERS:-~/.cache/genjax/peers}/<suite>` with the same
python3.12 and the suite's exact pins (idempotent: a marker records the pins it installed).
`PeerEnv(suite, task)` starts `server.py` with that venv's python; our process keeps the
policy and sends actions or RAPS primitives in the `protocol.py` format over stdin/stdout
(length-prefixed JSON + raw arrays, no pickle); the peer steps the suite.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import subprocess
import sys
from typing import Any

import numpy as np

from genjax.deploy.peers import protocol

#: Exact pins per suite (measured here; see the module docstrings of suite_*.py).
PINS: dict[str, tuple[str, ...]] = {
    # robosuite 1.5.2 pulls mink 0.0.5 (numpy < 2) and works with mujoco <= 3.9.
    "robosuite": ("robosuite==1.5.2", "mujoco==3.9.0", "numpy==1.26.4"),
    # metaworld 3.1.1 pins mujoco 3.3.0 and imports `packaging` without declaring it.
    "metaworld": ("metaworld==3.1.1", "mujoco==3.3.0", "packaging==26.4", "gymnasium==1.4.0"),
    # FrankaKitchen-v1 of gymnasium-robotics 1.4.2 needs mujoco < 3.12.
    "kitchen": ("gymnasium-robotics==1.4.2", "mujoco==3.11.0", "gymnasium==1.4.0"),
}
SUITE_MODULES = {
    "robosuite": "robosuite",
    "metaworld": "metaworld",
    "kitchen": "gymnasium_robotics",
}
MARKER = "genjax_peer.json"
_HERE = pathlib.Path(__file__).resolve().parent


def peers_root() -> pathlib.Path:
    return pathlib.Path(os.environ.get("GENJAX_PEERS", os.path.expanduser("~/.cache/genjax/peers")))


def venv_python(suite: str) -> pathlib.Path:
    return peers_root() / suite / "bin" / "python"


def installed(suite: str) -> bool:
    """True when the suite's venv exists with exactly our pins."""
    marker = peers_root() / suite / MARKER
    if not marker.is_file() or not venv_python(suite).exists():
        return False
    try:
        return json.loads(marker.read_text()).get("pins") == list(PINS[suite])
    except (OSError, ValueError):
        return False


def _python312() -> str:
    if sys.version_info[:2] == (3, 12):
        return sys.executable
    exe = shutil.which("python3.12")
    if exe is None:
        raise RuntimeError("python3.12 not found (peers use the same python as genjax)")
    return exe


def install(suite: str, force: bool = False, log=print) -> pathlib.Path:
    """Creates/updates the suite's venv (idempotent); returns its directory."""
    if suite not in PINS:
        raise ValueError(f"suite: unknown {suite!r} (known: {sorted(PINS)})")
    root = peers_root() / suite
    if installed(suite) and not force:
        log(f"[peers] {suite}: already installed at {root}")
        return root
    root.parent.mkdir(parents=True, exist_ok=True)
    if not venv_python(suite).exists():
        log(f"[peers] {suite}: creating venv {root}")
        # Without --system-site-packages the venv's base python stays our python3.12.
        subprocess.run([_python312(), "-m", "venv", str(root)], check=True)
    log(f"[peers] {suite}: pip install {' '.join(PINS[suite])} imageio")
    subprocess.run(
        [str(venv_python(suite)), "-m", "pip", "install", "-q", *PINS[suite], "imageio==2.38.2"],
        check=True,
    )
    subprocess.run(
        [str(venv_python(suite)), "-c", f"import {SUITE_MODULES[suite]}"],
        check=True,
        env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
    )
    tmp = root / f"{MARKER}.tmp"
    tmp.write_text(json.dumps({"pins": list(PINS[suite])}))
    os.replace(tmp, root / MARKER)
    log(f"[peers] {suite}: ready")
    return root


class PeerError(RuntimeError):
    """The peer replied `ok: false` or died."""


class PeerEnv:
    """A task of a peer suite stepped in its own process.

    `reset(seed) -> obs float32 [obs_size]`; `step(action) -> (obs, reward, success, done)`;
    with `raps` (a `RapsConfig`), `primitive(index, args) -> (obs, reward, success, done,
    low_level_steps)`; `render() -> uint8 [h, w, 3]` when made with `render=(h, w)`;
    `options` are suite keywords (robosuite: `psl`), `call(op, ...)` runs a suite's extra op.
    """

    def __init__(
        self,
        suite: str,
        task: str,
        seed: int = 0,
        raps: Any = None,
        render: tuple[int, int] | None = None,
        stderr=None,
        options: dict | None = None,
    ):
        if not venv_python(suite).exists():
            raise FileNotFoundError(
                f"suite: no venv for {suite!r} at {peers_root() / suite}; "
                f"run `genjax peers install {suite}`"
            )
        from genjax.deploy.raps import peer_spec

        env = {
            **os.environ,
            "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
            "PYTHONNOUSERSITE": "1",
        }
        env.pop("PYTHONPATH", None)
        self.proc = subprocess.Popen(
            [str(venv_python(suite)), str(_HERE / "server.py")],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=stderr if stderr is not None else subprocess.DEVNULL,
            env=env,
        )
        self.suite, self.task, self.raps = suite, task, raps
        info = self._call(
            {
                "op": "make",
                "suite": suite,
                "task": task,
                "seed": int(seed),
                "raps": peer_spec(raps) if raps is not None else None,
                "render": list(render) if render else None,
                "options": options or {},
            }
        )[0]
        self.obs_size = int(info["obs_size"])
        self.action_size = int(info["action_size"])
        self.max_episode_steps = int(info["max_episode_steps"])
        self.dt = float(info["dt"])

    def _call(self, header: dict, arrays: dict | None = None) -> tuple[dict, dict]:
        if self.proc.poll() is not None:
            raise PeerError(f"{self.suite}: peer exited with code {self.proc.returncode}")
        try:
            protocol.write_message(self.proc.stdin, header, arrays)
            reply, out = protocol.read_message(self.proc.stdout)
        except (EOFError, BrokenPipeError) as e:
            raise PeerError(f"{self.suite}: peer died during {header.get('op')!r} ({e})") from e
        if not reply.get("ok"):
            raise PeerError(f"{self.suite}:{self.task}: {reply.get('error')}")
        return reply, out

    def call(self, op: str, arrays: dict | None = None, **fields) -> tuple[dict, dict]:
        """A suite extension op (e.g. robosuite's `psl_obs`): (reply header, arrays)."""
        return self._call({"op": op, **fields}, arrays)

    def reset(self, seed: int = 0) -> np.ndarray:
        return self._call({"op": "reset", "seed": int(seed)})[1]["obs"]

    def step(self, action) -> tuple[np.ndarray, float, bool, bool]:
        a = np.asarray(action, np.float64).reshape(self.action_size)
        r, out = self._call({"op": "step"}, {"action": a})
        self.ee_pos = np.asarray(r["ee_pos"])
        return out["obs"], r["reward"], r["success"], r["done"]

    def primitive(self, index: int, args) -> tuple[np.ndarray, float, bool, bool, int]:
        r, out = self._call(
            {"op": "primitive", "index": int(index), "args": [float(x) for x in np.ravel(args)]}
        )
        self.ee_pos = np.asarray(r["ee_pos"])
        return out["obs"], r["reward"], r["success"], r["done"], int(r["steps"])

    def render(self) -> np.ndarray:
        return self._call({"op": "render"})[1]["frame"]

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self._call({"op": "close"})
            except PeerError:
                pass
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        for s in (self.proc.stdin, self.proc.stdout):
            if s:
                s.close()

    def __enter__(self) -> PeerEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["PINS", "PeerEnv", "PeerError", "install", "installed", "peers_root", "venv_python"]
