"""Exact clipping of triangles against the voxel grid (docs/method.md#312-baking, steps 0-1).

Every triangle is cut along the grid planes into convex sub-polygons that each lie in one
voxel. The cut runs axis by axis (x, then y, then z): a polygon spanning k slabs of that
axis is copied k times and each copy is clipped (Sutherland-Hodgman) against the two planes
of its slab. All polygons of a batch are clipped at once as padded arrays; the only Python
loops are over the three axes and the two planes of a slab.

Exactness
    Vertices carry their barycentric coordinates in the parent triangle, and intersection
    points are interpolated in both position and barycentrics. A piece's area is its
    barycentric area times twice the parent's area, so the pieces of a face partition its area
    exactly (to rounding) whatever the cuts. Intersection points are put exactly on their
    plane, so later axes see them there.

Boundary rule (documented, tested)
    Voxels are half-open ``[i, i+1)``. Coordinates within ``SNAP_VOXEL`` voxel units of a grid
    plane are snapped onto it first. A face lying exactly in a grid plane belongs to the voxel
    on the plane's upper side (higher index), except on the grid's upper boundary, where it
    belongs to the last voxel. Pieces that only touch a slab (zero area) are not produced.

Fast path
    Most faces of fine geometry lie inside one voxel; those skip clipping entirely.
    The last axis builds no pieces: a piece's area (and, ``with_centroids``, its centroid and
    second moments) is the difference of the polygon's below its slab's two planes (see
    :func:`_last_axis_areas`); with vertices the polygons are still cut, but the areas come
    from the same differences, so ``with_vertices`` never changes the result.
"""
from __future__ import annotations

from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .grid import Grid
from . import jobs
from .jobs import Progress, map_blocks, run
from .mesh import FaceGeometry, Mesh
from .memory import small_pages
from .tolerances import PIECE_AREA_REL, SNAP_VOXEL

#: Faces clipped per batch at most: bounds the padded arrays (a few MB per batch,
#: cache-friendly; smaller meshes get smaller batches, :func:`batch_faces`).
#: On 2 cores with 2 threads 16384 clipped the 200k-triangle tree ~35% faster than 65536 and a
#: few % faster than 8192 or 4096.
BATCH_FACES = 1 << 14

#: Batches at least, down to :data:`MIN_BATCH_FACES` faces a batch: the 40k-face bush in
#: 16k-face batches made 3 batches, which 2 threads clipped no faster than one (at 128^3:
#: 1.0x; in 10 batches, 1.4x; the same CPU seconds). 8: 2 or more per thread for any THREADS.
MIN_BATCHES = 8
MIN_BATCH_FACES = 1 << 12

#: Pieces per block of the merge's per-piece gathers (core.jobs.map_blocks).
TAIL_BLOCK = 1 << 16


