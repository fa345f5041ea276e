"""Long work as generators that yield progress, driven by any front end.

A job is a generator that yields :class:`Progress` and ``return``s its result. The CLI and
headless scripts drive it with :func:`run`; the add-on's modal operator advances it one step
per timer tick and can stop it (``gen.close()``), which runs the job's ``finally`` blocks so
nothing half-written stays behind. Jobs compose with ``yield from``.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Callable, Generator

from .errors import Cancelled


#: Worker threads for the core's batch work (clipping, registration): the machine's cores, at
#: most 4. NumPy releases the GIL in its loops, and results are always combined in a fixed
#: order, so outputs never depend on this number.
THREADS = max(1, min(4, os.cpu_count() or 1))


@dataclass(frozen=True)
class Progress:
    fraction: float  # 0..1 of this job
    message: str = ""


def run(job: Generator, on_progress: Callable | None = None,
        should_cancel: Callable | None = None):
    """Drive ``job`` to completion synchronously and return its result.

    ``should_cancel()`` is polled after each step; when true the job is closed and
    :class:`Cancelled` raised.
    """
    try:
        while True:
            p = next(job)
            if on_progress is not None:
                on_progress(p)
            if should_cancel is not None and should_cancel():
                job.close()
                raise Cancelled("cancelled")
    except StopIteration as stop:
        return stop.value


def scaled(job: Generator, lo: float, hi: float):
    """Re-map a sub-job's progress fractions into [lo, hi] of the caller's; returns its result."""
    try:
        while True:
            p = next(job)
            yield Progress(lo + (hi - lo) * p.fraction, p.message)
    except StopIteration as stop:
        return stop.value


def map_blocks(fn: Callable, n: int, block: int) -> list:
    """``[fn(start, stop)]`` over consecutive blocks of ``range(n)``, in THREADS threads.

    For whole-array work on long per-face or per-piece arrays: a block's temporaries stay in
    cache (on the 2-core machine a 1M-face pass in 16k blocks runs ~1.5x faster than in one
    piece, before threads), and NumPy releases the GIL in its loops. Results come back in
    block order, so they do not depend on THREADS."""
    return _map_ranges(fn, [(a, min(a + block, n)) for a in range(0, n, block)] or [(0, 0)])


def map_runs(fn: Callable, keys, block: int) -> list:
    """:func:`map_blocks` over blocks of about ``block`` rows of the sorted ``keys``, each cut
    between runs of equal keys (voxel-aligned blocks of voxel-sorted pieces: work within a
    voxel never straddles two blocks)."""
    import numpy as np

    n = len(keys)
    cuts = np.searchsorted(keys, keys[np.arange(block, n, block)], side="left") if n > block else []
    bounds = np.unique(np.concatenate([[0], cuts, [n]])).astype(int)
    return _map_ranges(fn, [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])] or [(0, 0)])


def _map_ranges(fn: Callable, bounds: list) -> list:
    if len(bounds) == 1 or THREADS == 1:
        return [fn(a, b) for a, b in bounds]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(min(THREADS, len(bounds))) as pool:
        return list(pool.map(lambda ab: fn(*ab), bounds))
