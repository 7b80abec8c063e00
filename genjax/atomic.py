"""Atomic file writes (standard library only, so exports and replay can use it).

Every result, config, manifest and export file is written to a temp file in the destination
directory, flushed and fsynced, then `os.replace`d over the target: a reader (or a resumed
job) sees the old file or the new one, never a torn one. A failed write removes its temp file.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """`data` to `path` atomically (temp file in the same directory + fsync + os.replace);
    creates the parent directory."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    try:  # make the rename durable; not every filesystem lets a directory be opened
        dfd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)


def write_json(path: str | os.PathLike, obj: Any, indent: int = 2) -> None:
    """`obj` as JSON to `path` atomically; values JSON cannot encode are written as str."""
    write_bytes(path, json.dumps(obj, indent=indent, default=str).encode())
