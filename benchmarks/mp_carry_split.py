"""Split a Neural MP shard directory into carry-sized folders for the device tool.

    python benchmarks/mp_carry_split.py data/mp_carry [--max-mb 55]

moves its shards into data/mp_carry1/, data/mp_carry2/, ... (each under --max-mb, with
the manifest in the last), to be carried one folder per consecutive call, each with
`bash benchmarks/neural_mp_gpu.sh stash 0` (the last call may run a stage instead): the
script gathers them on the warm machine and starts its dataset from them once complete.
"""

import argparse
import json
import shutil
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path, help="dataset directory (manifest.json + shard_*.h5)")
    ap.add_argument("--max-mb", type=float, default=55.0, help="MB per carried folder")
    a = ap.parse_args()
    manifest = json.loads((a.src / "manifest.json").read_text())
    if not manifest["shards"]:
        raise SystemExit(f"{a.src}: shards: none to split")
    budget = a.max_mb * 1e6
    folders, size = [[]], 0.0
    for sh in manifest["shards"]:
        b = (a.src / sh["file"]).stat().st_size
        if folders[-1] and size + b > budget:
            folders.append([])
            size = 0.0
        folders[-1].append(sh["file"])
        size += b
    for i, files in enumerate(folders, 1):
        dst = a.src.parent / f"{a.src.name}{i}"
        dst.mkdir(exist_ok=True)
        for f in files:
            shutil.move(str(a.src / f), dst / f)
        if i == len(folders):
            shutil.move(str(a.src / "manifest.json"), dst / "manifest.json")
        print(f"{dst}: {len(files)} shards, {sum((dst / f).stat().st_size for f in files) / 1e6:.1f} MB")
    a.src.rmdir()


if __name__ == "__main__":
    main()
