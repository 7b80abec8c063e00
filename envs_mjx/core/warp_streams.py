"""MuJoCo Warp on XLA's CUDA streams: warp's external-stream registration, reference counted.

Every MuJoCo Warp FFI call wraps XLA's CUDA stream in a new `wp.Stream(cuda_stream=...)`,
which registers the raw handle in warp's native map (`wp_cuda_stream_register`), and each
wrapper's `__del__` unregisters it. The map keeps no count: a stale wrapper of the same handle
freed late (e.g. by the cyclic garbage collector) between a callback's registration and its
CUDA-graph capture removes the handle the capture needs, and the run dies with
"FFI callback error: Warp error: unknown stream". With the counts below a handle stays
registered while any wrapper of it lives.

Measured on an H200 (`benchmarks/results/2026-12-22_warp_resume_refcount_h200.json`):
without the counts, a resumed grasp_handle run under Warp's graphs crashed at its first
evaluation (as 5 of 5 resumed runs did on 2026-12-19/20) and a fresh one crashed at its
update-50 evaluation; with them, the same probe resumed and evaluated under the graphs (1 of
1; the long fresh run was not repeated with them). Set `GENJAX_WARP_STREAM_REFCOUNT=0` to
leave warp as it is (to reproduce the crash).

Two notions of "installed": `install` marks the `core` it wrapped (wrapping twice would
stack a second layer of counts), `ensure` / `active` track this process's warp runtime.
"""

from __future__ import annotations

import os
import threading
from collections import Counter

_counts: Counter | None = None  # the live counts once installed in this process
_lock = threading.Lock()


def _key(ctx, stream) -> tuple[int, int]:
    def as_int(x) -> int:
        x = getattr(x, "value", x)
        return int(x or 0)

    return as_int(ctx), as_int(stream)


def install(core) -> Counter:
    """Wraps `core.wp_cuda_stream_register` / `wp_cuda_stream_unregister` (warp's ctypes
    library, or any object with those two callables) so that only the first registration
    and the last unregistration of a (context, stream) pair reach it. Returns the live
    counts. A second call on the same `core` returns the first call's counts."""
    if getattr(core, "_genjax_stream_counts", None) is not None:
        return core._genjax_stream_counts
    register, unregister = core.wp_cuda_stream_register, core.wp_cuda_stream_unregister
    counts: Counter = Counter()
    lock = threading.Lock()

    def counted_register(ctx, stream):
        with lock:
            k = _key(ctx, stream)
            counts[k] += 1
            if counts[k] == 1:
                return register(ctx, stream)
        return None

    def counted_unregister(ctx, stream):
        with lock:
            k = _key(ctx, stream)
            if counts[k] > 1:  # another wrapper of this stream is alive: keep it registered
                counts[k] -= 1
                return None
            counts.pop(k, None)  # the last wrapper (or one registered before `install`)
            return unregister(ctx, stream)

    core.wp_cuda_stream_register = counted_register
    core.wp_cuda_stream_unregister = counted_unregister
    core._genjax_stream_counts = counts
    return counts


def ensure() -> bool:
    """Installs the counts in this process's warp runtime (once); True when they are active.
    False when `GENJAX_WARP_STREAM_REFCOUNT=0` or this warp has no such runtime functions
    (another warp version: callers then keep their crash workarounds)."""
    global _counts
    if os.environ.get("GENJAX_WARP_STREAM_REFCOUNT", "1") == "0":
        return False
    with _lock:
        if _counts is None:
            try:
                import warp as wp

                wp.init()
                core = wp._src.context.runtime.core
                _counts = install(core)
            except (ImportError, AttributeError):
                return False
            print("[envs_mjx] MuJoCo Warp: external CUDA streams reference counted", flush=True)
    return True


def active() -> bool:
    """Whether `ensure` has installed the counts in this process."""
    return _counts is not None
