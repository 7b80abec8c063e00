"""Host-side asset work over many items (objects, handles) on a thread pool."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor


def thread_map[T, R](
    fn: Callable[[T], R], items: Iterable[T], workers: int | None = None
) -> list[R]:
    """`[fn(x) for x in items]`, in order, on up to `workers` threads (default: the CPU
    count). For per-item work whose cost is NumPy / trimesh / rtree array code, which
    releases the GIL (antipodal grasp sampling: 40 handles 7.7 s serial vs 4.0 s on 4
    threads, 2-core machine). `fn` must depend only on its item (each item carries its own
    seed), so the result equals the serial one; exceptions propagate."""
    items = list(items)
    n = min(len(items), workers or os.cpu_count() or 1)
    if n <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=n, thread_name_prefix="genjax-assets") as ex:
        return list(ex.map(fn, items))
