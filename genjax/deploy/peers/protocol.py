"""The peer bridge wire format (stdlib + numpy only: imported by both sides).

One message = a 4-byte big-endian length N, N bytes of UTF-8 JSON (the header), then the raw
bytes of the arrays the header lists under `"arrays"` as `[name, dtype, shape]`, each
C-ordered little-endian and concatenated in that order. No pickle: a peer can only send
JSON scalars/lists and plain numeric arrays.

Requests (our process -> peer) carry `"op"`; replies carry `"ok"` (and `"error"` with a
one-line reason when false):
  make      {suite, task, seed, raps: {primitives, tables...}, render: [h, w] | null}
            -> {obs_size, action_size, raps_action_size, max_episode_steps, dt}
  reset     {seed}                      -> arrays obs
  step      arrays action [action_size] -> {reward, success, done, ee_pos} + arrays obs
  primitive {index, args [4] (m / rad / gripper units)}
            -> {reward (summed), success (latched), done, steps, ee_pos} + arrays obs
  render    {}                          -> arrays frame uint8 [h, w, 3]
  close     {}                          -> {} and the peer exits
"""

from __future__ import annotations

import json
import struct
from typing import BinaryIO

import numpy as np

_LEN = struct.Struct(">I")
MAX_HEADER = 1 << 24


def write_message(
    stream: BinaryIO, header: dict, arrays: dict[str, np.ndarray] | None = None
) -> None:
    """Writes one message (header dict + named arrays) and flushes."""
    arrays = arrays or {}
    header = dict(header)
    blobs, specs = [], []
    for name, a in arrays.items():
        a = np.ascontiguousarray(a)
        if a.dtype.byteorder == ">":
            a = a.astype(a.dtype.newbyteorder("<"))
        specs.append([name, a.dtype.str, list(a.shape)])
        blobs.append(a.tobytes())
    header["arrays"] = specs
    raw = json.dumps(header).encode()
    stream.write(_LEN.pack(len(raw)) + raw + b"".join(blobs))
    stream.flush()


def _read_exact(stream: BinaryIO, n: int) -> bytes:
    out = bytearray()
    while len(out) < n:
        chunk = stream.read(n - len(out))
        if not chunk:
            raise EOFError(f"peer stream closed after {len(out)} of {n} bytes")
        out += chunk
    return bytes(out)


def read_message(stream: BinaryIO) -> tuple[dict, dict[str, np.ndarray]]:
    """Reads one message; returns (header, arrays)."""
    (n,) = _LEN.unpack(_read_exact(stream, _LEN.size))
    if n > MAX_HEADER:
        raise ValueError(f"header of {n} bytes exceeds {MAX_HEADER}")
    header = json.loads(_read_exact(stream, n))
    arrays = {}
    for name, dtype, shape in header.pop("arrays", []):
        dt = np.dtype(dtype)
        if dt.kind not in "biuf":
            raise ValueError(f"array {name!r}: dtype {dtype} is not numeric")
        size = int(np.prod(shape)) * dt.itemsize
        arrays[name] = np.frombuffer(_read_exact(stream, size), dt).reshape(shape).copy()
    return header, arrays
