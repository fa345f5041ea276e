"""Page-size policy for the core's large temporaries.

NumPy asks Linux for transparent huge pages (``madvise(MADV_HUGEPAGE)``) on every array of
4 MB or more. Where the kernel's THP ``defrag`` policy is ``madvise`` (the usual default),
each first touch of such an array may compact memory to find a free 2 MB page; the bake
allocates and frees hundreds of short-lived arrays of that size, and on the 2-core machine
that compaction was 0.44 s of system time in a 0.75 s registration (5.7M pieces). With the
advice off the same bake ran 3.3-3.4 s instead of 3.9-4.1 s (1M triangles, 128^3), 0.60-0.64 s
instead of 0.65-0.78 s (200k triangles, 128^3, A/B in one process); see docs/performance.md#the-bake-what-made-it-fast.

NumPy reads its documented switch (``NUMPY_MADVISE_HUGEPAGE``) only at import, before an
add-on runs, so the core turns the advice off around its own work with NumPy's runtime
toggle and restores it afterwards. Where that toggle does not exist the context does nothing.
"""
from __future__ import annotations

import threading
from contextlib import contextmanager

import numpy as np


def _toggle():
    for mod in ("_core", "core"):  # NumPy 2 / NumPy 1
        f = getattr(getattr(getattr(np, mod, None), "multiarray", None), "_set_madvise_hugepage", None)
        if f is not None:
            return f
    return None


_SET = _toggle()
_lock = threading.Lock()
_depth = 0
_saved = None


@contextmanager
def small_pages():
    """NumPy's huge-page advice off inside (nestable, from any thread).

    Held by a job generator, it stays off between the job's steps too (while Blender's UI and
    other add-ons run) and is restored to the value it found when the job ends or is closed;
    a change someone else makes meanwhile is overwritten then."""
    global _depth, _saved
    if _SET is None:
        yield
        return
    with _lock:
        if _depth == 0:
            _saved = _SET(False)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                _SET(_saved)
