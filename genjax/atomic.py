"""Atomic file writes (standard library only, so exports and replay can use it).

Every result, config, manifest and export file is written to a temp file in the destination
directory, flushed and fsynced, then `os.replace`d over the target: a reader (or a resumed
job) sees the old file or the new one, never a torn one. A failed write removes its temp file.
"""

from __future__ import annotations

import hashlib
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


def sha256_hex(data: bytes) -> str:
    """The sha256 of `data`, as exports record each of their files in their config file."""
    return hashlib.sha256(data).hexdigest()


def write_hashed(directory: str | os.PathLike, files: dict[str, bytes]) -> dict[str, str]:
    """Each `name: data` of `files` to `directory/name` atomically, in order; returns their
    sha256 by name, for the export's config file to record (written last, by the caller)."""
    for name, data in files.items():
        write_bytes(os.path.join(directory, name), data)
    return {name: sha256_hex(data) for name, data in files.items()}


def read_verified(directory: str | os.PathLike, name: str, record: dict, config_file: str) -> bytes:
    """The bytes of export file `directory/name`, checked against the sha256 its config file
    (`config_file`, parsed as `record`) recorded for it: every file of an export is replaced
    whole and the config file last, so an export killed while it replaces an older one leaves
    files that do not belong together, and reading one fails with a one-line error instead of
    mixing two exports. Files of exports written before the hashes were recorded are taken
    as they are."""
    with open(os.path.join(directory, name), "rb") as f:
        data = f.read()
    want = record.get("sha256", {}).get(name)
    if want is not None and sha256_hex(data) != want:
        raise ValueError(
            f"{name}: not the file {config_file} of {os.fspath(directory)} was written with "
            "(an interrupted export over an older one?): export again"
        )
    return data


def write_json(path: str | os.PathLike, obj: Any, indent: int = 2) -> None:
    """`obj` as JSON to `path` atomically; values JSON cannot encode are written as str."""
    write_bytes(path, json.dumps(obj, indent=indent, default=str).encode())
