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
