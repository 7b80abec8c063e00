"""Crash-safe HDF5 shards and their manifest: the on-disk Neural MP dataset.

The data engine (`genjax.datagen.neural_mp`) produces work units in a fixed order; a shard
holds a contiguous range of units. Every shard is written to a temp file in the dataset
directory, fsynced and renamed into place (`os.replace`), then `manifest.json` is rewritten
the same way. The manifest is the single source of truth: a shard exists for readers and
for resume only once the manifest lists it, so a job killed at any instant leaves either
the old or the new manifest, never a half shard (stray temp files and unlisted shard files
are removed or overwritten on resume).

Layout of DIR:

    manifest.json          see below
    shard_00000.h5         units [0, k)          (HDF5, h5py)
    shard_00001.h5         units [k, 2k) ...

Each shard has two groups of equal-length datasets:

    /trajectories  one row per stored trajectory (forward and reversed are two rows)
        start f32 [N, 7] rad; goal f32 [N, 7] (after hindsight relabelling);
        trajectory f32 [N, 50, 7] (smoothed waypoints, start..goal);
        duration f32 [N] s; obstacle_points f32 [N, 4096, 3] m (base frame);
        in_hand_points f32 [N, 256, 3] m (hand frame, zeros when none); has_in_hand bool [N];
        reversed bool [N]; relabelled bool [N]; seed i64 [N] (the problem's seed);
        unit i64 [N]; problem_type str [N] ("free" | "tight", + "_inhand");
        planner_time f32 [N] s; planner_status str [N]; path_length f32 [N] rad (joint-space
        length of the smoothed path); scene_json str [N] (one problem in the problem-JSON
        format of `envs_mjx.assets.scenes.problems`, relabelled goal, exact obstacles).
    /problems      one row per attempted problem, accepted or not (expert statistics)
        unit i64, seed i64, problem_type str, accepted bool, exact bool, relabelled bool,
        planner_status str, planner_time f32 s, cpu_s f32 (worker CPU time of this problem,
        scene share included), collision_checks i64.

manifest.json:

    {"format": "genjax-neural-mp-shards", "version": 1,
     "config": {...},                      # generator config; resume refuses a different one
     "units_done": int,                    # units [0, units_done) are in shards
     "num_trajectories": int, "num_problems": int,
     "complete": bool,                     # the job reached its target
     "shards": [{"file": "shard_00000.h5", "units": [lo, hi], "num_trajectories": int,
                 "num_problems": int, "bytes": int}, ...]}
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np

from genjax import atomic

FORMAT, VERSION = "genjax-neural-mp-shards", 1
MANIFEST = "manifest.json"
_STR = h5py.string_dtype()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_json_atomic(path: str | Path, obj) -> None:
    """JSON to `path` via a temp file in the same directory, fsync and os.replace."""
    atomic.write_json(path, obj, indent=1)


def read_manifest(directory: str | Path) -> dict | None:
    """The manifest of a dataset directory, or None when there is none yet."""
    p = Path(directory) / MANIFEST
    if not p.exists():
        return None
    m = json.loads(p.read_text())
    if m.get("format") != FORMAT:
        raise ValueError(f"{p}: format: not a {FORMAT} manifest")
    return m


def _write_group(g: h5py.Group, cols: dict[str, np.ndarray]) -> None:
    n = {len(v) for v in cols.values()}
    if len(n) > 1:
        raise ValueError(f"columns of /{g.name} differ in length: {sorted(n)}")
    for k, v in cols.items():
        v = np.asarray(v)
        if v.dtype.kind in "UO":
            g.create_dataset(k, data=[str(s) for s in v], dtype=_STR)
        else:
            g.create_dataset(k, data=v)


def _read_group(g: h5py.Group) -> dict[str, np.ndarray]:
    out = {}
    for k, ds in g.items():
        if h5py.check_string_dtype(ds.dtype) is not None:
            out[k] = np.array(ds.asstr()[()], dtype=object)
        else:
            out[k] = ds[()]
    return out


class ShardWriter:
    """Appends shards to a dataset directory, crash-safely, and keeps its manifest.

    Opening an existing directory resumes it: the manifest's `config` must equal `config`
    (ValueError naming the first differing key otherwise), temp files of a killed writer are
    removed, and `units_done` says where to continue."""

    def __init__(self, directory: str | Path, config: dict | None = None):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        for p in self.dir.glob(".*.tmp"):  # a killed writer's half-written files
            p.unlink()
        m = read_manifest(self.dir)
        cfg = json.loads(json.dumps(config or {}))
        if m is None:
            m = {
                "format": FORMAT,
                "version": VERSION,
                "config": cfg,
                "units_done": 0,
                "num_trajectories": 0,
                "num_problems": 0,
                "complete": False,
                "shards": [],
            }
            write_json_atomic(self.dir / MANIFEST, m)
        elif config is not None and m["config"] != cfg:
            diff = sorted(
                k for k in set(cfg) | set(m["config"]) if cfg.get(k) != m["config"].get(k)
            )
            raise ValueError(
                f"{diff[0]}: differs from the dataset being resumed in {self.dir} "
                f"({m['config'].get(diff[0])!r} there, {cfg.get(diff[0])!r} now)"
            )
        listed = {s["file"] for s in m["shards"]}
        for p in self.dir.glob("shard_*.h5"):  # renamed into place but never listed
            if p.name not in listed:
                p.unlink()
        self.manifest = m

    @property
    def units_done(self) -> int:
        return int(self.manifest["units_done"])

    @property
    def num_trajectories(self) -> int:
        return int(self.manifest["num_trajectories"])

    def write(
        self,
        units: tuple[int, int],
        trajectories: dict[str, np.ndarray],
        problems: dict[str, np.ndarray],
        complete: bool = False,
    ) -> dict:
        """Writes units [lo, hi) (lo must equal `units_done`) as the next shard; returns its
        manifest entry. `complete` marks the dataset finished in the same manifest write."""
        lo, hi = int(units[0]), int(units[1])
        if lo != self.units_done or hi <= lo:
            raise ValueError(f"units: shard must start at unit {self.units_done}, got [{lo}, {hi})")
        name = f"shard_{len(self.manifest['shards']):05d}.h5"
        fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=self.dir)
        os.close(fd)
        try:
            with h5py.File(tmp, "w") as f:
                f.attrs["units"] = np.array([lo, hi], np.int64)
                _write_group(f.create_group("trajectories"), trajectories)
                _write_group(f.create_group("problems"), problems)
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
            os.replace(tmp, self.dir / name)
            _fsync_dir(self.dir)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        n_t = len(next(iter(trajectories.values()))) if trajectories else 0
        n_p = len(next(iter(problems.values()))) if problems else 0
        entry = {
            "file": name,
            "units": [lo, hi],
            "num_trajectories": n_t,
            "num_problems": n_p,
            "bytes": (self.dir / name).stat().st_size,
        }
        m = dict(self.manifest)
        m["shards"] = [*m["shards"], entry]
        m["units_done"] = hi
        m["num_trajectories"] = m["num_trajectories"] + n_t
        m["num_problems"] = m["num_problems"] + n_p
        m["complete"] = bool(complete)
        write_json_atomic(self.dir / MANIFEST, m)
        self.manifest = m
        return entry

    def mark_complete(self) -> None:
        if not self.manifest["complete"]:
            self.manifest = {**self.manifest, "complete": True}
            write_json_atomic(self.dir / MANIFEST, self.manifest)


def iter_shards(
    directory: str | Path, group: str = "trajectories"
) -> Iterator[dict[str, np.ndarray]]:
    """Per-shard column dicts of `group` ("trajectories" or "problems"), in unit order, for
    the shards the manifest lists (streaming: one shard in memory at a time)."""
    m = read_manifest(directory)
    if m is None:
        raise FileNotFoundError(f"{directory}: no {MANIFEST}")
    for s in m["shards"]:
        with h5py.File(Path(directory) / s["file"], "r") as f:
            yield _read_group(f[group])


def read_dataset(directory: str | Path, group: str = "trajectories") -> dict[str, np.ndarray]:
    """All listed shards of `group` concatenated (see the module docstring for the keys);
    strings come back as object arrays."""
    parts = list(iter_shards(directory, group))
    parts = [p for p in parts if p and len(next(iter(p.values())))]
    if not parts:
        return {}
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


__all__ = [
    "MANIFEST",
    "ShardWriter",
    "iter_shards",
    "read_dataset",
    "read_manifest",
    "write_json_atomic",
]
