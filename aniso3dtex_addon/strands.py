"""Hair curves and point clouds as triangles the bake can take (pure NumPy, no bpy): each
segment between two consecutive points of a curve becomes an open triangular prism around
it, each point of a cloud an icosahedron (:func:`spheres`: Cycles draws a sphere of the
point's radius; the icosahedron shows the sphere's pi r^2 on average, -4 / +5 % by direction).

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


def segments(offsets: np.ndarray) -> tuple:
    """``(start, end, curve)`` point indices (S,) of every segment of the curves whose points
    run ``offsets[c]:offsets[c + 1]`` ((C + 1,) int). Curves stay open: Cycles draws a hair
    curve through its points and ignores its ``cyclic`` attribute (measured)."""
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


def _icosahedron() -> tuple:
    """(12, 3) unit vertices and (20, 3) outward faces of a regular icosahedron."""
    g = (1 + 5 ** 0.5) / 2
    v = np.array([(-1, g, 0), (1, g, 0), (-1, -g, 0), (1, -g, 0), (0, -1, g), (0, 1, g),
                  (0, -1, -g), (0, 1, -g), (g, 0, -1), (g, 0, 1), (-g, 0, -1), (-g, 0, 1)], float)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = np.array([(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9),
                  (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2),
                  (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10),
                  (8, 6, 7), (9, 8, 1)])
    tri = v[f]
    outward = np.einsum("ij,ij->i", np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]),
                        tri.mean(axis=1)) > 0
    f[~outward] = f[~outward][:, ::-1]
    return v, f


ICO_VERTS, ICO_FACES = _icosahedron()
_ICO_AREA = 0.5 * np.linalg.norm(np.cross(ICO_VERTS[ICO_FACES[:, 1]] - ICO_VERTS[ICO_FACES[:, 0]],
                                          ICO_VERTS[ICO_FACES[:, 2]] - ICO_VERTS[ICO_FACES[:, 0]]),
                                 axis=1).sum()
#: Circumradius of the icosahedron over the point's radius: a convex body's mean projected
#: area is a quarter of its surface (Cauchy), so this one shows pi r^2 on average (within a
#: few per cent by direction), as Cycles' sphere of radius r does from any side.
ICO_SCALE = float(np.sqrt(4 * np.pi / _ICO_AREA))


def spheres(points: np.ndarray, radii: np.ndarray) -> tuple:
    """``(vertices (12 P, 3), faces (20 P, 3))``: an icosahedron of circumradius
    ``radii * ICO_SCALE`` around each point, outward winding (one-sided: a closed surface)."""
    p = np.asarray(points, dtype=np.float64)
    r = np.asarray(radii, dtype=np.float64) * ICO_SCALE
    verts = p[:, None] + r[:, None, None] * ICO_VERTS[None]
    faces = ICO_FACES[None] + (len(ICO_VERTS) * np.arange(len(p)))[:, None, None]
    return verts.reshape(-1, 3), faces.reshape(-1, 3)
