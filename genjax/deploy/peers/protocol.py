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

Suite extension ops (robosuite, PSL; `make` with `options: {psl: {cameras, size: [h, w]}}`).
Robot state R = {q [7] rad, gripper_q [2] m, hand_pos [3], hand_rot [9] (robot0_right_hand),
eef_pos [3], eef_rot [9] (grip site), success} in the world frame:
  psl_scene      {} -> {bodies [names by body id], robot_bodies [ids], base_pos [3],
                 base_rot [9], table_top (m), cameras, size, PickPlace: bin1_pos, bin2_pos,
                 bin_size, target_bin_placements, object_to_id}
  psl_obs        {cameras? (null: all, []: none), rgb?, true_bodies?} -> R (+ true_pos
                 {name: [3]}, diagnostics only) + arrays per camera C: C_depth float32
                 [h, w] z-depth (m), C_body int32 [h, w] body id (-1: none), C_k [3, 3]
                 OpenCV intrinsics, C_ext [4, 4] camera-to-world, C_rgb uint8 [h, w, 3]
  psl_track      {resolution, steps_per, settle, settle_tol? (rad), settle_max? (steps),
                 gripper (-1 open / +1 closed)?} + arrays path [T, 7] -> R (joint PD + gravity
                 compensation tracking; after `settle`, up to `settle_max` more steps while a
                 joint is further than `settle_tol` from the goal)
  psl_set_joints arrays q [7] -> R (teleport: qpos + forward)
  psl_wrist      {mount_pos [3], mount_quat [4] (in robot0_right_hand), fovy, size [h, w],
                 hide_robot} -> R + qd [7] + arrays wrist_depth float32 [h, w] z-depth (m),
                 wrist_body int32 [h, w], wrist_ext [4, 4] (learned skills' wrist camera)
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
