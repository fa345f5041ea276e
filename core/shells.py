"""Thin shells: two opposite-facing layers closer than a fraction of a voxel count once.

Real assets build a two-sided leaf as a thin shell: a front layer and a back layer, each with
its own vertices and triangles, facing away from each other and a millimetre (or nothing)
apart. At voxel scale the two layers are one surface seen from either side, but each layer is
itself a two-sided face, so the texture would hold the surface twice (twice the density, a
coverage far above Cycles'). ``Mesh.merge_twin_faces`` catches exact twins (same corners);
this module catches the rest, whatever the triangulation of each layer.

Detection, on faces (vectorised): faces of two-sided materials are binned by centroid in
grids of a few cell sizes (one per factor 2 of triangle size, so large faces find small
ones); for each candidate pair within reach, the pair is a *double layer* when the normals
are opposite within ``SHELL_ANGLE_DEG``, every corner of each face lies within
``SHELL_GAP_VOXEL`` voxels of the other's plane, and the footprints overlap. The overlap is
measured, not assumed: the area of face i intersected with face j projected onto i's plane
(two triangles clipped exactly), so layers triangulated differently overlap partially per
triangle and exactly in sum.

Effect: each face i keeps the weight ``1 - c_i / 2`` on its area, c_i the share of its area
overlapped by the other layer (at most 1). Over a shell the two layers then add up to one
two-sided surface: twins weigh 1/2 each, and a differently triangulated pair loses exactly the
overlap area once (sum_i A_i c_i / 2 = the overlap). Faces that merely cross (two cards in an
X) fail the plane test and keep their weight. One-sided materials are left alone: their layers
already count from their own side only, which is the shell.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .tolerances import SHELL_ANGLE_DEG, SHELL_GAP_VOXEL

#: Query faces per block of candidate pairs (bounds memory: ~27 cells x faces per cell).
QUERY_BLOCK = 1 << 12


@dataclass
class Shells:
    """Per-face area weights of a mesh (see the module docstring)."""

    weight: np.ndarray  # (F,) float64 in [0.5, 1]
    faces: int  # faces with some overlap (``double_layer_faces``)
    area: float  # overlap area counted once, scene units^2 (``double_layer_area``)

    def stats(self) -> dict:
        return {"double_layer_faces": int(self.faces), "double_layer_area": float(self.area)}


def find_shells(mesh, geometry, h: float, two_sided: np.ndarray) -> Shells:
    """Double layers of ``mesh`` on a grid of voxel edge ``h``.

    ``geometry``: ``mesh.face_geometry()``; ``two_sided``: (T,) bool per material (after the
    bake's one-sided override)."""
    F = mesh.n_faces
    weight = np.ones(F)
    cand = np.flatnonzero(geometry.good & np.asarray(two_sided, bool)[mesh.material])
    if len(cand) < 2:
        return Shells(weight, 0, 0.0)
    tri = mesh.vertices[mesh.faces[cand]]  # (C, 3, 3)
    normal = geometry.normal[cand]
    area = geometry.area[cand]
    centre = tri.mean(axis=1)
    reach = np.linalg.norm(tri - centre[:, None, :], axis=2).max(axis=1)
    gap = SHELL_GAP_VOXEL * h
    cos_tol = np.cos(np.radians(SHELL_ANGLE_DEG))
    covered = np.zeros(len(cand))
    # a centroid lies within the gap of a plane when every corner does: a cheap test first
    # (widened by the rounding of the offsets, so it only drops pairs the corners fail)
    offset = np.einsum("pk,pk->p", normal, centre)
    slack = gap + 1e-9 * float(np.abs(centre).max(initial=0.0) + gap)
    for qi, bj in _candidate_pairs(centre, reach, normal, cos_tol):
        ok = np.einsum("pk,pk->p", normal[qi], normal[bj]) < -cos_tol
        qi, bj = qi[ok], bj[ok]
        ok = (np.abs(np.einsum("pk,pk->p", normal[qi], centre[bj]) - offset[qi]) <= slack) & \
             (np.abs(np.einsum("pk,pk->p", normal[bj], centre[qi]) - offset[bj]) <= slack)
        qi, bj = qi[ok], bj[ok]
        ok = (_max_plane_distance(tri[bj], centre[qi], normal[qi]) <= gap) & \
             (_max_plane_distance(tri[qi], centre[bj], normal[bj]) <= gap)
        qi, bj = qi[ok], bj[ok]
        if not len(qi):
            continue
        o = overlap_area(tri[qi], normal[qi], tri[bj])
        np.add.at(covered, qi, o)
        np.add.at(covered, bj, o)
    c = np.minimum(covered / area, 1.0)
    weight[cand] = 1.0 - 0.5 * c
    return Shells(weight, int(np.count_nonzero(c > 0)), float(0.5 * (area * c).sum()))


#: Reach ratio between successive levels of the candidate search (smaller: tighter cells,
#: more levels; sqrt 2 measured ~2x faster than 2 on decorativePlant).
LEVEL_RATIO = 2.0 ** 0.5
#: Bin edge of the normals' grid over [-1, 1]^3 (4 bins a side).
NORMAL_BIN = 0.5


def reach_levels(reach):
    """(r0, (F,) level): faces by reach, a factor ``LEVEL_RATIO`` a level above the median r0.
    A pair's overlap is measured on the plane of its face of higher level (of lower index
    within a level)."""
    r0 = max(float(np.quantile(reach, 0.5)), 1e-12)
    level = np.maximum(np.ceil(np.log(np.maximum(reach / r0, 1.0)) / np.log(LEVEL_RATIO)), 0).astype(np.int64)
    return r0, level


def _candidate_pairs(centre, reach, normal, cos_tol):
    """Yield (i, j) index arrays of face pairs whose centroids lie within reach_i + reach_j
    and whose normals may be opposite within the angle of ``cos_tol``, each unordered pair
    once (i the larger face, or the lower index of two of one level).

    Faces are put in levels by reach (a factor ``LEVEL_RATIO`` each). For each level L, the
    faces of level <= L go into columns of cell 2 r_L along x and y (r_L the largest reach
    of level L) times a grid of normals -- into every normal bin within the tolerance of
    their normal -- sorted by z within each (column, bin). Each face of level L reads, in
    the 9 columns around its own and the bin of its reversed normal only, the z range of
    its reach r_i + r_L: one range per column instead of three cubic cells, so about half
    the candidates of a 27-cell search are generated, and 1/3 of the look-ups."""
    r0, level = reach_levels(reach)
    lo = centre.min(axis=0)
    hi = centre.max(axis=0)
    offsets = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 2, indexing="ij"), -1).reshape(-1, 2)
    coff_xy = offsets.astype(float)  # (9, 2)
    reversed_bin = _normal_bin(-normal)
    delta = np.sqrt(2.0 - 2.0 * cos_tol)  # chord of the tolerance angle
    k = int(round(2.0 / NORMAL_BIN))
    nbins = k ** 3
    lo_b = np.clip(np.floor((normal - delta + 1.0) / NORMAL_BIN), 0, k - 1).astype(np.int64)
    hi_b = np.clip(np.floor((normal + delta + 1.0) / NORMAL_BIN), 0, k - 1).astype(np.int64)
    # entries: (face, normal bin) for each bin the face's tolerance box touches, in one pass
    nb = hi_b - lo_b + 1  # (F, 3) bins along each axis
    count = nb.prod(axis=1)
    ent_face = np.repeat(np.arange(len(normal)), count)
    t = np.arange(len(ent_face)) - np.repeat(np.cumsum(count) - count, count)
    nb_e, lo_e = nb[ent_face], lo_b[ent_face]
    b2 = t % nb_e[:, 2]
    t //= nb_e[:, 2]
    ent_bin = ((lo_e[:, 0] + t // nb_e[:, 1]) * k + lo_e[:, 1] + t % nb_e[:, 1]) * k + lo_e[:, 2] + b2
    rel = centre - lo
    lev8 = level.astype(np.int8) if level.max() < 127 else level
    z = np.ascontiguousarray(rel[:, 2])  # the sort key: relative, as the cells
    cx, cy, cz = (np.ascontiguousarray(centre[:, a]) for a in range(3))
    r_top = r0 * LEVEL_RATIO ** float(level.max())
    # z of a (column, bin) group's entries lies in [g W, g W + span]: ranges of +-2 r_top
    # around a face never reach a neighbouring group
    W = float(hi[2] - lo[2]) + 4.0 * r_top + 1.0
    for L in np.unique(level):
        cell = 2.0 * r0 * LEVEL_RATIO ** L
        r_L = 0.5 * cell * (1.0 + 1e-9)  # reach bound of level L (level's rounding)
        dims = np.floor((hi - lo) / cell).astype(np.int64) + 3
        ijk = np.floor(rel / cell).astype(np.int64)
        iz = ijk[:, 2]
        frac = rel[:, :2] / cell - ijk[:, :2]
        col = (ijk[:, 0] + 1) * (dims[1] + 2) + ijk[:, 1] + 1
        coff = offsets[:, 0] * (dims[1] + 2) + offsets[:, 1]  # the 9 columns, as offsets
        big = np.flatnonzero(level == L)
        big = _occupied_queries(big, col, iz, level <= L, ent_face, ent_bin, reversed_bin,
                                coff, int(np.prod(dims[:2] + 2)), int(dims[2] + 2), nbins)
        looked = np.unique(col[big][:, None] + coff[None])
        wanted = (level <= L) & np.isin(col, looked)
        sel = wanted[ent_face]
        f_e = ent_face[sel]
        comp = (col[f_e] * nbins + ent_bin[sel]) * W + z[f_e]
        order = np.argsort(comp)
        scomp, sface = comp[order], f_e[order].astype(np.int32)  # int32: half the gathers' bytes
        margin = 8.0 * np.spacing(max(float(np.abs(scomp).max(initial=0.0)), W))
        for s0 in range(0, len(big), QUERY_BLOCK):
            q = big[s0:s0 + QUERY_BLOCK].astype(np.int32)
            g = (col[q][:, None] + coff[None]) * nbins + reversed_bin[q][:, None]
            # the z half-range in each column: the reach disc's chord at the column's nearest
            # x, y (a neighbouring column starts at the cell's edge), widened by a rounding
            R = reach[q] + r_L
            fx = frac[q]  # (Q, 2) position in the cell
            dxy = np.where(coff_xy[None] < 0, fx[:, None], np.where(coff_xy[None] > 0, 1.0 - fx[:, None], 0.0))
            dxy = np.maximum(dxy * cell - 1e-7 * cell, 0.0)
            h2 = R[:, None] ** 2 - (dxy ** 2).sum(axis=2)
            half = np.sqrt(np.maximum(h2, 0.0)) + 1e-7 * cell
            base = g * W + z[q][:, None]
            start = np.searchsorted(scomp, (base - half - margin).ravel(), side="left")
            stop = np.searchsorted(scomp, (base + half + margin).ravel(), side="right")
            n = np.where((h2 >= -1e-7 * cell * cell).ravel(), stop - start, 0)
            total = int(n.sum())
            slot = np.repeat(np.arange(len(n)) // 9, n)  # the level-L face of each candidate
            other = sface[np.repeat(start - np.cumsum(n) + n, n) + np.arange(total)]
            qs = q[slot]
            # each unordered pair once: a smaller face meets a level-L face only here; two
            # level-L faces meet twice (keep i < j)
            keep = (lev8[other] < L) | (qs < other)
            slot, other, qs = slot[keep], other[keep], qs[keep]
            # per axis: (M,) temporaries instead of (M, 3) gathers
            da = cx[qs] - cx[other]
            d2 = da * da
            da = cy[qs] - cy[other]
            d2 += da * da
            da = cz[qs] - cz[other]
            d2 += da * da
            lim = reach[qs] + reach[other]
            near = d2 <= lim * lim
            yield qs[near], other[near]


#: Largest dense occupancy table of _occupied_queries (cells x normal bins, one byte each).
DENSE_CELLS = 1 << 25


def _occupied_queries(big, col, iz, present, ent_face, ent_bin, reversed_bin, coff, ncol, nz, nbins):
    """The faces of ``big`` with an entry of ``present`` faces in one of the cells around
    theirs (9 columns, 5 z cells) in their reversed normal's bin: only those can find a pair, and on
    meshes whose faces mostly have no opposite face nearby (a tree's single-layer leaves)
    they are few. A dense byte table of (cell, bin), dilated along z; skipped (all faces
    kept) when the table would be large."""
    if ncol * nz * nbins > DENSE_CELLS or not len(big):
        return big
    e = present[ent_face]
    f = ent_face[e]
    occ = np.zeros(ncol * nz * nbins, bool)
    occ[(col[f] * nz + iz[f] + 1) * nbins + ent_bin[e]] = True
    # a cell or its z neighbours, two either side: pairs lie within reach r_i + r_L <= cell
    # (by a rounding) along z; the slots reached beyond a column's cells are empty padding
    near = occ.copy()
    for s in (nbins, 2 * nbins):
        near[s:] |= occ[:-s]
        near[:-s] |= occ[s:]
    key = ((col[big][:, None] + coff[None]) * nz + iz[big][:, None] + 1) * nbins + reversed_bin[big][:, None]
    return big[near[key].any(axis=1)]


def _normal_bin(n):
    k = int(round(2.0 / NORMAL_BIN))
    b = np.clip(np.floor((n + 1.0) / NORMAL_BIN), 0, k - 1).astype(np.int64)
    return (b[:, 0] * k + b[:, 1]) * k + b[:, 2]


def _max_plane_distance(tri, point, normal):
    """(P,) largest distance of ``tri``'s corners (P, 3, 3) from the plane (point, normal)."""
    return np.abs(np.einsum("pck,pk->pc", tri - point[:, None, :], normal)).max(axis=1)


def overlap_area(tri_a, normal_a, tri_b):
    """(P,) area of triangle a intersected with triangle b projected onto a's plane."""
    u = tri_a[:, 1] - tri_a[:, 0]
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(normal_a, u)  # (u, v, n) right-handed: a is counter-clockwise in (u, v)
    o = tri_a[:, 0]

    def flat(t):
        d = t - o[:, None, :]
        return np.stack([np.einsum("pck,pk->pc", d, u), np.einsum("pck,pk->pc", d, v)], -1)

    return clipped_area(flat(tri_b), flat(tri_a))


def clipped_area(subject, clip):
    """(P,) area of 2-D triangles ``subject`` (P, 3, 2) inside counter-clockwise triangles
    ``clip`` (P, 3, 2): Sutherland-Hodgman against the three edges, on fixed-width arrays."""
    P = len(subject)
    poly = np.zeros((P, 6, 2))
    poly[:, :3] = subject
    count = np.full(P, 3)
    for e in range(3):
        a, b = clip[:, e], clip[:, (e + 1) % 3]
        poly, count = _clip_half_plane(poly, count, a, b)
    idx = np.arange(poly.shape[1])
    nxt = np.where(idx[None] + 1 < count[:, None], idx[None] + 1, 0)
    q = np.take_along_axis(poly, nxt[..., None].repeat(2, axis=2), axis=1)
    valid = idx[None] < count[:, None]
    cross = poly[..., 0] * q[..., 1] - poly[..., 1] * q[..., 0]
    return 0.5 * np.abs(np.where(valid, cross, 0.0).sum(axis=1))


def _clip_half_plane(poly, count, a, b):
    """Keep the part of each polygon left of the line a -> b (the inside of a CCW edge)."""
    P, M = poly.shape[:2]
    idx = np.arange(M)
    valid = idx[None] < count[:, None]
    nxt = np.where(idx[None] + 1 < count[:, None], idx[None] + 1, 0)
    q = np.take_along_axis(poly, nxt[..., None].repeat(2, axis=2), axis=1)
    e = (b - a)[:, None, :]

    def side(p):
        d = p - a[:, None, :]
        return e[..., 0] * d[..., 1] - e[..., 1] * d[..., 0]

    sp, sq = side(poly), side(q)
    inp, inq = sp >= 0, sq >= 0
    t = np.where(sp != sq, sp / np.where(sp != sq, sp - sq, 1.0), 0.0)
    cut = poly + t[..., None] * (q - poly)
    out = np.zeros((P, 2 * M, 2))
    out[:, 0::2] = poly
    out[:, 1::2] = cut
    keep = np.zeros((P, 2 * M), dtype=bool)
    keep[:, 0::2] = valid & inp
    keep[:, 1::2] = valid & (inp != inq)
    order = np.argsort(~keep, axis=1, kind="stable")
    out = np.take_along_axis(out, order[..., None].repeat(2, axis=2), axis=1)[:, :M]
    new_count = np.minimum(keep.sum(axis=1), M)
    return out, new_count
