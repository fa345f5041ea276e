"""Thin shells: two opposite-facing layers closer than a fraction of a voxel count once.

Real assets build a two-sided leaf as a thin shell: a front layer and a back layer, each with
its own vertices and triangles, facing away from each other and a millimetre (or nothing)
apart. At voxel scale the two layers are one surface seen from either side, but each layer is
itself a two-sided face, so the texture would hold the surface twice (twice the density, a
coverage far above Cycles'). ``Mesh.merge_twin_faces`` catches exact twins (same corners);
this module catches the rest, whatever the triangulation of each layer.

Detection, on faces (vectorised): a pair of faces is a *double layer* when the normals are
opposite within ``SHELL_ANGLE_DEG``, their centroids lie within the sum of their reaches
(largest centroid-to-corner distance), every corner of each face lies within
``SHELL_GAP_VOXEL`` voxels of the other's plane, and the footprints overlap. The overlap is
measured, not assumed: the area of face i intersected with face j projected onto i's plane
(two triangles clipped exactly), so layers triangulated differently overlap partially per
triangle and exactly in sum.

The candidates are keyed on the plane (:func:`_candidate_pairs`): within a bin of normals,
faces are sorted by their offset along the bin's axis inside lateral columns, and a face
reads, in the bin of its reversed normal, only the slab of offsets its plane allows (the gap,
widened by its normal's angle to the bin's axis times the reach). The faces of a single-layer
leaf or of a thick wall find nothing there, so only near-coplanar opposite faces are paired.
Candidates come in blocks of at most ``PAIR_BLOCK`` pairs, so the search's working set is a
constant plus its per-face arrays (:func:`search_bytes`, which core.budget charges).

Effect: each face i keeps the weight ``1 - c_i / 2`` on its area, c_i the share of its area
overlapped by the other layer (at most 1). Over a shell the two layers then add up to one
two-sided surface: twins weigh 1/2 each, and a differently triangulated pair loses exactly the
overlap area once (sum_i A_i c_i / 2 = the overlap). Faces that merely cross (two cards in an
X) fail the plane test and keep their weight. One-sided materials are left alone: their layers
already count from their own side only, which is the shell.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .tolerances import SHELL_ANGLE_DEG, SHELL_GAP_VOXEL

#: Candidate pairs per block: every per-pair array of the search (the candidates, the plane
#: tests' gathers, the clipped polygons) is at most this long.
PAIR_BLOCK = 1 << 14
#: Query faces per block (their 9 columns' ranges: ~9 x 10 int64 a face).
QUERY_BLOCK = 1 << 12


@dataclass
class Shells:
    """Per-face area weights of a mesh (see the module docstring)."""

    weight: np.ndarray  # (F,) float64 in [0.5, 1]
    faces: int  # faces with some overlap (``double_layer_faces``)
    area: float  # overlap area counted once, scene units^2 (``double_layer_area``)

    def stats(self) -> dict:
        return {"double_layer_faces": int(self.faces), "double_layer_area": float(self.area)}


def shell_faces(mesh, geometry, two_sided) -> np.ndarray:
    """Indices of the faces the search considers: good faces of two-sided materials."""
    return np.flatnonzero(geometry.good & np.asarray(two_sided, bool)[mesh.material])


def find_shells(mesh, geometry, h: float, two_sided: np.ndarray,
                cancel: threading.Event | None = None) -> Shells:
    """Double layers of ``mesh`` on a grid of voxel edge ``h``.

    ``geometry``: ``mesh.face_geometry()``; ``two_sided``: (T,) bool per material (after the
    bake's one-sided override); ``cancel``: an Event that stops the search within a block
    (its caller discards the result: the bake runs the search beside the clip)."""
    F = mesh.n_faces
    weight = np.ones(F)
    cand = shell_faces(mesh, geometry, two_sided)
    if len(cand) < 2:
        return Shells(weight, 0, 0.0)
    tri = mesh.vertices[mesh.faces[cand]]  # (C, 3, 3)
    normal = geometry.normal[cand]
    area = geometry.area[cand]
    centre, reach = _centres_reaches(tri)
    gap = SHELL_GAP_VOXEL * h
    cos_tol = np.cos(np.radians(SHELL_ANGLE_DEG))
    # a centroid lies within the gap of a plane when every corner does: a cheap test first
    # (widened by the rounding of the offsets, so it only drops pairs the corners fail)
    offset = np.einsum("pk,pk->p", normal, centre)
    slack = gap + 1e-9 * float(np.abs(centre).max(initial=0.0) + gap)
    # per face (a column), gathered per candidate: centroid, reach, normal, plane offset
    feat = np.ascontiguousarray(np.vstack([centre.T, reach, normal.T, offset]))
    covered = np.zeros(len(cand))
    limit = MAX_PAIRS + MAX_PAIRS_PER_FACE * len(cand)

    own = threading.local()  # per worker: its block's overlaps so far, by face
    stop = threading.Event()
    cancel = threading.Event() if cancel is None else cancel

    def measure(block):
        if getattr(own, "acc", None) is None:
            own.acc, own.mark = np.zeros(len(cand)), np.zeros(len(cand), bool)
        acc, mark, touched = own.acc, own.mark, []
        for qs, other in _block_pairs(block):
            if stop.is_set() or cancel.is_set():  # refused, failed or cancelled: the blocks
                # in flight stop within a chunk
                return None
            qi, bj, o = _double_layers(qs, other, feat, tri, cos_tol, slack, gap, covered, acc, area)
            np.add.at(acc, qi, o)
            np.add.at(acc, bj, o)
            new = np.unique(np.concatenate([qi, bj]))
            new = new[~mark[new]]
            mark[new] = True
            touched.append(new)  # (each face once a block: at most all faces)
        if not touched:
            return None
        faces = np.concatenate(touched)
        sums = acc[faces]
        acc[faces] = 0.0
        mark[faces] = False
        return faces, sums

    # query blocks are independent: THREADS workers measure them (NumPy releases the GIL in
    # its loops) while this thread keys the next ones; each block's overlaps are summed per
    # face by its worker, in its pairs' order, and added here in block order, so the weights
    # do not depend on THREADS. A worker skips pairs whose faces are both wholly covered by
    # ``covered`` as the blocks before have left it plus its own block's overlaps so far: both
    # only grow, so such a face ends covered whatever is skipped.
    blocks = _until(_query_blocks(centre, reach, normal, slack, cos_tol, limit), cancel)
    for faces, sums in _in_order(measure, blocks, stop):
        covered[faces] += sums
    if cancel.is_set():
        return Shells(weight, 0, 0.0)
    c = np.minimum(covered / area, 1.0)
    weight[cand] = 1.0 - 0.5 * c
    return Shells(weight, int(np.count_nonzero(c > 0)), float(0.5 * (area * c).sum()))


def _centres_reaches(tri):
    """(centroid, reach) of triangles (C, 3, 3): ``tri.mean(axis=1)`` and the largest
    ``np.linalg.norm`` of a corner's offset, in the same operations (the same bits), per
    column instead of reductions over short strided axes."""
    centre = (tri[:, 0] + tri[:, 1] + tri[:, 2]) / 3.0
    r2 = []
    for c in range(3):
        d = tri[:, c] - centre
        d *= d
        r2.append(d[:, 0] + d[:, 1] + d[:, 2])
    return centre, np.sqrt(np.maximum(np.maximum(r2[0], r2[1]), r2[2]))


def _until(tasks, event):
    """``tasks`` until ``event`` is set."""
    for t in tasks:
        if event.is_set():
            return
        yield t


def _in_order(fn, tasks, stop):
    """Yield ``fn(task)`` (skipping None) for each task in order, THREADS at a time; a task
    that is None is a barrier: the work before it is finished first (so that a level's sorted
    entries are freed before the next level's are built). ``stop`` (an Event that ``fn``
    polls) is set on the way out, so that an error stops the work in flight at once."""
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    from .jobs import THREADS

    if THREADS == 1:
        for t in tasks:
            r = None if t is None else fn(t)
            if r is not None:
                yield r
        return
    pool = ThreadPoolExecutor(THREADS)
    pending = deque()
    try:
        for t in tasks:
            if t is not None:
                pending.append(pool.submit(fn, t))
            while pending and (t is None or len(pending) > THREADS):
                r = pending.popleft().result()
                if r is not None:
                    yield r
        while pending:
            r = pending.popleft().result()
            if r is not None:
                yield r
    finally:
        stop.set()
        pool.shutdown(wait=True, cancel_futures=True)


def _double_layers(qs, other, feat, tri, cos_tol, slack, gap, covered, own, area):
    """(i, j, overlap) of the candidate pairs (qs, other) that are double layers: centroids
    within the sum of the reaches, normals opposite, each centroid within the slack of the
    other's plane (those in one pass over the gathered rows), then every corner within the
    gap, and the overlap measured. Pairs of two faces already wholly ``covered`` (their
    weight is 1/2 whatever else overlaps them: ``covered`` + ``own``, lower bounds of their
    final sums) are not measured: a crowd of coincident layers then costs its candidates, not
    a clip per pair."""
    fq, fo = feat.take(qs, axis=1), feat.take(other, axis=1)  # (8, M) rows: contiguous
    d = fq[0] - fo[0]
    d2 = d * d
    d = fq[1] - fo[1]
    d2 += d * d
    d = fq[2] - fo[2]
    d2 += d * d
    lim = fq[3] + fo[3]
    ok = d2 <= lim * lim
    ok &= fq[4] * fo[4] + fq[5] * fo[5] + fq[6] * fo[6] < -cos_tol
    ok &= np.abs(fq[4] * fo[0] + fq[5] * fo[1] + fq[6] * fo[2] - fq[7]) <= slack
    ok &= np.abs(fo[4] * fq[0] + fo[5] * fq[1] + fo[6] * fq[2] - fo[7]) <= slack
    qs, other = qs[ok], other[ok]
    ok = (covered[qs] + own[qs] < area[qs]) | (covered[other] + own[other] < area[other])
    qs, other = qs[ok], other[ok]
    if len(qs):
        nq, no = feat[4:7, qs].T, feat[4:7, other].T
        ok = (_max_plane_distance(tri[other], feat[:3, qs].T, nq) <= gap) & \
             (_max_plane_distance(tri[qs], feat[:3, other].T, no) <= gap)
        qs, other, nq = qs[ok], other[ok], nq[ok]
    if not len(qs):
        return qs, other, np.zeros(0)
    return qs, other, overlap_area(tri[qs], nq, tri[other])


#: Reach ratio between successive levels of the candidate search (smaller: tighter cells,
#: more levels).
LEVEL_RATIO = 2.0 ** 0.5
#: Bin edge of the normals' grid over [-1, 1]^3 (5 bins a side: the axes' directions, which
#: walls and floors have, lie on bin axes; 4 bins a side put them at bin corners, 0.45 off).
NORMAL_BIN = 0.4
#: Lateral columns a side of the candidate search at most (its keys stay within int64).
MAX_SIDE = 1 << 15


def reach_levels(reach):
    """(r0, (F,) level): faces by reach, a factor ``LEVEL_RATIO`` a level above the median r0.
    A pair's overlap is measured on the plane of its face of higher level (of lower index
    within a level)."""
    r0 = max(float(np.quantile(reach, 0.5)), 1e-12)
    level = np.maximum(np.ceil(np.log(np.maximum(reach / r0, 1.0)) / np.log(LEVEL_RATIO)), 0).astype(np.int64)
    return r0, level


def _bins_per_axis(normal, delta):
    """(lo, count) (F, 3): the normal bins along each axis that the box of half-width
    ``delta`` around each normal touches."""
    k = int(round(2.0 / NORMAL_BIN))
    lo = np.clip(np.floor((normal - delta + 1.0) / NORMAL_BIN), 0, k - 1).astype(np.int64)
    hi = np.clip(np.floor((normal + delta + 1.0) / NORMAL_BIN), 0, k - 1).astype(np.int64)
    return lo, hi - lo + 1


def _chord(cos_tol):
    return float(np.sqrt(2.0 - 2.0 * cos_tol))  # between unit normals within the angle


def _normal_entries(normal, delta):
    """(face, bin) of each normal bin the face's tolerance box touches: one pass over the
    faces per offset (dx, dy, dz) from the box's lowest bin (at most 3 a side)."""
    k = int(round(2.0 / NORMAL_BIN))
    lo_b, nb = _bins_per_axis(normal, delta)
    base = (lo_b[:, 0] * k + lo_b[:, 1]) * k + lo_b[:, 2]
    faces, bins = [], []
    for dx in range(int(nb[:, 0].max(initial=0))):
        fx = np.flatnonzero(nb[:, 0] > dx)
        for dy in range(int(nb[fx, 1].max(initial=0))):
            fy = fx[nb[fx, 1] > dy]
            for dz in range(int(nb[fy, 2].max(initial=0))):
                f = fy[nb[fy, 2] > dz]
                faces.append(f)
                bins.append(base[f] + ((dx * k + dy) * k + dz))
    if not faces:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(faces), np.concatenate(bins)