def batch_faces(n_good: int) -> int:
    """Faces per clip batch for ``n_good`` faces: :data:`BATCH_FACES`, smaller where that
    would make fewer than :data:`MIN_BATCHES` batches. Not a function of THREADS: the
    batching changes the pieces' areas and moments to rounding (1e-12 relative; a batch's
    polygons are padded to its widest), and a bake must not depend on the machine's cores."""
    want = -(-int(n_good) // MIN_BATCHES)
    return int(min(BATCH_FACES, max(MIN_BATCH_FACES, want)))


# Reductions along the short last axis of (N, W) arrays (W ~ 3-12): NumPy's axis=1 reduce
# and cumsum run a tiny inner loop per row and are 4-10x slower than a loop over the columns
# (each column op one vectorised pass over N), so these loop over columns.
def _rowmin(a):
    m = a[:, 0].copy()
    for j in range(1, a.shape[1]):
        np.minimum(m, a[:, j], out=m)
    return m


def _rowmax(a):
    m = a[:, 0].copy()
    for j in range(1, a.shape[1]):
        np.maximum(m, a[:, j], out=m)
    return m


def _rowsum(a):
    s = a[:, 0].copy()
    for j in range(1, a.shape[1]):
        s += a[:, j]
    return s


def _rowfirst(a):
    """Column of each row's first True (0 if none), as ``a.argmax(axis=1)``."""
    idx = np.zeros(len(a), dtype=np.int64)
    for j in range(a.shape[1] - 1, 0, -1):
        np.copyto(idx, j, where=a[:, j])
    np.copyto(idx, 0, where=a[:, 0])
    return idx


@dataclass
class SubPolygons:
    """The clipped pieces, sorted by voxel (stable, then by parent face).

    voxel          : (M,) int64    linear voxel index (core.grid C-order)
    area           : (M,) float64  world-space area
    face           : (M,) int64    parent triangle in the mesh
    normal         : (M, 3) float64 unit normal of the parent face (derived on access from
                     ``face_normals``, so it costs no memory until asked for)
    centroid_bary  : (M, 3) float64 area centroid in the parent's barycentric coordinates
    second_b12     : (M, 3) float64 central second moments per unit area (b1 b1, b1 b2, b2 b2)
                     of the piece in its parent's (b1, b2) coordinates (both derived on access
                     from the stored ``moments_b12``: what a texture lookup needs of a piece's
                     shape when its outline is not kept)
    vertex_offsets : (M+1,) int64 or None   piece i's vertices are rows offsets[i]:offsets[i+1]
    vertex_bary    : (T, 3) float64 or None barycentric coordinates of the pieces' vertices
    """

    grid: Grid
    voxel: np.ndarray
    area: np.ndarray
    face: np.ndarray
    face_normals: np.ndarray  # (F, 3) unit normal of every mesh face (0 for dropped ones)
    moments_b12: np.ndarray | None  # (M, 5) centroid (b1, b2), second_b12 (None: with_centroids=False)
    vertex_offsets: np.ndarray | None
    vertex_bary: np.ndarray | None
    n_faces: int  # faces in the input mesh
    dropped_faces: int  # degenerate faces dropped before clipping
    outside_faces: int  # faces entirely outside the grid
    area_in: float  # total area of the non-degenerate input faces

    @property
    def normal(self) -> np.ndarray:
        return self.face_normals[self.face]

    @property
    def centroid_bary(self) -> np.ndarray | None:
        c = self.moments_b12
        if c is None:  # clipped with_centroids=False
            return None
        return np.column_stack([1.0 - c[:, 0] - c[:, 1], c[:, :2]])

    @property
    def second_b12(self) -> np.ndarray | None:
        return None if self.moments_b12 is None else self.moments_b12[:, 2:]

    def __len__(self) -> int:
        return int(len(self.voxel))

    @property
    def active_voxels(self) -> int:
        if len(self.voxel) == 0:
            return 0
        return int(np.count_nonzero(np.diff(self.voxel)) + 1)

    @property
    def area_out(self) -> float:
        return float(self.area.sum())

    def vertex_positions(self, mesh: Mesh) -> np.ndarray:
        """(T, 3) world positions of the pieces' vertices (needs ``with_vertices``)."""
        if self.vertex_bary is None:
            raise ValueError("clipped without vertices; pass with_vertices=True")
        owner = np.repeat(self.face, np.diff(self.vertex_offsets))
        return np.einsum("ti,tij->tj", self.vertex_bary, mesh.triangles()[owner])

    def summary(self) -> dict:
        return {
            "polygons": self.n_faces,
            "dropped_faces": self.dropped_faces,
            "outside_faces": self.outside_faces,
            "sub_polygons": len(self),
            "active_voxels": self.active_voxels,
            "area_in": self.area_in,
            "area_out": self.area_out,
            "grid": self.grid.to_dict(),
        }


def clip_mesh(mesh: Mesh, grid: Grid, with_vertices: bool = True,
              with_centroids: bool = True, memory_budget=None) -> SubPolygons:
    """Clip every face of ``mesh`` to ``grid``. See :func:`iter_clip`. Refuses (InputError)
    when core.budget's estimate exceeds ``memory_budget`` (bytes; None: half the memory)."""
    from .budget import check_clip

    check_clip(mesh.validate(), grid, memory_budget)
    return run(iter_clip(mesh, grid, with_vertices, with_centroids))


def iter_clip(mesh: Mesh, grid: Grid, with_vertices: bool = True, with_centroids: bool = True,
              validate: bool = True, geometry: FaceGeometry | None = None):
    """Generator form of :func:`clip_mesh`: yields Progress per batch, returns SubPolygons.

    ``with_centroids=False`` skips the piece centroids and second moments (``centroid_bary``
    and ``second_b12`` are then None): the bake needs them only for textured faces. An (F,)
    bool array computes them for the pieces of those faces only (the others' rows are NaN):
    a mesh with untextured materials beside textured ones.
    ``geometry``: ``mesh.face_geometry()`` when the caller has it."""
    with small_pages():  # see core.memory
        if validate:  # callers that validated already (the bake) skip the second pass
            mesh.validate()
        geometry = mesh.face_geometry() if geometry is None else geometry
        double_area, normals, good = geometry.double_area, geometry.normal, geometry.good
        good_idx = np.flatnonzero(good)
        dims = np.asarray(grid.dims, dtype=np.int64)
        need = None  # per face: its pieces' moments wanted (None: all or none)
        if not isinstance(with_centroids, (bool, np.bool_)):
            need = np.asarray(with_centroids, dtype=bool).reshape(-1)
            if need.shape != (mesh.n_faces,):
                raise ValueError(f"with_centroids must be a bool or ({mesh.n_faces},) bools")
            with_centroids = bool(need.any())
            if need.all() or not with_centroids:
                need = None

        parts = []
        outside = 0
        batch = batch_faces(len(good_idx))
        nbatch = max(1, -(-len(good_idx) // batch))

        def work(b):
            faces = good_idx[b * batch:(b + 1) * batch]
            u = grid.to_voxel_units(mesh.vertices[mesh.faces[faces]])
            nearest = np.round(u)
            u = np.where(np.abs(u - nearest) <= SNAP_VOXEL, nearest, u)
            return _clip_batch(u, faces, dims, with_vertices, mesh.n_faces,
                               with_centroids if need is None else need[faces])

        # batches are independent: THREADS workers clip them (NumPy releases the GIL in its
        # loops); results are taken in batch order, so the output does not depend on THREADS
        threads = max(1, min(jobs.THREADS, nbatch))  # (read now: a caller may set it)
        pool = ThreadPoolExecutor(threads) if threads > 1 else None
        try:
            pending = deque()
            for b in range(nbatch):
                if pool is None:
                    piece, n_out = work(b)
                else:
                    while len(pending) < 2 * threads and b + len(pending) < nbatch:
                        pending.append(pool.submit(work, b + len(pending)))
                    piece, n_out = pending.popleft().result()
                parts.append(list(piece))
                outside += n_out
                done = min((b + 1) * batch, len(good_idx))
                yield Progress((b + 1) / nbatch, f"clipping faces {done}/{len(good_idx)}")
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)

        # every batch comes sorted by (voxel, face) and holds later faces than the one before:
        # a stable sort of the concatenated keys merges the runs (timsort), far cheaper than a
        # sort from scratch
        nf = max(mesh.n_faces, 1)
        key = np.concatenate([p[0] for p in parts])
        order = np.argsort(key, kind="stable")
        n = len(order)
        # the rest is per row or per batch with disjoint targets: in blocks on the threads
        # (the serial tail was ~10 % of the clip's CPU; jobs.map_blocks)
        voxel = np.empty(n, dtype=np.int64)
        face = np.empty(n, dtype=np.int64)
        area = np.empty(n)
        area_in_batches = np.concatenate([p[1] for p in parts])

        def gather(a, b):
            k = key[order[a:b]]
            np.floor_divide(k, nf, out=voxel[a:b])
            np.subtract(k, voxel[a:b] * nf, out=face[a:b])
            np.multiply(area_in_batches[order[a:b]], double_area[face[a:b]], out=area[a:b])

        map_blocks(gather, n, TAIL_BLOCK)
        del key, area_in_batches
        c12 = None
        if with_centroids:  # (M, 5): scattered batch by batch, each batch's copy freed after
            c12 = np.empty((n, 5))
            where = np.empty_like(order)

            def invert(a, b):
                where[order[a:b]] = np.arange(a, b)

            map_blocks(invert, n, TAIL_BLOCK)
            first_row = np.cumsum([0] + [len(p[2][2]) for p in parts])  # each batch's, unsorted

            def scatter(i, _stop):
                n_single, multi_mom, rank, single_need = parts[i][2]
                dest = where[first_row[i] + rank]
                if single_need is None:
                    c12[dest[:n_single]] = WHOLE_MOMENTS
                else:
                    c12[dest[:n_single][single_need]] = WHOLE_MOMENTS
                    c12[dest[:n_single][~single_need]] = np.nan
                c12[dest[n_single:]] = multi_mom
                parts[i][2] = None

            map_blocks(scatter, len(parts), 1)
            del where
        offsets = vbary = None
        if with_vertices:
            counts = np.concatenate([p[3] for p in parts])
            verts = np.concatenate([p[4] for p in parts])
            starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
            counts = counts[order]
            # gather each piece's vertex rows in the new order
            rows = np.repeat(starts[order] - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
            vbary = verts[rows + np.arange(int(counts.sum()))]
            offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        del parts, order
        return SubPolygons(
            grid=grid,
            voxel=voxel,
            area=area,
            face=face,
            face_normals=normals,
            moments_b12=c12,
            vertex_offsets=offsets,
            vertex_bary=vbary,
            n_faces=mesh.n_faces,
            dropped_faces=int((~good).sum()),
            outside_faces=int(outside),
            area_in=float(0.5 * double_area[good].sum()),
        )


#: A whole triangle's centroid (b1, b2) and central second moments (b1 b1, b1 b2, b2 b2) per
#: unit area: the moments of every face lying inside one voxel.
WHOLE_MOMENTS = np.array([1 / 3, 1 / 3, 1 / 18, -1 / 36, 1 / 18])


def _clip_batch(u: np.ndarray, faces: np.ndarray, dims: np.ndarray, with_vertices: bool,
                n_faces: int, with_centroids=True):
    """Clip triangles ``u`` (B, 3, 3) in voxel units. Returns the pieces as
    (key = voxel * n_faces + face, barycentric area, moments, vertex counts, vertex bary),
    sorted by key, and the number of faces wholly outside the grid. ``moments`` (with
    centroids, else None): (number of single-voxel faces, the other pieces' (N, 5) centroids
    and second moments, unsorted, every piece's row in the sorted order (single faces first),
    and which single faces want theirs (None: all)). ``with_centroids``: a bool, or (B,) bools
    per face (the moments of the others' pieces are NaN).

    Polygons are carried as the (b1, b2) barycentrics of their vertices only, as two planar
    (N, W) arrays padded with copies of the polygon's first vertex (so the edge into the
    padding and the edges between padding slots are degenerate: min/max, next-vertex and
    shoelace sums need no masks). A vertex's coordinate along an axis is affine in (b1, b2),
    which keeps the arrays small.
    """
    need = None
    if not isinstance(with_centroids, (bool, np.bool_)):
        need = np.asarray(with_centroids, dtype=bool)
        with_centroids = True
    umin = np.minimum(np.minimum(u[:, 0], u[:, 1]), u[:, 2])
    umax = np.maximum(np.maximum(u[:, 0], u[:, 1]), u[:, 2])
    lo = np.floor(umin)
    hi = np.maximum(np.ceil(umax) - 1, lo)
    inside_grid = np.all((umax >= 0) & (umin <= dims), axis=1)
    n_outside = int((~inside_grid).sum())
    single = inside_grid & np.all((lo == hi) & (lo >= 0) & (lo < dims), axis=1)

    # Faces inside one voxel: the whole triangle is the piece.
    s_ijk = lo[single].astype(np.int64)
    n_single = int(single.sum())
    out_voxel = [(s_ijk[:, 0] * dims[1] + s_ijk[:, 1]) * dims[2] + s_ijk[:, 2]]
    out_face = [faces[single]]
    out_area = [np.full(n_single, 0.5)]
    out_centroid = []  # the multi-voxel faces' pieces' (the single ones': WHOLE_MOMENTS)
    out_counts = [np.full(n_single, 3, dtype=np.int64)]
    out_verts = [np.tile(np.eye(3), (n_single, 1))] if with_vertices else []

    multi = np.flatnonzero(inside_grid & ~single)
    if len(multi):
        tri = u[multi]
        # coordinate along axis a of barycentrics (b1, b2): c0[a] + b1 * c1[a] + b2 * c2[a]
        coef = np.stack([tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]], axis=1)
        m = len(multi)
        b1 = np.zeros((m, 3))
        b2 = np.zeros((m, 3))
        b1[:, 1] = 1.0
        b2[:, 2] = 1.0
        count = np.full(m, 3, dtype=np.int64)
        parent = np.arange(m)
        cell = np.zeros(m, dtype=np.int64)  # linear voxel index over the axes cut so far
        for axis in range(3):
            args = (b1, b2, count, parent, cell, np.ascontiguousarray(coef[:, :, axis]),
                    int(dims[axis]))
            if axis == 2:
                # the last axis builds no pieces for their areas and moments: differences of
                # the polygons' parts below its planes
                if need is None:
                    bary_area, a_parent, a_cell, mom = _last_axis_areas(*args, moments=with_centroids)
                else:  # moments for the wanted faces' polygons only
                    bary_area, a_parent, a_cell, mom = _last_axis_split(args, need[multi])
                keep = 2.0 * bary_area > PIECE_AREA_REL  # fraction of the parent (area 1/2 here)
                bary_area, a_parent, a_cell = bary_area[keep], a_parent[keep], a_cell[keep]
                centroid = None if mom is None else mom[keep]
                if with_vertices:  # the polygons too, matched to the areas' pieces by key
                    b1, b2, count, parent, cell = _split_axis(*args)
                    k_area = a_cell * m + a_parent
                    k_poly = cell * m + parent
                    o = np.argsort(k_poly)
                    pos = o[np.minimum(np.searchsorted(k_poly, k_area, sorter=o), len(o) - 1)]
                    if not np.array_equal(k_poly[pos], k_area):
                        raise AssertionError("clip: an area piece without its polygon")
                    b1, b2, count = b1[pos], b2[pos], count[pos]
                else:
                    count = np.zeros(len(a_parent), dtype=np.int64)  # unknown, unused
                parent, cell = a_parent, a_cell
                break
            b1, b2, count, parent, cell = _split_axis(*args)
        out_voxel.append(cell)
        out_face.append(faces[multi][parent])
        out_area.append(bary_area)
        if with_centroids:
            out_centroid.append(centroid)
        out_counts.append(count)
        if with_vertices:
            valid = np.arange(b1.shape[1])[None, :] < count[:, None]
            v1, v2 = b1[valid], b2[valid]
            out_verts.append(np.column_stack([1.0 - v1 - v2, v1, v2]))

    # sorted by (voxel, face), as one int64 key voxel * n_faces + face
    key = np.concatenate(out_voxel) * max(n_faces, 1) + np.concatenate(out_face)
    order = np.argsort(key)  # keys are unique: no need for a stable sort
    if with_vertices:
        counts, verts = np.concatenate(out_counts), np.concatenate(out_verts)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        counts = counts[order]
        rows = np.repeat(starts[order] - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
        verts = verts[rows + np.arange(int(counts.sum()))]
    else:
        counts = verts = None
    centroid = None
    if with_centroids:
        # not gathered into the sorted order here: iter_clip scatters them straight to their
        # final rows (the single faces' constant rows without ever being materialised)
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        multi_mom = np.concatenate(out_centroid) if out_centroid else np.zeros((0, 5))
        centroid = (n_single, multi_mom, rank, None if need is None else need[single])
    return (key[order], np.concatenate(out_area)[order], centroid,
            counts, verts), n_outside


def _split_axis(b1, b2, count, parent, cell, coef, n):
    """Split polygons along one axis into per-slab pieces; a piece's ``cell`` becomes
    ``cell * n + slab`` (the linear voxel index once all three axes are cut).

    A polygon spanning slabs lo..hi is cut at plane lo+1 into the piece of slab lo and a
    remainder, the remainder at lo+2, and so on: one split per cut, each producing both sides
    at once. Parts outside the grid are cut off first. ``coef`` (Q, 3): the axis coordinate is
    ``coef[q, 0] + b1 coef[q, 1] + b2 coef[q, 2]`` for polygons of parent q. The polygons
    lying in one in-grid slab pass whole; each class is gathered once from the inputs.
    """
    c = coef[parent]
    coord = c[:, :1] + c[:, 1:2] * b1 + c[:, 2:3] * b2  # padding repeats vertex 0
    mn = _rowmin(coord)
    mx = _rowmax(coord)
    del coord
    lo = np.floor(mn)
    hi = np.maximum(np.ceil(mx) - 1, lo)
    lo = np.clip(lo, 0, n - 1).astype(np.int64)
    hi = np.clip(hi, 0, n - 1).astype(np.int64)
    needs_cut = (hi > lo) | (mn < lo) | (mx > hi + 1)
    keep = np.flatnonzero(~needs_cut)
    pass_b1, pass_b2 = [b1[keep]], [b2[keep]]
    counts, parents, cells = [count[keep]], [parent[keep]], [cell[keep] * n + lo[keep]]
    if len(keep) == len(b1):
        return b1, b2, count, parent, cells[0]

    cut = np.flatnonzero(needs_cut)
    cut = cut[np.argsort(lo[cut] - hi[cut], kind="stable")]  # most slabs first
    p1, p2, k, q = b1[cut], b2[cut], count[cut], parent[cut]
    base = cell[cut] * n
    slab, last = lo[cut], hi[cut]
    cq = c[cut]
    mn, mx = mn[cut], mx[cut]
    below_grid = np.flatnonzero(mn < slab)
    if len(below_grid):
        (a1, a2, ak), = _split(p1[below_grid], p2[below_grid], k[below_grid], cq[below_grid],
                               slab[below_grid], below=False)
        w = max(p1.shape[1], a1.shape[1])
        p1, p2 = _widen(p1, w), _widen(p2, w)
        p1[below_grid] = _widen(a1, w); p2[below_grid] = _widen(a2, w)
        k[below_grid] = ak
    above_grid = np.flatnonzero(mx > last + 1)
    if len(above_grid):
        (a1, a2, ak), = _split(p1[above_grid], p2[above_grid], k[above_grid], cq[above_grid],
                               last[above_grid] + 1, above=False)
        w = max(p1.shape[1], a1.shape[1])
        p1, p2 = _widen(p1, w), _widen(p2, w)
        p1[above_grid] = _widen(a1, w); p2[above_grid] = _widen(a2, w)
        k[above_grid] = ak
    # the cut polygons are ordered by slabs left, most first, so those still being cut are
    # always a prefix: each step takes views instead of gathering every array
    n_active = len(p1)
    while n_active:
        n_go = int(np.count_nonzero(last[:n_active] > slab[:n_active]))
        if n_go < n_active:
            # the remainders lying in their last slab are final pieces
            pass_b1.append(p1[n_go:n_active]); pass_b2.append(p2[n_go:n_active])
            counts.append(k[n_go:n_active]); parents.append(q[n_go:n_active])
            cells.append(base[n_go:n_active] + slab[n_go:n_active])
        n_active = n_go
        if not n_go:
            break
        p1, p2, k, q, base, slab, last, cq = (p1[:n_go], p2[:n_go], k[:n_go], q[:n_go],
                                              base[:n_go], slab[:n_go], last[:n_go], cq[:n_go])
        (l1, l2, lk), (r1, r2, rk) = _split(p1, p2, k, cq, slab + 1)
        pass_b1.append(l1); pass_b2.append(l2); counts.append(lk); parents.append(q)
        cells.append(base + slab)
        p1, p2, k, slab = r1, r2, rk, slab + 1
    count = np.concatenate(counts)
    alive = count >= 3
    alive_parts = None
    if not alive.all():  # drop degenerate parts before stacking (one copy, not two)
        ends = np.cumsum([len(a) for a in counts])
        alive_parts = np.split(alive, ends[:-1])
        count = count[alive]
    b1, b2 = _stack_padded(pass_b1, alive_parts), _stack_padded(pass_b2, alive_parts)
    parent = np.concatenate(parents)
    cell = np.concatenate(cells)
    if alive_parts is not None:
        parent, cell = parent[alive], cell[alive]
    return b1, b2, count, parent, cell


def _tri_terms(u1, u2, v1, v2, moments, out=None):
    """Shoelace terms of the triangles (0, u, v), as rows of ``out`` (1 or 6, N): twice the
    signed area ``cr`` and, with ``moments``, ``cr (u + v)`` (2) and ``cr (u u' + v v' +
    (u + v)(u + v)')`` (11, 12, 22), whose sums over a polygon's fan are 6x its first and 24x
    its second moments about 0. (In place, in the order the formulas read.)"""
    if out is None:
        out = np.empty((6 if moments else 1, len(u1)))
    cr = out[0]
    np.multiply(u1, v2, out=cr)
    cr -= u2 * v1
    if not moments:
        return out
    s1, s2 = u1 + v1, u2 + v2
    np.multiply(cr, s1, out=out[1])
    np.multiply(cr, s2, out=out[2])
    for row, (a, b, c) in zip(out[3:], ((u1, v1, s1), (None, None, None), (u2, v2, s2))):
        if a is None:  # the mixed term
            t = u1 * u2
            t += v1 * v2
            t += s1 * s2
        else:
            t = a * a
            t += b * b
            t += c * c
        np.multiply(cr, t, out=row)
    return out


#: Polygons per pass of :func:`_last_axis_areas`: bounds its prefix tables (6 per edge with
#: moments, 8 edges at most: 3 MB). Bush at 128^3, one thread, CPU: 2,048 / 4,096 / 8,192 /
#: 16,384 polygons 0.51 / 0.45 / 0.42 / 0.41 s (fewer NumPy calls; a pass's per-polygon
#: arithmetic does not depend on the chunk, so the result is the same bit for bit).
LAST_AXIS_CHUNK = 1 << 13


def _last_axis_split(args, need):
    """:func:`_last_axis_areas` with moments for the polygons whose parent ``need``s them
    (NaN for the others'), in two passes."""
    b1, b2, count, parent, cell, coef, n = args
    want = need[parent]
    out = []
    for sel, moments in ((np.flatnonzero(want), True), (np.flatnonzero(~want), False)):
        if len(sel):
            a, q, c, mom = _last_axis_areas(b1[sel], b2[sel], count[sel], parent[sel], cell[sel],
                                            coef, n, moments=moments)
            out.append((a, q, c, np.full((len(a), 5), np.nan) if mom is None else mom))
    if not out:
        return np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 5))
    return tuple(np.concatenate([o[i] for o in out]) for i in range(4))


def _last_axis_areas(b1, b2, count, parent, cell, coef, n, moments=False):
    """:func:`_last_axis_pass` over chunks of :data:`LAST_AXIS_CHUNK` polygons."""
    if len(b1) <= LAST_AXIS_CHUNK:
        return _last_axis_pass(b1, b2, count, parent, cell, coef, n, moments)
    parts = [_last_axis_pass(b1[a:a + LAST_AXIS_CHUNK], b2[a:a + LAST_AXIS_CHUNK], None,
                             parent[a:a + LAST_AXIS_CHUNK], cell[a:a + LAST_AXIS_CHUNK], coef, n,
                             moments)
             for a in range(0, len(b1), LAST_AXIS_CHUNK)]
    return tuple(None if parts[0][i] is None else np.concatenate([p[i] for p in parts])
                 for i in range(4))


def _last_axis_pass(b1, b2, count, parent, cell, coef, n, moments=False):
    """Barycentric areas of the per-slab pieces along the last axis, without their polygons.

    Returns (area, parent, cell * n + slab, moments) per piece (zero-area ones included). The
    piece of slab j is A(j + 1) - A(j), A(k) the area of the polygon's part with x <= k: the
    shoelace sum about the polygon's vertex 0 of the edges' parts below the plane plus the
    closing segment on the plane (from the exit crossing to the entry crossing; a convex
    polygon has one of each). The polygon's own area stands for A above its top and for the
    grid's upper plane when it ends there, 0 below its bottom, so a face's pieces add up to its
    area exactly but for the rounding of the differences (a polygon in one slab is its whole
    area). With ``moments`` the first and second moments are differenced the same way:
    ``moments`` is then (M, 5) barycentric area centroid (b1, b2) and central second moments
    (b1 b1, b1 b2, b2 b2) per unit area, else None."""
    npoly, width = b1.shape
    nt = 6 if moments else 1
    c = coef[parent]
    x = c[:, :1] + c[:, 1:2] * b1 + c[:, 2:3] * b2
    del c
    mn = _rowmin(x)
    mx = _rowmax(x)
    lo = np.floor(mn)
    hi = np.maximum(np.ceil(mx) - 1, lo)
    lo = np.clip(lo, 0, n - 1).astype(np.int64)
    hi = np.clip(hi, 0, n - 1).astype(np.int64)
    nslab = hi - lo + 1
    # most slabs first: the polygons a plane cuts are then always a prefix (views, no gathers)
    order = np.argsort(-nslab, kind="stable")
    x, mn, mx, lo, nslab = x[order], mn[order], mx[order], lo[order], nslab[order]
    # vertices about vertex 0, and each edge's shoelace terms with vertex 0 (their sum: the
    # polygon's); the last edge ends at vertex 0, whose relative coordinates are 0, so its
    # terms are 0
    e1 = b1[order]
    e2 = b2[order]
    v0 = (e1[:, 0].copy(), e2[:, 0].copy()) if moments else None  # vertex 0 in sorted order
    e1 -= e1[:, :1]
    e2 -= e2[:, :1]
    # prefix sums of the edges' terms, (width + 1, npoly) each (edge-major: every step one
    # contiguous pass): a run of edges is two lookups. Edges 0 and width - 1 touch vertex 0:
    # their terms are 0.
    e1T, e2T = np.ascontiguousarray(e1.T), np.ascontiguousarray(e2.T)
    prefix = np.zeros((nt, width + 1, npoly))
    for j in range(1, width - 1):
        _tri_terms(e1T[j], e2T[j], e1T[j + 1], e2T[j + 1], moments, out=prefix[:, j + 1])
        prefix[:, j + 1] += prefix[:, j]
    prefix[:, width] = prefix[:, width - 1]
    del e1T, e2T
    flat = prefix.reshape(nt, -1)  # (nt, (width + 1) * npoly): entry (edge e, polygon q) at e * npoly + q
    smax = int(nslab[0]) if npoly else 0
    # flat row starts: a (row, column) lookup is one take on the raveled array (2D fancy
    # indexing costs ~3x a take; 13 of them a call)
    rw = np.arange(npoly) * width
    f1, f2 = e1.ravel(), e2.ravel()

    def below(rows, plane):
        # shoelace terms of the part of polygons ``rows`` (a prefix slice or an index array)
        # with x <= plane, (nt, len(rows))
        d = x[rows] - plane[:, None]
        b = d <= 0
        bn = np.empty_like(b); bn[:, :-1] = b[:, 1:]; bn[:, -1] = b[:, 0]
        ex = b & ~bn
        en = bn & ~b
        lr = rw[:len(d)]  # the rows' starts in d
        sliced = isinstance(rows, slice)
        g = np.arange(len(d)) if sliced else rows  # rows of e1, e2 (slices start at 0)
        gr = lr if sliced else rw[rows]
        ie = _rowfirst(ex)
        ii = _rowfirst(en)
        has = ex.ravel().take(lr + ie)
        # the edges wholly below: the cyclic run from vertex ii + 1 to vertex ie (a convex
        # polygon's padding repeats vertex 0, so it adds no transitions), summed from the
        # prefix sums; without a crossing the polygon is all below or all above
        start = ii + 1
        start[start == width] = 0
        wrap = ie < start
        all_below = b[:, 0] & ~has
        whole = flat.take(width * npoly + g, axis=1)
        v = flat.take(ie * npoly + g, axis=1)
        v -= flat.take(start * npoly + g, axis=1)
        np.add(v, whole, out=v, where=wrap)
        s = np.where(has, v, np.where(all_below, whole, 0.0))
        df = d.ravel()
        xs = []
        for i in (ie, ii):
            i1 = i + 1
            i1[i1 == width] = 0
            da, db = df.take(lr + i), df.take(lr + i1)
            with np.errstate(invalid="ignore", divide="ignore"):
                t = np.where(has, da / (da - db), 0.0)
            a1, a2 = f1.take(gr + i), f2.take(gr + i)
            m1, m2 = f1.take(gr + i1), f2.take(gr + i1)
            xs.append((a1, a2, a1 + t * (m1 - a1), a2 + t * (m2 - a2), m1, m2))
        (a1, a2, p1, p2, _, _), (_, _, q1, q2, c1, c2) = xs
        extra = _tri_terms(a1, a2, p1, p2, moments)
        extra += _tri_terms(q1, q2, c1, c2, moments)
        extra += _tri_terms(p1, p2, q1, q2, moments)
        np.add(s, extra, out=s, where=has)
        return s

    # plane by plane, each slab's pieces as the difference of the terms below its two planes;
    # only the last plane's terms are kept (memory O(polygons), not O(pieces x terms)). Below
    # a polygon's bottom the terms are 0, at its top its whole terms.
    prev = np.zeros((nt, npoly))
    low = np.flatnonzero(mn < lo)  # parts below the grid (lo == 0 there)
    if len(low):
        prev[:, low] = below(low, lo[low].astype(np.float64))
    top = prefix[:, width].copy()
    high = np.flatnonzero(mx > lo + nslab)  # parts above the grid
    if len(high):
        top[:, high] = below(high, (lo[high] + nslab[high]).astype(np.float64))
    total = int(nslab.sum())
    area = np.empty(total)
    src = np.empty(total, dtype=np.int64)
    slab = np.empty(total, dtype=np.int64)
    mom = np.empty((total, 5)) if moments else None
    pos = 0
    for j in range(1, smax + 1):
        n_have = int(np.count_nonzero(nslab >= j))  # the polygons with a piece in slab j - 1
        n_go = int(np.count_nonzero(nslab > j))  # those that plane lo + j cuts
        cur = np.empty((nt, n_have))
        if n_go:
            cur[:, :n_go] = below(slice(0, n_go), (lo[:n_go] + j).astype(np.float64))
        cur[:, n_go:] = top[:, n_go:n_have]
        piece = cur - prev[:, :n_have]
        out = slice(pos, pos + n_have)
        area[out] = np.abs(0.5 * piece[0])
        src[out] = order[:n_have]
        slab[out] = lo[:n_have] + (j - 1)
        if moments:
            _piece_moments(piece, v0[0][:n_have], v0[1][:n_have], mom[out])
        prev = cur
        pos += n_have
    return area, parent[src], cell[src] * n + slab, mom


def _piece_moments(piece, v1, v2, out):
    """Centroid (b1, b2) and central second moments per unit area of pieces from their
    shoelace sums ``piece`` (6, N) about their polygon's vertex 0 = (v1, v2), into ``out``."""
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = 1.0 / piece[0]
        c1 = piece[1] * inv / 3.0
        c2 = piece[2] * inv / 3.0
        inv /= 12.0
        out[:, 0] = c1 + v1
        out[:, 1] = c2 + v2
        out[:, 2] = piece[3] * inv - c1 * c1
        out[:, 3] = piece[4] * inv - c1 * c2
        out[:, 4] = piece[5] * inv - c2 * c2
    # a piece's sums are differences of its polygon's sums below two planes, so a piece of
    # ~1e-12 of its face's area carries their rounding over its own tiny area: its centroid
    # can land outside the face (7e-5 in barycentric for a 1e-6 sliver of a unit triangle).
    # The exact centroid of a piece of a triangle lies in it: put it back on the triangle.
    b = out[:, :2]
    np.clip(b, 0.0, 1.0, out=b)
    over = b.sum(axis=1)
    far = np.flatnonzero(over > 1.0)
    if len(far):
        b[far] /= over[far, None]



def _stack_padded(parts, alive=None):
    """Concatenate padded polygon arrays of different widths (padding repeats column 0),
    keeping the rows ``alive`` of each part if given."""
    if alive is not None:
        parts = [a[m] if not m.all() else a for a, m in zip(parts, alive)]
    w = max(a.shape[1] for a in parts)
    out = np.empty((sum(len(a) for a in parts), w))
    pos = 0
    for a in parts:
        n, aw = a.shape
        out[pos:pos + n, :aw] = a
        if aw < w:
            out[pos:pos + n, aw:] = a[:, :1]
        pos += n
    return out


def _widen(a, width):
    """Padded polygons ``a`` (N, w) at ``width`` columns (padding repeats column 0)."""
    w = a.shape[1]
    if w == width:
        return a
    out = np.empty((len(a), width))
    out[:, :w] = a
    out[:, w:] = a[:, :1]
    return out


def _split(b1, b2, count, coef, plane, below=True, above=True):
    """Split padded convex polygons by the plane ``x = plane`` (one per polygon).

    Returns ``[(b1, b2, count)]`` for the part with x <= plane (if ``below``) and the part with
    x >= plane (if ``above``), padded with copies of their first vertex and as wide as their
    longest (a convex polygon cut by a plane gains at most one vertex per side). Each edge
    emits its start vertex to the side(s) it lies on, then the crossing point to both sides
    when it strictly crosses; a vertex on the plane goes to both sides and makes no crossing,
    so no duplicates appear.
    """
    npoly, width = b1.shape
    d = coef[:, 1:2] * b1  # (c0 + c1 b1) + c2 b2 - plane, in place, in the order as written
    d += coef[:, :1]
    d += coef[:, 2:3] * b2
    d -= plane[:, None]
    # the next vertex of every slot: padding repeats vertex 0, so a plain cyclic shift works
    dn = np.empty_like(d); dn[:, :-1] = d[:, 1:]; dn[:, -1] = d[:, 0]
    neg, pos = d < 0, d > 0
    negn = np.empty_like(neg); negn[:, :-1] = neg[:, 1:]; negn[:, -1] = neg[:, 0]
    posn = np.empty_like(pos); posn[:, :-1] = pos[:, 1:]; posn[:, -1] = pos[:, 0]
    cross = (neg & posn) | (pos & negn)
    t = d - dn
    with np.errstate(invalid="ignore", divide="ignore"):
        np.divide(d, t, out=t)
    np.copyto(t, 0.0, where=~cross)
    # the candidates and the compaction work on (W, 2, N) transposes: their row ops (the
    # cumsum over slots above all) then run over contiguous rows instead of strided columns
    tT = np.ascontiguousarray(t.T)
    cand = []
    for b in (b1, b2):
        bT = b.T
        c2 = np.empty((width, 2, npoly))
        c2[:, 0] = bT
        c2[:-1, 1] = bT[1:]
        c2[-1, 1] = bT[0]
        c2[:, 1] -= c2[:, 0]
        c2[:, 1] *= tT
        c2[:, 1] += c2[:, 0]
        cand.append(c2.ravel())
    validT = np.arange(width)[:, None] < count[None, :]
    crossT = cross.T
    sides = []
    for want, on_side in ((below, ~pos), (above, ~neg)):
        if not want:
            continue
        emit = np.empty((width, 2, npoly), dtype=bool)
        np.logical_and(validT, on_side.T, out=emit[:, 0])
        emit[:, 1] = crossT
        emit = emit.reshape(2 * width, npoly)
        slot = emit.astype(np.int64)
        for j in range(1, 2 * width):
            slot[j] += slot[j - 1]
        k = slot[-1].copy()
        kmax = max(int(k.max()), 3) if npoly else 3
        # compact the emitted candidates to the front, in order: the i-th emitted one goes to
        # column i - 1, the others to a spare column kmax (a scatter with unique targets
        # but that one; no sort). Padding then repeats the first vertex.
        slot -= 1 + kmax  # emitted: slot - 1; the others: kmax (integer arithmetic, exact)
        slot *= emit
        slot += (np.arange(npoly) * (kmax + 1) + kmax)[None, :]
        slot = slot.ravel()
        out = []
        first = np.arange(kmax)[None, :] >= k[:, None]
        for c in cand:
            o = np.zeros(npoly * (kmax + 1))
            o[slot] = c
            o = o.reshape(npoly, kmax + 1)[:, :kmax]
            for j in range(1, kmax):  # padding repeats the first vertex, in place, by column
                np.copyto(o[:, j], o[:, 0], where=first[:, j])
            out.append(o)
        sides.append((out[0], out[1], k))
    return sides
