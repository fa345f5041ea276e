"""Exact clipping of triangles against the voxel grid (method §3.1.2, steps 0-1).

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
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .grid import Grid
from .jobs import Progress, run
from .mesh import Mesh
from .tolerances import DEGENERATE_AREA_REL, PIECE_AREA_REL, SNAP_VOXEL

#: Faces clipped per batch: bounds the padded arrays (~50 MB per batch at 9 vertices).
BATCH_FACES = 1 << 16


@dataclass
class SubPolygons:
    """The clipped pieces, sorted by voxel (stable, then by parent face).

    voxel          : (M,) int64    linear voxel index (core.grid C-order)
    area           : (M,) float64  world-space area
    face           : (M,) int64    parent triangle in the mesh
    normal         : (M, 3) float64 unit normal of the parent face
    centroid_bary  : (M, 3) float64 area centroid in the parent's barycentric coordinates
    vertex_offsets : (M+1,) int64 or None   piece i's vertices are rows offsets[i]:offsets[i+1]
    vertex_bary    : (T, 3) float64 or None barycentric coordinates of the pieces' vertices
    """

    grid: Grid
    voxel: np.ndarray
    area: np.ndarray
    face: np.ndarray
    normal: np.ndarray
    centroid_bary: np.ndarray
    vertex_offsets: np.ndarray | None
    vertex_bary: np.ndarray | None
    n_faces: int  # faces in the input mesh
    dropped_faces: int  # degenerate faces dropped before clipping
    outside_faces: int  # faces entirely outside the grid
    area_in: float  # total area of the non-degenerate input faces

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


def clip_mesh(mesh: Mesh, grid: Grid, with_vertices: bool = True) -> SubPolygons:
    """Clip every face of ``mesh`` to ``grid``. See :func:`iter_clip`."""
    return run(iter_clip(mesh, grid, with_vertices))


def iter_clip(mesh: Mesh, grid: Grid, with_vertices: bool = True):
    """Generator form of :func:`clip_mesh`: yields Progress per batch, returns SubPolygons."""
    mesh.validate()
    tri_world = mesh.triangles()
    cross = np.cross(tri_world[:, 1] - tri_world[:, 0], tri_world[:, 2] - tri_world[:, 0])
    double_area = np.linalg.norm(cross, axis=1)
    edges = tri_world - np.roll(tri_world, 1, axis=1)
    longest_sq = np.max(np.einsum("fij,fij->fi", edges, edges), axis=1)
    good = double_area > 2 * DEGENERATE_AREA_REL * longest_sq
    good_idx = np.flatnonzero(good)
    normals = np.zeros_like(cross)
    normals[good] = cross[good] / double_area[good, None]
    dims = np.asarray(grid.dims, dtype=np.int64)

    parts = []
    outside = 0
    nbatch = max(1, -(-len(good_idx) // BATCH_FACES))
    for b in range(nbatch):
        faces = good_idx[b * BATCH_FACES:(b + 1) * BATCH_FACES]
        u = grid.to_voxel_units(tri_world[faces])
        nearest = np.round(u)
        u = np.where(np.abs(u - nearest) <= SNAP_VOXEL, nearest, u)
        piece, n_out = _clip_batch(u, faces, dims, with_vertices)
        parts.append(piece)
        outside += n_out
        yield Progress((b + 1) / nbatch, f"clipping faces {min((b + 1) * BATCH_FACES, len(good_idx))}/{len(good_idx)}")

    voxel = np.concatenate([p[0] for p in parts])
    face = np.concatenate([p[1] for p in parts])
    bary_area = np.concatenate([p[2] for p in parts])
    centroid = np.concatenate([p[3] for p in parts])
    order = np.lexsort((face, voxel))
    voxel, face, bary_area, centroid = voxel[order], face[order], bary_area[order], centroid[order]
    offsets = vbary = None
    if with_vertices:
        counts = np.concatenate([p[4] for p in parts])
        verts = np.concatenate([p[5] for p in parts])
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        counts = counts[order]
        # gather each piece's vertex rows in the new order
        rows = np.repeat(starts[order] - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
        vbary = verts[rows + np.arange(int(counts.sum()))]
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return SubPolygons(
        grid=grid,
        voxel=voxel,
        area=bary_area * double_area[face],
        face=face,
        normal=normals[face],
        centroid_bary=centroid,
        vertex_offsets=offsets,
        vertex_bary=vbary,
        n_faces=mesh.n_faces,
        dropped_faces=int((~good).sum()),
        outside_faces=int(outside),
        area_in=float(0.5 * double_area[good].sum()),
    )


def _clip_batch(u: np.ndarray, faces: np.ndarray, dims: np.ndarray, with_vertices: bool):
    """Clip triangles ``u`` (B, 3, 3) in voxel units. Returns the pieces as
    (voxel, face, barycentric area, centroid bary, vertex counts, vertex bary) and the number
    of faces wholly outside the grid.

    Polygons are carried as the (b1, b2) barycentrics of their vertices only, padded to the
    most vertices a triangle can have after the three axes (3 + 2 per axis = 9); a vertex's
    coordinate along an axis is affine in (b1, b2), which keeps the arrays small.
    """
    lo = np.floor(u.min(axis=1))
    hi = np.maximum(np.ceil(u.max(axis=1)) - 1, lo)
    inside_grid = np.all((u.max(axis=1) >= 0) & (u.min(axis=1) <= dims), axis=1)
    n_outside = int((~inside_grid).sum())
    single = inside_grid & np.all((lo == hi) & (lo >= 0) & (lo < dims), axis=1)

    # Faces inside one voxel: the whole triangle is the piece.
    s_ijk = lo[single].astype(np.int64)
    n_single = int(single.sum())
    out_voxel = [(s_ijk[:, 0] * dims[1] + s_ijk[:, 1]) * dims[2] + s_ijk[:, 2]]
    out_face = [faces[single]]
    out_area = [np.full(n_single, 0.5)]
    out_centroid = [np.full((n_single, 3), 1.0 / 3.0)]
    out_counts = [np.full(n_single, 3, dtype=np.int64)]
    out_verts = [np.tile(np.eye(3), (n_single, 1))] if with_vertices else []

    multi = np.flatnonzero(inside_grid & ~single)
    if len(multi):
        tri = u[multi]
        # coordinate along axis a of barycentrics (b1, b2): c0[a] + b1 * c1[a] + b2 * c2[a]
        coef = np.stack([tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]], axis=1)
        poly = np.zeros((len(multi), 3, 2))
        poly[:, 1, 0] = 1.0
        poly[:, 2, 1] = 1.0
        count = np.full(len(multi), 3, dtype=np.int64)
        parent = np.arange(len(multi))
        ijk = np.zeros((len(multi), 3), dtype=np.int64)
        for axis in range(3):
            poly, count, parent, ijk = _split_axis(poly, count, parent, ijk, coef[:, :, axis],
                                                   int(dims[axis]), axis)
        bary_area, centroid = _bary_area_centroid(poly, count)
        keep = 2.0 * bary_area > PIECE_AREA_REL  # fraction of the parent (area 1/2 here)
        poly, count, parent, ijk = poly[keep], count[keep], parent[keep], ijk[keep]
        out_voxel.append((ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2])
        out_face.append(faces[multi][parent])
        out_area.append(bary_area[keep])
        out_centroid.append(centroid[keep])
        out_counts.append(count)
        if with_vertices:
            valid = np.arange(poly.shape[1])[None, :] < count[:, None]
            b = poly[valid]
            out_verts.append(np.column_stack([1.0 - b[:, 0] - b[:, 1], b]))

    if with_vertices:
        counts, verts = np.concatenate(out_counts), np.concatenate(out_verts)
    else:
        counts = verts = None
    return (np.concatenate(out_voxel), np.concatenate(out_face), np.concatenate(out_area),
            np.concatenate(out_centroid), counts, verts), n_outside


def _split_axis(poly, count, parent, ijk, coef, n, axis):
    """Split polygons along one axis into per-slab pieces and set ``ijk[:, axis]``.

    A polygon spanning slabs lo..hi is cut at plane lo+1 into the piece of slab lo and a
    remainder, the remainder at lo+2, and so on: one split per cut, each producing both sides
    at once. Parts outside the grid are cut off first. ``coef`` (Q, 3): the axis coordinate is
    ``coef[q, 0] + b1 coef[q, 1] + b2 coef[q, 2]`` for polygons of parent q. The output is
    two vertices wider than the input (a piece between two cuts gains at most two).
    """
    width = poly.shape[1]
    valid = np.arange(width)[None, :] < count[:, None]
    c = coef[parent]
    coord = c[:, :1] + c[:, 1:2] * poly[:, :, 0] + c[:, 2:3] * poly[:, :, 1]
    mn = np.where(valid, coord, np.inf).min(axis=1)
    mx = np.where(valid, coord, -np.inf).max(axis=1)
    lo = np.floor(mn)
    hi = np.maximum(np.ceil(mx) - 1, lo)
    lo = np.clip(lo, 0, n - 1).astype(np.int64)
    hi = np.clip(hi, 0, n - 1).astype(np.int64)
    needs_cut = (hi > lo) | (mn < lo) | (mx > hi + 1)
    out_w = width + 2
    keep = ~needs_cut
    polys = [_pad(poly[keep], out_w)]
    counts = [count[keep]]
    parents = [parent[keep]]
    ijks = [ijk[keep]]
    ijks[0][:, axis] = lo[keep]

    cut = np.flatnonzero(needs_cut)
    p, k, q, cell = _pad(poly[cut], out_w), count[cut], parent[cut], ijk[cut]
    slab, last = lo[cut], hi[cut]
    below_grid = mn[cut] < slab
    if below_grid.any():
        _, above = _split(p[below_grid], k[below_grid], coef[q[below_grid]], slab[below_grid])
        p[below_grid], k[below_grid] = above
    above_grid = mx[cut] > last + 1
    if above_grid.any():
        below, _ = _split(p[above_grid], k[above_grid], coef[q[above_grid]], last[above_grid] + 1)
        p[above_grid], k[above_grid] = below
    while len(p):
        done = slab == last
        if done.any():
            # the remainder lies in its last slab: it is the final piece
            polys.append(p[done]); counts.append(k[done]); parents.append(q[done])
            cell_done = cell[done]
            cell_done[:, axis] = slab[done]
            ijks.append(cell_done)
            go = ~done
            p, k, q, cell, slab, last = p[go], k[go], q[go], cell[go], slab[go], last[go]
            if not len(p):
                break
        (bp, bk), (ap, ak) = _split(p, k, coef[q], slab + 1)
        polys.append(bp); counts.append(bk); parents.append(q)
        cell_b = cell.copy()
        cell_b[:, axis] = slab
        ijks.append(cell_b)
        p, k, slab = ap, ak, slab + 1
    poly = np.concatenate(polys)
    count = np.concatenate(counts)
    alive = count >= 3
    return (poly[alive], count[alive], np.concatenate(parents)[alive],
            np.concatenate(ijks)[alive])


def _pad(poly, width):
    if poly.shape[1] == width:
        return poly.copy()
    out = np.zeros((len(poly), width, poly.shape[2]))
    out[:, :poly.shape[1]] = poly
    return out


def _split(poly, count, coef, plane):
    """Split padded convex polygons by the plane ``x = plane`` (one per polygon).

    Returns ``((below, count), (above, count))``: the parts with x <= plane and x >= plane,
    same width as the input (a convex polygon cut by a plane gains at most one vertex per
    side and the inputs always have a spare slot). Each edge emits its start vertex to the
    side(s) it lies on, then the crossing point to both sides when it strictly crosses; a
    vertex on the plane goes to both sides and makes no crossing, so no duplicates appear.
    """
    npoly, width, _ = poly.shape
    idx = np.arange(width)
    valid = idx[None, :] < count[:, None]
    nxt = np.where(idx[None, :] + 1 < count[:, None], idx[None, :] + 1, 0)
    x = coef[:, :1] + coef[:, 1:2] * poly[:, :, 0] + coef[:, 2:3] * poly[:, :, 1]
    d = x - plane[:, None]
    dn = np.take_along_axis(d, nxt, axis=1)
    cross = valid & (((d < 0) & (dn > 0)) | ((d > 0) & (dn < 0)))
    bn = np.take_along_axis(poly, nxt[:, :, None], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(cross, d / (d - dn), 0.0)
    cand = np.stack([poly, poly + t[:, :, None] * (bn - poly)], axis=2).reshape(npoly, 2 * width, 2)
    sides = []
    for on_side in (valid & (d <= 0), valid & (d >= 0)):
        emit = np.stack([on_side, cross], axis=2).reshape(npoly, 2 * width)
        # compact the emitted candidates to the front, in order (a stable sort of the mask
        # is ~4x faster than nonzero + scatter here)
        pick = np.argsort(~emit, axis=1, kind="stable")[:, :width]
        sides.append((np.take_along_axis(cand, pick[:, :, None], axis=1), emit.sum(axis=1)))
    return sides


def _bary_area_centroid(poly, count):
    """Area in barycentric (b1, b2) space, where the whole parent triangle has area 1/2, and
    the area centroid in barycentrics (b0, b1, b2), of padded polygons."""
    width = poly.shape[1]
    b0 = poly[:, :1]
    e1 = poly[:, 1:width - 1] - b0
    e2 = poly[:, 2:width] - b0
    tri_area = 0.5 * (e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0])
    fan_valid = (np.arange(1, width - 1)[None, :] + 1) < count[:, None]
    tri_area = np.where(fan_valid, tri_area, 0.0)
    area = tri_area.sum(axis=1)
    tri_centroid = (b0 + poly[:, 1:width - 1] + poly[:, 2:width]) / 3.0
    with np.errstate(invalid="ignore", divide="ignore"):
        c12 = (tri_area[:, :, None] * tri_centroid).sum(axis=1) / area[:, None]
    centroid = np.column_stack([1.0 - c12[:, 0] - c12[:, 1], c12])
    return np.abs(area), centroid
