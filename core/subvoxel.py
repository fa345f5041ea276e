"""Where a voxel's pieces lie inside it: the correlated model's occupied box (docs/method.md,
section 6.0, item 6).

The exp model smears a voxel's pieces uniformly over the voxel. Where they fill only part of
it -- a cloud's fringe in the grid's outer voxels, a silhouette voxel that a leaf enters by a
corner -- an eye ray crossing the empty part is covered as much as one crossing the pieces,
and a column of such voxels, each covering its measured share, covers the empty part of the
column too. Per active voxel the bake stores the box of the uniform distribution with the
same first and second moments as the pieces' area, per axis ``mean +- sqrt(3 var)`` (exact
for pieces filling a sub-box uniformly; the whole voxel for pieces spread over it; a flat
piece's plane for one flat axis-aligned piece), from the clip's exact piece centroids and
second moments -- on the faces where the pieces end (the neighbour across is empty:
:func:`bounded_faces`); across a face to an active neighbour the box reaches the face (there
a few pieces' moments measure their scatter: boxes of a sparse cloud's voxels, all around
their centres, would line up along a column and let the voxels' corners through). The renderer (:func:`view_boxes`, :func:`box_depth`) keeps each voxel's
measured mean transmittance toward the eye and puts all of it where the box is: the box's
shadow covers (1 - T) A / A_box of it, each ray by its chord through the box.
"""
from __future__ import annotations

import numpy as np

from .jobs import map_runs

#: Stored bounds: 4-bit codes (lo, hi per axis, one byte), a bound every 1/15 voxel, each
#: rounded to nearest; 0xF0 is the whole voxel.
EXTENT_CODES = 15
#: Narrowest box side the renderer takes (voxels): one code step, so a flat axis-aligned
#: piece's box keeps a volume (its chords and its volume shrink together).
MIN_WIDTH = 1.0 / EXTENT_CODES
#: The box holds the voxel's coverage with at least this transmittance left inside its
#: shadow (core.correlation.T_SHEET_MIN's role): else the box grows toward the voxel.
T_BOX_MIN = 2.0 ** -8
#: Pieces per block (about; blocks end between voxels).
PIECE_BLOCK = 1 << 17
#: Bisection steps growing a box that cannot hold its voxel's coverage (2^-16 of the way).
GROW_STEPS = 16


def occupied_boxes(voxel, face, S, moments, vertices, faces, sheet, dims) -> np.ndarray:
    """(V, 3, 2) float64: every active voxel's occupied box (:func:`voxel_extent` of the
    voxel-sorted pieces; the arguments as there, ``dims`` the grid's), its bounds where the
    pieces end (:func:`bounded_faces`) and the voxel's faces elsewhere; a voxel whose six
    neighbours are all active is the whole voxel, and its pieces are not read."""
    new = np.concatenate([[True], voxel[1:] != voxel[:-1]])
    bounded = bounded_faces(voxel[new], dims)
    need = bounded.reshape(len(bounded), 6).any(axis=1)
    out = np.tile(np.array([0.0, 1.0]), (len(bounded), 3, 1))
    sel = np.flatnonzero(need[np.cumsum(new) - 1])
    if len(sel):
        box = voxel_extent(voxel[sel], face[sel], S[sel], moments[sel], vertices, faces, sheet,
                           dims, int(np.count_nonzero(need)))
        out[need] = np.where(bounded[need], box, out[need])
    return out


