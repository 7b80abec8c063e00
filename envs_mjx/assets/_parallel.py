"""Host-side asset work over many items (objects, handles) on a thread pool."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np


def thread_map[T, R](
    fn: Callable[[T], R], items: Iterable[T], workers: int | None = None
) -> list[R]:
    """`[fn(x) for x in items]`, in order, on up to `workers` threads (default: the CPU
    count). For per-item work whose cost is NumPy / trimesh / rtree array code, which
    releases the GIL (antipodal grasp sampling of 100 handles: 1.49x on 4 threads, 2 cores;
    `benchmarks/asset_sampling.py`). `fn` must depend only on its item (each item carries its own
    seed), so the result equals the serial one; exceptions propagate."""
    items = list(items)
    n = min(len(items), workers or os.cpu_count() or 1)
    if n <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=n, thread_name_prefix="genjax-assets") as ex:
        return list(ex.map(fn, items))


def seeded_thread_map[T, R](
    fn: Callable[[T, np.random.Generator], R],
    items: Sequence[T],
    seed: int,
    workers: int | None = None,
) -> list[R]:
    """`[fn(item_i, rng_i)]` on `thread_map`, where `rng_i` is the i-th of `len(items)`
    generators drawn from `seed` (`SeedSequence(seed)`): each item's randomness is its own,
    so the result does not depend on the threads."""
    seeds = np.random.SeedSequence(seed).generate_state(len(items), dtype=np.uint32)
    return thread_map(
        lambda i: fn(items[i], np.random.default_rng(int(seeds[i]))), range(len(items)), workers
    )