def _entry_counts(normal, delta):
    """(entries, (bins,) entries per bin) of :func:`_normal_entries` without forming them:
    each face's box of bins added to a difference array (+-1 at its 8 corners, summed along
    the three axes)."""
    k = int(round(2.0 / NORMAL_BIN))
    lo, nb = _bins_per_axis(normal, delta)
    hi = lo + nb
    m = k + 1
    diff = np.zeros(m ** 3, np.int64)
    for cx in (0, 1):
        for cy in (0, 1):
            for cz in (0, 1):
                key = ((hi[:, 0] if cx else lo[:, 0]) * m + (hi[:, 1] if cy else lo[:, 1])) * m \
                    + (hi[:, 2] if cz else lo[:, 2])
                diff += (-1 if (cx + cy + cz) % 2 else 1) * np.bincount(key, minlength=m ** 3)
    diff = diff.reshape(m, m, m)
    for axis in range(3):
        np.cumsum(diff, axis=axis, out=diff)
    return int(nb.prod(axis=1).sum()), diff[:-1, :-1, :-1].ravel()


def _bin_frames():
    """(bins, 3, 3): per normal bin the rows (t1, t2, a), a its centre's direction."""
    k = int(round(2.0 / NORMAL_BIN))
    c = -1.0 + (np.stack(np.meshgrid(*[np.arange(k)] * 3, indexing="ij"), -1).reshape(-1, 3) + 0.5) * NORMAL_BIN
    a = c / np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-300)
    a[~np.isfinite(a).all(axis=1) | (np.abs(a).sum(axis=1) == 0)] = (0.0, 0.0, 1.0)  # (no unit normal there)
    helper = np.eye(3)[np.argmin(np.abs(a), axis=1)]
    t1 = np.cross(a, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return np.stack([t1, np.cross(a, t1), a], axis=1)


#: Work bound of the search (candidate pairs, counted before any is expanded): the shared
#: real assets need 8-80 per face; faces stacked by the thousand on one another (20,000
#: triangles in one voxel: 2e8 pairs) would take minutes to hours, so the bake is refused.
MAX_PAIRS = 10_000_000
MAX_PAIRS_PER_FACE = 256


def _candidate_pairs(centre, reach, normal, slack, cos_tol, limit=float("inf")):
    """Yield (i, j) index arrays (at most ``PAIR_BLOCK`` long) of face pairs among which are
    all whose centroids lie within reach_i + reach_j, whose normals are opposite within the
    angle of ``cos_tol`` and whose centroids lie within ``slack`` of each other's plane
    (:func:`_double_layers` tests those); each unordered pair once (i the face of higher
    level, or the lower index of two of one level). :func:`_query_blocks` keys them,
    :func:`_block_pairs` expands a block."""
    for block in _query_blocks(centre, reach, normal, slack, cos_tol, limit):
        if block is not None:
            yield from _block_pairs(block)


@dataclass
class _QueryBlock:
    """Query faces ``q`` of level ``L`` and, per face and column (9 a face), the range
    ``start .. start + n`` of the sorted entries ``sface`` it reads (``lev``: each face's
    level)."""

    q: np.ndarray
    start: np.ndarray
    n: np.ndarray
    sface: np.ndarray
    lev: np.ndarray
    L: int


def _block_pairs(block):
    """(i, j) arrays of a block's candidates, at most ``PAIR_BLOCK`` long: each unordered
    pair once (a smaller face meets a level-L face only here; two level-L faces meet twice:
    keep i < j)."""
    for slot, idx in _expand(block.start, block.n, PAIR_BLOCK):
        qs = block.q[slot // 9].astype(np.int32)
        other = block.sface[idx]
        keep = (block.lev[other] < block.L) | (qs < other)
        yield qs[keep], other[keep]


def _query_blocks(centre, reach, normal, slack, cos_tol, limit=float("inf")):
    """Yield :class:`_QueryBlock` s (and None after each level's last) whose candidate pairs
    hold every pair of faces whose centroids lie within reach_i + reach_j, whose normals are
    opposite within the angle of ``cos_tol`` and whose centroids lie within ``slack`` of
    each other's plane (:func:`_double_layers` tests those). Raises (the work bound) once the
    candidates counted so far pass ``limit``, before the block that passes it is yielded.

    Faces are put in levels by reach (a factor ``LEVEL_RATIO`` each). Each face enters every
    normal bin its tolerance box touches, with its position in the bin's frame (t1, t2, a):
    for level L, the entries of faces of level <= L are sorted by (bin, lateral column of
    cell 2 r_L in (t1, t2), offset along a). A face of level L reads, in the bin of its
    reversed normal and the 9 columns around its own, the offsets within
    ``slack + |a + n| R`` of its own (R = its reach + r_L): a partner's centroid lies within
    ``slack`` of its plane and within R of its centroid, and the plane's tilt from the bin's
    axis is |a + n|. Offsets are integer ticks in one int64 key with the bin and column."""
    r0, level = reach_levels(reach)
    seen = 0  # candidate pairs so far (the work bound)
    delta = _chord(cos_tol)
    ent_face, ent_bin = _normal_entries(normal, delta)
    frames = _bin_frames()
    mid = 0.5 * (centre.min(axis=0) + centre.max(axis=0))
    rel = centre - mid
    # the frames' coordinates lie within +-D (at least a face's size: coincident centroids)
    D = max(float(np.linalg.norm(rel, axis=1).max(initial=0.0)), 4.0 * float(reach.max())) * (1.0 + 1e-9)
    qbin = _normal_bin(-normal)
    q_uvs = np.einsum("fij,fj->fi", frames[qbin], rel)
    tilt = np.linalg.norm(frames[qbin, 2] + normal, axis=1)
    q_n = np.einsum("fij,fj->fi", frames[qbin], normal)  # the normal in the frame: n_s < 0
    nbins = len(frames)
    lev8 = level.astype(np.int8) if level.max() < 127 else level
    du = np.repeat(np.arange(-1, 2), 3)
    dv = np.tile(np.arange(-1, 2), 3)
    world = rel - rel.min(axis=0)  # >= 0, for the occupancy cells
    for L in np.unique(level):
        r_L = r0 * LEVEL_RATIO ** float(L) * (1.0 + 1e-9)  # reach bound of level L (rounding)
        cell = max(2.0 * r_L, 2.0 * D / (MAX_SIDE - 3))
        big, sel = _occupied_queries(np.flatnonzero(level == L), world, cell, level <= L,
                                     ent_face, ent_bin, qbin, nbins)
        if not len(big):
            continue
        side = int(2.0 * D / cell) + 3
        kbits = 62 - int(nbins * side * side).bit_length()
        ticks = 1 << kbits
        tick = 2.0 * D / (ticks - 2)
        e_uvs = np.einsum("eij,ej->ei", frames[ent_bin[sel]], rel[ent_face[sel]])  # |.| <= D
        iu = np.floor((e_uvs[:, 0] + D) / cell).astype(np.int64) + 1
        iv = np.floor((e_uvs[:, 1] + D) / cell).astype(np.int64) + 1
        key = (ent_bin[sel] * side + iu) * side + iv
        key <<= kbits
        key += np.clip(np.floor((e_uvs[:, 2] + D) / tick), 0, ticks - 1).astype(np.int64)
        order = np.argsort(key)
        skey, sface = key[order], ent_face[sel][order].astype(np.int32)
        del key, order, iu, iv, e_uvs
        # queries in key order: each block's column lookups then walk the sorted entries
        # forwards (cache-friendly binary searches and gathers)
        qu = np.floor((q_uvs[big, 0] + D) / cell).astype(np.int64)
        qv = np.floor((q_uvs[big, 1] + D) / cell).astype(np.int64)
        big = big[np.argsort((qbin[big] * side + qu) * side + qv, kind="stable")]
        del qu, qv
        for s0 in range(0, len(big), QUERY_BLOCK):
            q = big[s0:s0 + QUERY_BLOCK]
            u, v, s = q_uvs[q].T
            R = (reach[q] + r_L) * (1.0 + 1e-9)
            iu = np.floor((u + D) / cell).astype(np.int64) + 1
            iv = np.floor((v + D) / cell).astype(np.int64) + 1
            cu, cv = iu[:, None] + du, iv[:, None] + dv  # (Q, 9)
            # the lateral distance from the face's centroid to each column (cells [c-1, c))
            lo_u = (cu - 1) * cell - D
            lo_v = (cv - 1) * cell - D
            gx = np.maximum(np.maximum(lo_u - u[:, None], u[:, None] - lo_u - cell), 0.0)
            gy = np.maximum(np.maximum(lo_v - v[:, None], v[:, None] - lo_v - cell), 0.0)
            near = gx * gx + gy * gy <= (R * R)[:, None] * (1.0 + 1e-9)
            half = (slack * (1.0 + 1e-9) + tilt[q] * R + 1e-9 * D)[:, None]
            # tighter per column: the plane's rise over the part of the column within R
            # (n_u du + n_v dv + n_s ds = -n.(c_j - c_q), within the slack)
            nu, nv, ns = q_n[q].T
            du_lo = np.maximum(lo_u - u[:, None], -R[:, None])
            du_hi = np.minimum(lo_u + cell - u[:, None], R[:, None])
            dv_lo = np.maximum(lo_v - v[:, None], -R[:, None])
            dv_hi = np.minimum(lo_v + cell - v[:, None], R[:, None])
            a_u, b_u = nu[:, None] * du_lo, nu[:, None] * du_hi
            a_v, b_v = nv[:, None] * dv_lo, nv[:, None] * dv_hi
            c = (-ns * (1.0 - 1e-9))[:, None]  # a.(-n) > 0.9 (a normal's bin axis)
            pad = (slack * (1.0 + 1e-9) + 1e-9 * D * (1.0 + 2.0 * np.abs(nu) + 2.0 * np.abs(nv)))[:, None]
            lo = np.maximum((np.minimum(a_u, b_u) + np.minimum(a_v, b_v) - pad) / c, -half)
            hi = np.minimum((np.maximum(a_u, b_u) + np.maximum(a_v, b_v) + pad) / c, half)
            g = ((qbin[q][:, None] * side + cu) * side + cv) << kbits
            t_lo = np.clip(np.floor((s[:, None] + lo + D) / tick) - 1, 0, ticks - 1).astype(np.int64)
            t_hi = np.clip(np.floor((s[:, None] + hi + D) / tick) + 1, 0, ticks - 1).astype(np.int64)
            start = np.searchsorted(skey, (g + t_lo).ravel(), side="left")
            stop = np.searchsorted(skey, (g + t_hi).ravel(), side="right")
            n = np.where(near.ravel(), stop - start, 0)
            seen += int(n.sum())
            if seen > limit:
                raise InputError(
                    f"the thin-shell search would compare more than {int(limit):,} face pairs "
                    f"({len(centre):,} two-sided faces, many stacked on one another); "
                    "bake with --no-shells (the add-on: Thin Shells Once off) to count every layer")
            yield _QueryBlock(q, start, n, sface, lev8, int(L))
        del skey, sface
        yield None


#: Cells x normal bins of _occupied_queries' byte tables at most (coarser cells beyond: a few
#: MB, so the tables stay in cache and cost a few passes over 4 MB a level).
OCCUPANCY_CELLS = 1 << 22


def _occupied_queries(big, rel, cell, present, ent_face, ent_bin, qbin, nbins):
    """(queries, entries): the faces of ``big`` with an entry of ``present`` faces in their
    reversed normal's bin in one of the 3 x 3 x 3 world cells around theirs (a partner lies
    within ``cell`` of a face, so only those can find one; on meshes whose faces mostly have
    no opposite face nearby, a tree's single-layer leaves, they are few), and the entries of
    ``present`` faces those queries can read (in such a cell and bin). Dense byte tables of
    (cell, bin), dilated along each axis, on cells of ``cell`` or coarser (a coarser cell
    only keeps more) so that they hold at most ``OCCUPANCY_CELLS``."""
    e_all = np.flatnonzero(present[ent_face])
    if not len(big):
        return big, e_all[:0]
    top = rel.max(axis=0)
    cell = max(cell, float(np.max(top)) * 1e-9)
    while float(np.prod(np.floor(top / cell) + 3)) * nbins > OCCUPANCY_CELLS:
        cell *= 1.25
    dims = np.floor(top / cell).astype(np.int64) + 3
    ijk = np.floor(rel / cell).astype(np.int64) + 1
    cells = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    strides = (dims[1] * dims[2] * nbins, dims[2] * nbins, nbins)

    def dilated(index):
        occ = np.zeros(int(np.prod(dims)) * nbins, bool)
        occ[index] = True
        for stride in strides:  # (the padding cells are empty, so nothing wraps)
            near = occ.copy()
            near[stride:] |= occ[:-stride]
            near[:-stride] |= occ[stride:]
            occ = near
        return occ

    e_key = cells[ent_face[e_all]] * nbins + ent_bin[e_all]
    big = big[dilated(e_key)[cells[big] * nbins + qbin[big]]]
    if not len(big):
        return big, e_all[:0]
    return big, e_all[dilated(cells[big] * nbins + qbin[big])[e_key]]


def _expand(start, n, limit):
    """Yield (slot, index) arrays of at most ``limit`` elements: for each slot k in order,
    the indices start[k] .. start[k] + n[k] - 1 (one slot may span several blocks)."""
    cum = np.cumsum(n)
    total = int(cum[-1]) if len(cum) else 0
    first = cum - n
    for t0 in range(0, total, limit):
        t1 = min(total, t0 + limit)
        a = int(np.searchsorted(cum, t0, side="right"))
        b = int(np.searchsorted(cum, t1 - 1, side="right")) + 1
        lo = np.maximum(first[a:b], t0)
        cnt = np.minimum(cum[a:b], t1) - lo
        slot = np.repeat(np.arange(a, b), cnt)
        idx = np.repeat(start[a:b] - first[a:b], cnt) + np.arange(t0, t1)
        yield slot, idx


def _normal_bin(n):
    k = int(round(2.0 / NORMAL_BIN))
    b = np.clip(np.floor((n + 1.0) / NORMAL_BIN), 0, k - 1).astype(np.int64)
    return (b[:, 0] * k + b[:, 1]) * k + b[:, 2]


#: Bytes per face considered by the search (its triangle, centre, normal, reach, level,
#: bins, offsets and frame coordinates, the weights), per (face, normal bin) entry (its face
#: and bin, coordinates, the sorted key and its order), per candidate pair of a block (through
#: the plane tests and the clip) and per query face of a block (its 9 columns' ranges):
#: measured with tracemalloc (tests/test_shells.py asserts the bound on a crowded input).
SEARCH_FACE_BYTES = 400.0
SEARCH_ENTRY_BYTES = 120.0
SEARCH_PAIR_BYTES = 1200.0
SEARCH_QUERY_BYTES = 9 * 120.0
#: Per face and worker thread: its block's overlaps by face and their marks; per face and
#: block in flight: a block's result (the faces it touched and their sums).
SEARCH_WORKER_FACE_BYTES = 9.0
SEARCH_RESULT_FACE_BYTES = 16.0


def search_bytes(mesh, geometry, two_sided) -> float:
    """Upper bound on the extra bytes :func:`find_shells` allocates: per considered face,
    per normal-bin entry (counted as the search forms them), and a block of pairs per worker
    thread and a block of queries per block in flight (the workers', the next ones queued
    and the one being keyed), whatever the number of candidate pairs (a block holds at most
    ``PAIR_BLOCK`` pairs, and never more than all the candidates: each face reads at most the
    entries of the one bin it reads)."""
    from .jobs import THREADS

    cand = shell_faces(mesh, geometry, two_sided)
    C = len(cand)
    if C < 2:
        return 0.0
    normal = geometry.normal[cand]
    entries, per_bin = _entry_counts(normal, _chord(np.cos(np.radians(SHELL_ANGLE_DEG))))
    candidates = float(per_bin[_normal_bin(-normal)].sum())
    return (C * (SEARCH_FACE_BYTES + THREADS * SEARCH_WORKER_FACE_BYTES
                 + (THREADS + 2) * SEARCH_RESULT_FACE_BYTES) + entries * SEARCH_ENTRY_BYTES
            + THREADS * min(PAIR_BLOCK, candidates) * SEARCH_PAIR_BYTES
            + (THREADS + 2) * min(QUERY_BLOCK, C) * SEARCH_QUERY_BYTES)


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
    ``clip`` (P, 3, 2).

    Pairs separated by an edge of either triangle (every corner of the other on its outer
    side or on it) have none; a subject inside the clip is whole; the rest are clipped by
    Sutherland-Hodgman against the three edges, on fixed-width arrays."""
    P = len(subject)
    out = np.zeros(P)
    if not P:
        return out
    sx, sy = (np.ascontiguousarray(subject[:, :, a].T) for a in range(2))  # (3, P) each
    cx, cy = (np.ascontiguousarray(clip[:, :, a].T) for a in range(2))
    twice = (sx[1] - sx[0]) * (sy[2] - sy[0]) - (sy[1] - sy[0]) * (sx[2] - sx[0])
    sign = np.sign(twice)
    apart = np.zeros(P, bool)
    inside = np.ones(P, bool)
    for e in range(3):
        f = (e + 1) % 3
        # the subject's corners against the clip's edge e, the clip's against the subject's
        ex, ey = cx[f] - cx[e], cy[f] - cy[e]
        side = ex * (sy - cy[e]) - ey * (sx - cx[e])  # (3, P)
        apart |= (side[0] <= 0) & (side[1] <= 0) & (side[2] <= 0)
        inside &= (side[0] >= 0) & (side[1] >= 0) & (side[2] >= 0)
        ex, ey = sx[f] - sx[e], sy[f] - sy[e]
        side = (ex * (cy - sy[e]) - ey * (cx - sx[e])) * sign
        apart |= (side[0] <= 0) & (side[1] <= 0) & (side[2] <= 0)
    inside &= ~apart
    out[inside] = 0.5 * np.abs(twice[inside])
    rest = np.flatnonzero(~apart & ~inside)
    if len(rest):
        out[rest] = _sutherland_hodgman(sx[:, rest], sy[:, rest], cx[:, rest], cy[:, rest])
    return out


#: Pairs per chunk of the clip's stages (their 24-vertex paths stay a few MB).
CLIP_CHUNK = 1 << 12


def _sutherland_hodgman(x, y, cx, cy):
    """Area of triangles (x, y) (3, P) clipped by the CCW triangles (cx, cy) (3, P).

    No stage compacts its polygons: each keeps twice its input's vertices, per vertex itself
    if inside the edge's line or else its projection onto the line, then the crossing of its
    edge with the line if it crosses (else the vertex again). That path differs from the
    clipped polygon by runs out and back along the line, which add no area (the area of a
    closed path is the integral of its winding number, which the runs leave unchanged inside
    the half-plane), so the shoelace of the last stage's 24 vertices is the clipped area."""
    out = np.empty(x.shape[1])
    for c0 in range(0, x.shape[1], CLIP_CHUNK):
        c = slice(c0, c0 + CLIP_CHUNK)
        px, py = x[:, c], y[:, c]
        for e in range(3):
            f = (e + 1) % 3
            px, py = _clip_half_plane(px, py, cx[e, c], cy[e, c], cx[f, c], cy[f, c])
        qx, qy = np.roll(px, -1, axis=0), np.roll(py, -1, axis=0)
        out[c] = 0.5 * np.abs((px * qy - py * qx).sum(axis=0))
    return out


def _clip_half_plane(x, y, ax, ay, bx, by):
    """The paths (x, y) (M, P) kept left of the lines a -> b (the inside of a CCW edge), as
    (2M, P) paths (see :func:`_sutherland_hodgman`)."""
    ex, ey = bx - ax, by - ay
    s = ex * (y - ay) - ey * (x - ax)
    inside = s >= 0
    k = s / (ex * ex + ey * ey)
    ox, oy = np.empty((2 * len(x), x.shape[1])), np.empty((2 * len(x), x.shape[1]))
    ox[0::2] = np.where(inside, x, x + k * ey)
    oy[0::2] = np.where(inside, y, y - k * ex)
    sn = np.roll(s, -1, axis=0)
    cross = inside != (sn >= 0)
    t = s / np.where(cross, s - sn, 1.0)
    ox[1::2] = np.where(cross, x + t * (np.roll(x, -1, axis=0) - x), ox[0::2])
    oy[1::2] = np.where(cross, y + t * (np.roll(y, -1, axis=0) - y), oy[0::2])
    return ox, oy