def voxel_extent(voxel, face, S, moments, vertices, faces, sheet, dims,
                 n_voxels) -> np.ndarray:
    """(V, 3, 2) float64 [lo, hi] per axis of each voxel's occupied box, in [0, 1] (the voxel's
    own coordinates), from voxel-sorted pieces: ``voxel`` (M,) linear index, ``face`` (M,),
    ``S`` (M,) weights (relative area, alpha included), ``moments`` (M, 5) the clip's centroid
    (b1, b2) and central second moments per unit area (b1 b1, b1 b2, b2 b2) in the face's
    barycentric coordinates (core.clip.SubPolygons.moments_b12), ``vertices`` (N, 3) in voxel
    units and ``faces`` (F, 3) the mesh's, ``sheet`` (F,) each face's sheet (core.sheets),
    ``dims`` the grid's."""
    if len(voxel) == 0:
        return np.tile(np.array([0.0, 1.0]), (0, 3, 1))
    n_sheets = int(sheet.max()) + 1
    used = np.unique(face)  # the pieces' faces: corner, edges (voxel units), one row each
    tri = vertices[faces[used]]
    table = np.zeros((int(used[-1]) + 1, 9))
    table[used] = np.concatenate([tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]], 1)
    del tri

    def block(a, b):
        v = voxel[a:b]
        starts = np.flatnonzero(np.concatenate([[True], v[1:] != v[:-1]]))
        n = len(starts)
        owner = np.repeat(np.arange(n), np.diff(np.append(starts, len(v))))
        t = table[face[a:b]]
        v0, e1, e2 = t[:, 0:3], t[:, 3:6], t[:, 6:9]
        m = moments[a:b]
        # the piece's centroid and its own variance per axis (x linear in b1, b2)
        c = v0 + e1 * m[:, :1] + e2 * m[:, 1:2] - np.stack(np.unravel_index(v, tuple(dims)), 1)
        var = e1 * e1 * m[:, 2:3] + 2.0 * e1 * e2 * m[:, 3:4] + e2 * e2 * m[:, 4:5]
        w = S[a:b]
        # the voxel's sheets (groups): their areas, centroids and own variances
        key = owner * n_sheets + sheet[face[a:b]]
        uniq, gid = np.unique(key, return_inverse=True)
        G, g_owner = len(uniq), uniq // n_sheets
        W = np.bincount(gid, weights=w, minlength=G)
        safe = np.where(W > 0, W, 1.0)[:, None]
        mean = np.stack([np.bincount(gid, weights=w * c[:, k], minlength=G)
                         for k in range(3)], 1) / safe
        second = np.stack([np.bincount(gid, weights=w * (c[:, k] ** 2 + var[:, k]),
                                       minlength=G) for k in range(3)], 1) / safe
        own = np.maximum(second - mean * mean, 0.0)
        tot = np.bincount(g_owner, weights=W, minlength=n)
        vsafe = np.where(tot > 0, tot, 1.0)
        centre = np.stack([np.bincount(g_owner, weights=W * mean[:, k], minlength=n)
                           for k in range(3)], 1) / vsafe[:, None]
        within = np.stack([np.bincount(g_owner, weights=W * own[:, k], minlength=n)
                           for k in range(3)], 1) / vsafe[:, None]
        between = np.stack([np.bincount(g_owner, weights=W * (mean[:, k] - centre[g_owner, k]) ** 2,
                                        minlength=n) for k in range(3)], 1) / vsafe[:, None]
        # the sheets' scatter, unbiased for the effective number of sheets (W)^2 / sum W^2
        # (Bessel's correction): a few sheets' positions under-estimate where such sheets lie
        sq = np.bincount(g_owner, weights=W * W, minlength=n) / vsafe ** 2
        bessel = np.where(sq < 1.0 - 1e-12, 1.0 / np.maximum(1.0 - sq, 1e-12), 0.0)
        half = np.sqrt(3.0 * (within + between * bessel[:, None]))
        box = np.stack([np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)], 2)
        box[tot <= 0] = (0.0, 1.0)
        return box

    parts = map_runs(block, voxel, PIECE_BLOCK)
    out = np.concatenate(parts)
    if len(out) != n_voxels:
        raise ValueError(f"pieces cover {len(out)} voxels, expected {n_voxels}")
    return out


def face_neighbours(voxels, dims) -> np.ndarray:
    """(V, 3, 2) int64: the row in ``voxels`` (sorted linear indices, C order of ``dims``) of
    each voxel's neighbour across its faces [-axis, +axis], -1 where it is empty or beyond
    the grid."""
    voxels = np.asarray(voxels, dtype=np.int64)
    dims = np.asarray(dims, dtype=np.int64)
    ijk = np.stack(np.unravel_index(voxels, tuple(dims)), 1)
    strides = np.array([dims[1] * dims[2], dims[2], 1], dtype=np.int64)
    out = np.full((len(voxels), 3, 2), -1, dtype=np.int64)
    for k in range(3):
        for side, step in ((0, -1), (1, 1)):
            nb = ijk[:, k] + step
            lin = voxels + step * strides[k]
            pos = np.clip(np.searchsorted(voxels, lin), 0, max(len(voxels) - 1, 0))
            found = (nb >= 0) & (nb < dims[k]) & (voxels[pos] == lin)
            out[:, k, side] = np.where(found, pos, -1)
    return out


def bounded_faces(voxels, dims) -> np.ndarray:
    """(V, 3, 2) bool: whether the neighbour across each face [-axis, +axis] of the active
    voxels ``voxels`` is empty or beyond the grid: where the pieces end inside the voxel.
    Across a face to an active neighbour the occupied region goes on, and a few pieces'
    moments there measure their scatter, not an edge."""
    return face_neighbours(voxels, dims) < 0


def main_continues(voxels, dims, main) -> np.ndarray:
    """(V,) bool: whether a face neighbour's main sheet code (core.correlation) is the
    voxel's own: its main sheet goes on across the face."""
    nb = face_neighbours(voxels, dims).reshape(len(voxels), 6)
    main = np.asarray(main)
    return np.any((nb >= 0) & (main[np.maximum(nb, 0)] == main[:, None]), axis=1)


