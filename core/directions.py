"""Fixed direction sets for the basic type's density and shading spheres.

All sets are deterministic unit vectors, (N, 3) float64:

====  ==================================================================================
N     construction
====  ==================================================================================
6     the axes +-x, +-y, +-z
14    the axes and the 8 cube diagonals (+-1, +-1, +-1)/sqrt(3)
26    the 26 neighbours of a voxel in a 3x3x3 block, normalised (axes, edges, corners)
12    icosahedron vertices; 42, 162, 642: icosahedron subdivided 1, 2, 3 times (geodesic)
else  Fibonacci (golden-angle spiral) sphere with N points, z from 1-1/N to -1+1/N
====  ==================================================================================

The geodesic and Fibonacci sets are near-uniform; 6, 14 and 26 are the lattice sets the
paper era used and align with the axes, which helps axis-aligned geometry.
"""
from __future__ import annotations

import functools

import numpy as np

from .errors import InputError

ICOSPHERE_SIZES = {12: 0, 42: 1, 162: 2, 642: 3}
MAX_DIRECTIONS = 4096


@functools.lru_cache(maxsize=None)
def _cached(n: int) -> np.ndarray:
    if n == 6:
        d = np.vstack([np.eye(3), -np.eye(3)])
    elif n == 14:
        diag = np.array([[x, y, z] for x in (1, -1) for y in (1, -1) for z in (1, -1)], float)
        d = np.vstack([np.eye(3), -np.eye(3), diag])
    elif n == 26:
        g = np.array([[x, y, z] for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)], float)
        d = g[np.any(g != 0, axis=1)]
    elif n in ICOSPHERE_SIZES:
        d = icosphere(ICOSPHERE_SIZES[n])
    else:
        d = fibonacci_sphere(n)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    d.setflags(write=False)
    return d


def direction_set(n: int) -> np.ndarray:
    """The documented set of ``n`` directions (see the module table)."""
    if int(n) != n or n < 6 or n > MAX_DIRECTIONS:
        raise InputError(f"the basic type needs 6..{MAX_DIRECTIONS} directions, got {n!r}")
    return _cached(int(n)).copy()


def fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def icosphere(subdivisions: int) -> np.ndarray:
    """Vertices of a geodesic sphere: 10 * 4**s + 2 directions."""
    t = (1.0 + np.sqrt(5.0)) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                  [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                  [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                  [8, 6, 7], [9, 8, 1]])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(subdivisions):
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = v[uniq[:, 0]] + v[uniq[:, 1]]
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = inv.reshape(3, -1).T + len(v)  # midpoints of edges (01, 12, 20) per face
        v = np.vstack([v, mid])
        a, b, c = f[:, 0], f[:, 1], f[:, 2]
        ab, bc, ca = m[:, 0], m[:, 1], m[:, 2]
        f = np.concatenate([np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1),
                            np.stack([ca, bc, c], 1), np.stack([ab, bc, ca], 1)])
    return v
