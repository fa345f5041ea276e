"""Hair curves as triangles the bake can take (pure NumPy, no bpy): each segment between two
consecutive points of a curve becomes an open triangular prism around it.

Cycles draws a curve as a tube (or a ribbon turned to the camera) of the points' radius: a
strip of width 2 r from any side. A prism of circumradius ``r * PRISM_SCALE`` has that
width on average over the directions around its axis (a convex section's mean width is its
perimeter / pi; the triangle's width, like a hexagon's, stays within -9 / +5 % of the mean),
independent of the camera, with 6 triangles a segment. Its faces are one-sided (a closed
surface: the outward side only), so a segment seen from the side counts its silhouette once.
Each segment is a straight prism of its own (no shared rings): bends leave small wedges
open or doubled, a share of the order of the bend angle times r over the segment length;
the ends are open (thin hair: a cap is r^2 against a side's r * length).
"""
from __future__ import annotations

import numpy as np

#: Sides of the prism around each segment.
SIDES = 3
#: Circumradius of the prism over the curve's radius: mean width 2 r.
PRISM_SCALE = np.pi / (SIDES * np.sin(np.pi / SIDES))


def segments(offsets: np.ndarray, cyclic: np.ndarray | None = None) -> tuple:
    """``(start, end, curve)`` point indices (S,) of every segment of the curves whose points
    run ``offsets[c]:offsets[c + 1]`` ((C + 1,) int); a cyclic curve also joins its last
    point to its first."""
    offsets = np.asarray(offsets, dtype=np.int64)
    counts = np.diff(offsets)
    n = int(offsets[-1])
    start = np.arange(max(n - 1, 0))
    last = offsets[1:] - 1
    keep = np.ones(len(start), bool)
    keep[last[(last >= 0) & (last < len(start))]] = False  # no segment from a curve's last point
    start = start[keep]
    end = start + 1
    curve = np.repeat(np.arange(len(counts)), counts)[start] if n else start
    if cyclic is not None and np.any(cyclic):
        closed = np.flatnonzero(np.asarray(cyclic, bool) & (counts > 2))
        start = np.concatenate([start, last[closed]])
        end = np.concatenate([end, offsets[closed]])
        curve = np.concatenate([curve, closed])
    return start, end, curve


def tubes(points: np.ndarray, radii: np.ndarray, start: np.ndarray, end: np.ndarray) -> tuple:
    """``(vertices (6 S, 3) float64, faces (6 S, 3) int64)``: the prism of each segment
    ``points[start[s]] -> points[end[s]]`` (radii (N,) at the points), outward winding.
    Face ``6 s .. 6 s + 5`` belong to segment ``s``; zero-length segments give degenerate
    faces (zero area: the bake drops them)."""
    p = np.asarray(points, dtype=np.float64)
    r = np.asarray(radii, dtype=np.float64) * PRISM_SCALE
    a, b = p[start], p[end]
    d = b - a
    length = np.linalg.norm(d, axis=1)
    d = d / np.where(length > 0, length, 1.0)[:, None]
    # a perpendicular frame (n, m) per segment: any axis far from d
    helper = np.where(np.abs(d[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    n = np.cross(helper, d)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)  # d = 0: n = 0, no area
    m = np.cross(d, n)
    angle = 2 * np.pi * np.arange(SIDES) / SIDES
    ring = np.cos(angle)[None, :, None] * n[:, None] + np.sin(angle)[None, :, None] * m[:, None]
    verts = np.concatenate([a[:, None] + r[start][:, None, None] * ring,
                            b[:, None] + r[end][:, None, None] * ring], axis=1)  # (S, 2K, 3)
    k = np.arange(SIDES)
    k1 = (k + 1) % SIDES
    # side k: ring a k, a k+1, b k+1, b k -- counter-clockwise seen from outside
    quad = np.stack([k, k1, SIDES + k1, SIDES + k], axis=1)
    local = np.concatenate([quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]])  # (2K, 3)
    faces = local[None] + (2 * SIDES * np.arange(len(start)))[:, None, None]
    return verts.reshape(-1, 3), faces.reshape(-1, 3)
