"""core.directions: the fixed direction sets of the basic type's spheres."""
from __future__ import annotations

import numpy as np
import pytest

from core.directions import direction_set, fibonacci_sphere, icosphere
from core.errors import InputError

SETS = [6, 14, 26, 42, 162, 24, 100, 7]  # lattice, icosphere, Fibonacci


def _min_angle(d):
    c = d @ d.T
    np.fill_diagonal(c, -1.0)
    return np.degrees(np.arccos(np.clip(c.max(axis=1), -1, 1)))


@pytest.mark.parametrize("n", SETS)
def test_unit_distinct_count_deterministic(n):
    d = direction_set(n)
    assert d.shape == (n, 3) and d.dtype == np.float64
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-14)
    assert _min_angle(d).min() > 5.0, "directions must be distinct"
    again = direction_set(n)
    assert np.array_equal(d, again)
    again[0] = 0.0  # a returned set is a copy: callers cannot corrupt the cache
    assert np.array_equal(direction_set(n), d)


def test_lattice_sets_are_what_the_table_says():
    d6 = direction_set(6)
    assert {tuple(r) for r in np.rint(d6).astype(int)} == {
        (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)}
    d14 = direction_set(14)
    diag = d14[np.abs(d14).min(axis=1) > 0.5]
    assert len(diag) == 8
    np.testing.assert_allclose(np.abs(diag), 1 / np.sqrt(3), atol=1e-15)
    d26 = direction_set(26)
    g = np.rint(d26 / np.abs(d26).max(axis=1, keepdims=True)).astype(int)
    assert len({tuple(r) for r in g}) == 26 and not np.any(np.all(g == 0, axis=1))
    # every set that contains the axes is symmetric under x -> -x
    for n in (6, 14, 26, 42, 162):
        d = direction_set(n)
        c = d @ (-d).T
        assert np.allclose(c.max(axis=1), 1.0), n


@pytest.mark.parametrize("sub,n", [(0, 12), (1, 42), (2, 162), (3, 642)])
def test_icosphere_counts_and_near_uniform_spacing(sub, n):
    d = icosphere(sub)
    assert d.shape == (n, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-14)
    nearest = _min_angle(d)
    # geodesic spheres are near-uniform: nearest-neighbour spacing varies by < 20 %
    assert nearest.max() / nearest.min() < 1.2, (nearest.min(), nearest.max())
    # and the spacing matches the area per point: ~ sqrt(4 pi / N) radians (hexagonal cells)
    expect = np.degrees(np.sqrt(8 * np.pi / (np.sqrt(3) * n)))
    assert 0.8 < nearest.mean() / expect < 1.2, (nearest.mean(), expect)


@pytest.mark.parametrize("n", [24, 100, 500])
def test_fibonacci_near_uniform(n):
    d = fibonacci_sphere(n)
    assert d.shape == (n, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(d.mean(axis=0), 0.0, atol=2.0 / n)  # balanced
    nearest = _min_angle(d)
    assert nearest.max() / nearest.min() < 2.0
    # every cap of radius 2x the expected spacing holds a point (no holes)
    probe = np.random.default_rng(0).normal(size=(2000, 3))
    probe /= np.linalg.norm(probe, axis=1, keepdims=True)
    spacing = np.sqrt(4 * np.pi / n)
    assert np.arccos(np.clip((probe @ d.T).max(axis=1), -1, 1)).max() < 2 * spacing


@pytest.mark.parametrize("bad", [0, 5, -1, 2.5, 5000])
def test_bad_counts_raise(bad):
    with pytest.raises(InputError, match="directions"):
        direction_set(bad)