def encode(extent: np.ndarray) -> np.ndarray:
    """(V, 3, 2) bounds -> (V, 3) uint8: lo code | hi code << 4, codes rounded to nearest."""
    code = np.rint(np.clip(extent, 0.0, 1.0) * EXTENT_CODES).astype(np.uint8)
    lo, hi = code[..., 0], np.maximum(code[..., 1], code[..., 0])
    return (lo | (hi << 4)).astype(np.uint8)


def decode(codes: np.ndarray) -> np.ndarray:
    """(V, 3) uint8 -> (V, 3, 2) float64 bounds; ValueError for a hi code below its lo."""
    codes = np.asarray(codes, dtype=np.uint8)
    lo, hi = codes & 0x0F, codes >> 4
    if np.any(hi < lo):
        raise ValueError("array 'corr_extent' holds a box whose upper bound is below its lower")
    return np.stack([lo, hi], -1).astype(np.float64) / EXTENT_CODES


def _widths(lo, hi):
    """Box sides (V, 3), at least MIN_WIDTH, centred on the stored box and inside the voxel."""
    mid = np.clip(0.5 * (lo + hi), 0.5 * MIN_WIDTH, 1.0 - 0.5 * MIN_WIDTH)
    w = np.maximum(hi - lo, MIN_WIDTH)
    lo = np.where(hi - lo < MIN_WIDTH, mid - 0.5 * MIN_WIDTH, lo)
    return lo, lo + w


def _projected(lo, hi, a):
    """(V,) the box's projected area along |d| = ``a`` (V, 3) (the unit cube's: a.sum())."""
    w = hi - lo
    return a[:, 0] * w[:, 1] * w[:, 2] + a[:, 1] * w[:, 0] * w[:, 2] + a[:, 2] * w[:, 0] * w[:, 1]


def view_boxes(extent, view, sigma):
    """Per voxel, toward the eye: (lo (V, 3), hi (V, 3), extinction (V,)) float64 -- the box and
    the extinction inside it that keep the voxel's mean transmittance exp(-sigma / A) over
    the rays crossing it (A = |view|_1, the unit cube's projected area; ``sigma`` per voxel
    length, the exp model's times the clumping index): its coverage 1 - T moves into the box's
    shadow A_box / A of the rays, each ray's depth by its chord through the box (the box's
    mean chord |box| / A_box). A box too small for the coverage (1 - T > (1 - T_BOX_MIN)
    A_box / A: its moments under-estimate a round leaf's extent) grows toward the voxel, every
    bound by the same share, until it holds it. The whole voxel gives back sigma."""
    ext = np.asarray(extent, dtype=np.float64)
    lo, hi = _widths(ext[..., 0], ext[..., 1])
    a = np.abs(np.asarray(view, dtype=np.float64))
    A = a.sum(axis=1)
    cover = -np.expm1(-np.asarray(sigma, dtype=np.float64) / A)
    need = cover * A / (1.0 - T_BOX_MIN)

    small = np.flatnonzero(_projected(lo, hi, a) < need)
    if len(small):  # bisect the share of the box kept, lam: 1 the box, 0 the voxel
        lo_s, hi_s, a_s, need_s = lo[small], hi[small], a[small], need[small]
        ok, bad = np.zeros(len(small)), np.ones(len(small))
        for _ in range(GROW_STEPS):
            mid = 0.5 * (ok + bad)
            fits = _projected(lo_s * mid[:, None], 1.0 - (1.0 - hi_s) * mid[:, None], a_s) >= need_s
            ok, bad = np.where(fits, mid, ok), np.where(fits, bad, mid)
        lo, hi = lo.copy(), hi.copy()
        lo[small], hi[small] = lo_s * ok[:, None], 1.0 - (1.0 - hi_s) * ok[:, None]
    ab = _projected(lo, hi, a)
    vol = np.prod(hi - lo, axis=1)
    t_box = np.maximum(1.0 - cover * A / ab, T_BOX_MIN)
    return lo, hi, -np.log(t_box) * ab / vol


def box_chord(e0, d, seg, lo, hi):
    """(start (R,), length (R,)) float32 of each ray segment's part inside its voxel's box:
    the segment from ``e0`` (R, 3) (the voxel's own coordinates) along ``d`` (R, 3) for
    ``seg`` (R,), the box [lo, hi] (R, 3); length 0 where it misses."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0 = (lo - e0) * inv
        t1 = (hi - e0) * inv
    # an axis the ray runs along: inside the slab for ever, or never
    flat = d == 0
    inside = (e0 >= lo) & (e0 <= hi)
    near = np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t0, t1))
    far = np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t0, t1))
    a = np.maximum(near.max(axis=1), 0.0)
    b = np.minimum(far.min(axis=1), seg)
    return a.astype(np.float32), np.maximum(b - a, 0.0).astype(np.float32)
