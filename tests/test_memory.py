"""core.memory: the huge-page advice is off inside small_pages() and restored after."""
from __future__ import annotations

import threading

import pytest

from core import memory


@pytest.fixture
def toggle():
    if memory._SET is None:
        pytest.fail("this NumPy has no _set_madvise_hugepage; core.memory would do nothing")
    return memory._SET


def current(toggle):
    state = toggle(True)  # returns the previous state
    toggle(state)
    return state


def test_off_inside_restored_after(toggle):
    before = current(toggle)
    with memory.small_pages():
        assert current(toggle) is False
        with memory.small_pages():  # nested
            assert current(toggle) is False
        assert current(toggle) is False
    assert current(toggle) == before


def test_restored_after_an_error(toggle):
    before = current(toggle)
    with pytest.raises(RuntimeError):
        with memory.small_pages():
            raise RuntimeError("boom")
    assert current(toggle) == before


def test_overlapping_threads_restore_once(toggle):
    before = current(toggle)
    inside, release = threading.Barrier(3), threading.Event()
    seen = []

    def worker():
        with memory.small_pages():
            inside.wait()
            release.wait()
            seen.append(current(toggle))

    threads = [threading.Thread(target=worker) for _ in range(2)]
    for t in threads:
        t.start()
    inside.wait()
    assert current(toggle) is False
    release.set()
    for t in threads:
        t.join()
    assert seen == [False, False]  # each still inside; the last one out restores
    assert current(toggle) == before


def test_save_phase_estimate_covers_the_save():
    """core.budget's save phase against what store.save allocates (tracemalloc: NumPy's
    arrays, Python's bytes): both files are prepared at once, so the VDB side (density,
    colour, the SGGX fit, the writer's payloads) and the sidecar's encoded arrays are held
    together, above the texture and the mesh the phase's other terms stand for."""
    import os
    import tempfile
    import tracemalloc

    from core import budget, store
    from core.bake import BakeSettings, bake
    from core.cli import build_sample
    from core.grid import Grid

    mesh = build_sample("tree")
    grid = Grid.from_bounds(*mesh.bounds(), 64)
    settings = BakeSettings()
    texture = bake(mesh, grid, settings).texture
    _, phases = budget.bake_phases(mesh, grid, settings)
    held = budget.FIXED_BYTES + len(mesh.faces) * budget.FACE_BYTES + len(texture.voxels) * budget.VOXEL_BYTES
    tracemalloc.start()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            store.save(os.path.join(tmp, "t"), texture)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= phases["save"] - held <= 3 * peak, (peak, phases["save"] - held)
