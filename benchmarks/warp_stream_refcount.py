"""GPU probe: `genjax` with warp's external-stream registration reference counted.

Hypothesis for the "Warp error: unknown stream" crash of resumed grasp_handle runs
(`results/2026-12-20_warp_resume_h200.json`): every MuJoCo Warp FFI call wraps XLA's CUDA
stream in a new `wp.Stream(cuda_stream=...)`, which registers the raw handle in a map that is
not reference counted (`wp_cuda_stream_register`), and each wrapper's `__del__` unregisters
it. A stale wrapper of the same handle freed late (e.g. by the cyclic garbage collector)
between a callback's registration and its `capture_begin` removes the handle the capture
needs. With the counts below a handle stays registered while any wrapper of it lives.

This is a probe for the GPU machine, not part of the library: it patches warp's runtime in
this process only, then runs the `genjax` CLI with the given arguments.
Usage: python3 benchmarks/warp_stream_refcount.py train grasp_handle --impl warp ... --resume
"""

from __future__ import annotations

import pathlib
import sys
import threading
from collections import Counter


def _key(ctx, stream) -> tuple[int, int]:
    def as_int(x) -> int:
        x = getattr(x, "value", x)
        return int(x or 0)

    return as_int(ctx), as_int(stream)


def install(core) -> Counter:
    """Wraps `core.wp_cuda_stream_register` / `wp_cuda_stream_unregister` (warp's ctypes
    library, or any object with those two callables) so that only the first registration
    and the last unregistration of a (context, stream) pair reach it. Returns the live
    counts (for tests and logs)."""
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
    return counts


def main(argv: list[str]) -> int:
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # the repo's genjax
    import warp as wp

    wp.init()
    install(wp._src.context.runtime.core)
    print("[warp_stream_refcount] warp external-stream registration is reference counted",
          flush=True)  # fmt: skip
    from genjax.cli import main as cli_main

    return cli_main(argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
