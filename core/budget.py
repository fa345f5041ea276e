"""Memory budgets: every allocation that grows with the input is estimated, and refused with
one line, before it happens.

Four estimates, each an upper bound on the *extra* peak resident memory of one operation
(beyond the interpreter and the inputs already in memory), checked by ``bench/memory.py``
against the measured peak RSS on the sample tree, the real assets and adversarial inputs:

* :func:`estimate_memory` -- a bake (clip, registration, sheets, and the save of the pair);
* :func:`estimate_clip` -- the clipper alone (``python -m core clip``, ``core.clip.clip_mesh``);
* :func:`estimate_render` -- a render: the image times its samples, the rays in flight, the
  dense box of the active voxels and the per-voxel shading;
* :func:`estimate_load` -- reading a texture pair, from the sizes its sidecar *declares*
  (checked against the voxel count and the file size first), before anything is inflated.

The budget is ``memory_budget`` bytes when given (it must be a finite number > 0), else half
the physical memory (:func:`default_budget`).
"""
from __future__ import annotations

import math
import os

import numpy as np

from .clip import BATCH_FACES as _BATCH_FACES  # the clipper's batches, as it forms them
from .errors import InputError
from .jobs import THREADS
from .tolerances import MAX_COORDINATE


def physical_memory() -> int:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 8 << 30


def default_budget() -> int:
    return physical_memory() // 2


def resolve_budget(budget) -> int:
    """Bytes: ``budget`` itself if it is a finite number > 0, the default when None."""
    if budget is None:
        return default_budget()
    if isinstance(budget, bool) or not isinstance(budget, (int, float, np.integer, np.floating)) \
            or not math.isfinite(budget) or budget <= 0:
        raise InputError(f"the memory budget must be a number of bytes > 0, got {budget!r}")
    return int(budget)


def fmt_bytes(n: float) -> str:
    """Bytes with a unit that keeps three significant digits (never "0.0 GiB")."""
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} bytes"


def refuse_over(peak: float, budget, what: str, fix: str) -> None:
    """Raise InputError "``what`` would need about X, over the budget of Y; ``fix``" when the
    estimated ``peak`` exceeds ``budget`` (bytes or None for the default)."""
    budget = resolve_budget(budget)
    if not peak <= budget:  # (NaN refuses too)
        raise InputError(f"{what} would need about {fmt_bytes(peak)}, over the budget of "
                         f"{fmt_bytes(budget)}; {fix}")


def check_coordinates(vertices, what: str = "the mesh") -> None:
    """Refuse coordinates beyond ``MAX_COORDINATE`` before any geometry is computed on them
    (squared lengths and areas would overflow to inf; see core.tolerances)."""
    v = np.asarray(vertices)
    if v.size:
        top = float(np.max(np.abs(v)))
        if not top <= MAX_COORDINATE:
            raise InputError(f"{what} has coordinates up to {top:.3g}, beyond the supported "
                             f"{MAX_COORDINATE:g}; scale it down (--scale)")


# -- bake and clip ----------------------------------------------------------------------------

#: Peak bytes per (estimated) sub-polygon and per (estimated) active voxel, from the bake's
#: measured peak RSS (bench/memory.py): pieces carry their key, area, face, the registration's
#: per-piece arrays and the clip's batch results; voxels the texture and the save.
PIECE_BYTES = 130.0
VOXEL_BYTES = 150.0
#: The basic type's dense spheres per voxel and direction.
BASIC_BYTES_PER_DIRECTION = 144.0
#: Per face: its geometry, the twin-merged and merge-ordered copies of the mesh's arrays.
FACE_BYTES = 300.0
#: The clipper's per-batch working set per face of the batch (the padded (N, W) arrays).
BATCH_FACE_BYTES = 2000.0
#: The clipper's last axis (core.clip._last_axis_areas) holds, per batch, an
#: (N polygons x (max slabs + 1)) float64 table of areas below each plane and a difference of it
#: (plus a mask): bytes per cell of that table.
LAST_AXIS_BYTES = 24.0
#: OpenVDB's trees in the save: a leaf node (8^3 voxels) of the three grids (float, Vec3s,
#: int32: 512 x 20 bytes, masks, node tables; 12.3 KB measured with one voxel per leaf) per
#: leaf holding an active voxel, plus the six float grids of core.sggx (512 x 24 bytes and
#: their masks: computed from the three grids' figure, not measured on its own).
VDB_LEAF_BYTES = 12_500.0 + 12_800.0
#: Piece outlines (~8 barycentric vertices of 32 bytes): ``clip_mesh``'s default
#: ``with_vertices`` (the bake never builds them).
OUTLINE_BYTES = 8 * 32.0
#: Per piece of a textured mesh: its centroid and second moments from the clipper (40 B and
#: their scatter into the sorted order), the float32 tint and the lookups' colour and alpha
#: (core.surfels, core.texture_lookup): bush at 128^3 peaked ~100 B a piece above the same
#: bake untextured (bench/textured.py rss).
TEXTURE_PIECE_BYTES = 120.0
#: Per texel of each distinct image: its float32 RGBA mip pyramid (4/3 of the texels, 16 B
#: each) beside its premultiplied copy and the level being built.
PYRAMID_TEXEL_BYTES = 48.0
#: The texture lookups' working set per thread (the taps of one block of pieces).
LOOKUP_THREAD_BYTES = 8 * 2**20
#: Loaded on first use by a bake, render or load in a fresh process: OpenVDB's library (31 MB
#: measured), thread pools, NumPy's scratch.
FIXED_BYTES = 40 * 2**20
#: Per-corner colours (Mesh.colors): the clip then keeps piece centroids and cuts the last
#: axis as polygons; the centroids, the corner colours gathered per piece, their interpolation
#: and the tint (the sample tree at 128^3: +92 MB of peak for 1.16M pieces, ~80 B each).
COLOUR_PIECE_BYTES = 120.0
#: core.correlation: per voxel its (7,) depth sums, mean depths and omega in float64 while
#: they are concatenated, ~170 bytes (the per-piece work runs in blocks).
CORRELATION_VOXEL_BYTES = 170.0
#: core.sheets: ~8 int64 arrays over the 3F face edges.
SHEET_FACE_BYTES = 3 * 8 * 8.0
#: The clip command's pieces: key, area, centroid and their sorted copies.
CLIP_PIECE_BYTES = 120.0


def _pieces(geometry, h: float, n_faces: int) -> float:
    """Sub-polygons of a clip: a triangle of area A and perimeter P in voxels of edge h is
    cut into about 1 + P/h + 2A/h^2 pieces (a crossing grows with length along one axis, a
    face with its area; 1.2-1.3x the true count on the sample trees). Computed in voxel units
    so that tiny voxels do not underflow."""
    area = float(np.sum(geometry.area / h / h))
    perimeter = float(np.sum(geometry.perimeter / h))
    return float(n_faces + perimeter + 2.0 * area)


#: A batch whose quick last-axis bound (from face areas, perimeters and normals) stays below
#: this is not bounded more tightly from its vertices (which costs ~8% of a bake).
REFINE_BYTES = 32 * 2**20


def _last_axis_cells(mesh, grid, geometry) -> float:
    """The clipper's largest per-batch last-axis tables, summed over the batches its threads
    hold at once: per batch, the polygons entering the last axis (at most the xy columns a
    triangle meets: its projected area + 2 (wx + wy) + 4, the triangle grown by one cell each
    way, and at most its bounding box's) times the batch's largest slab count + 1 (over one
    unit column a plane z = a x + b y + c rises |a| + |b|, so its piece there spans at most
    floor(|a| + |b|) + 2 slabs, and never more than the face's own). Batches are formed as
    core.clip forms them (consecutive good faces).

    First bounded from the face geometry alone (wx + wy <= the perimeter, the face's slabs
    <= half the perimeter + 2); the batches where that bound is large are bounded again from
    their vertices (faces within one voxel or outside the grid add nothing)."""
    good_idx = np.flatnonzero(geometry.good)
    if not len(good_idx):
        return 0.0
    h, dims = grid.h, np.asarray(grid.dims, dtype=np.float64)
    n = np.abs(geometry.normal[good_idx])
    P = geometry.perimeter[good_idx] / h
    columns = geometry.area[good_idx] / h / h * n[:, 2] + 2.0 * P + 4.0
    with np.errstate(divide="ignore", invalid="ignore"):
        rise = np.where(n[:, 2] > 0, (n[:, 0] + n[:, 1]) / n[:, 2], np.inf)
    slabs = np.minimum(np.minimum(0.5 * P + 2.0, np.floor(rise) + 2.0), dims[2])
    starts = np.arange(0, len(good_idx), _BATCH_FACES)
    cells = np.add.reduceat(columns, starts) * (np.maximum.reduceat(slabs, starts) + 1.0)
    for b in np.flatnonzero(cells * LAST_AXIS_BYTES > REFINE_BYTES):
        cells[b] = min(cells[b], _batch_cells(mesh, grid, good_idx[starts[b]:starts[b] + _BATCH_FACES]))
    return float(np.sort(cells)[::-1][:THREADS].sum())  # the batches held at once


def _batch_cells(mesh, grid, faces) -> float:
    """:func:`_last_axis_cells`'s bound for one batch, from its vertices."""
    dims = np.asarray(grid.dims, dtype=np.float64)
    u = grid.to_voxel_units(mesh.vertices[mesh.faces[faces]])
    u0, u1, u2 = u[:, 0], u[:, 1], u[:, 2]  # (corner by corner: short-axis reductions are slow)
    umin = np.minimum(np.minimum(u0, u1), u2)
    umax = np.maximum(np.maximum(u0, u1), u2)
    lo = np.floor(umin)
    hi = np.maximum(np.ceil(umax) - 1, lo)
    inside = np.all((umax >= 0) & (umin <= dims), axis=1)
    single = np.all((lo == hi) & (lo >= 0) & (lo < dims), axis=1)
    m = np.flatnonzero(inside & ~single)
    if not len(m):
        return 0.0
    u0, u1, u2, lo, hi, umin, umax = u0[m], u1[m], u2[m], lo[m], hi[m], umin[m], umax[m]
    n = np.clip(hi, 0, dims - 1) - np.clip(lo, 0, dims - 1) + 1
    e1, e2 = u1 - u0, u2 - u0
    cz = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]  # twice the xy-projected area
    w = umax - umin
    columns = np.minimum(n[:, 0] * n[:, 1], 0.5 * np.abs(cz) + 2.0 * (w[:, 0] + w[:, 1]) + 4.0)
    cx = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
    cy = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        rise = np.where(cz != 0, (np.abs(cx) + np.abs(cy)) / np.abs(cz), np.inf)
    slabs = np.minimum(n[:, 2], np.floor(rise) + 2.0)
    return float(columns.sum()) * (float(slabs.max()) + 1.0)


def _texture_lookup(mesh) -> float:
    """Peak bytes of the textures' lookups beyond the per-piece terms (core.surfels): one mip
    pyramid per distinct image, and each thread's block of taps."""
    from .jobs import THREADS

    images = {id(m.image): np.asarray(m.image) for m in mesh.materials if m.image is not None}
    texels = sum(float(im.shape[0]) * float(im.shape[1]) for im in images.values())
    return texels * PYRAMID_TEXEL_BYTES + THREADS * LOOKUP_THREAD_BYTES


def estimate_memory(mesh, grid, settings, geometry=None, pieces=None) -> tuple:
    """(estimated sub-polygons, estimated peak bytes) of baking ``mesh`` on ``grid`` with
    ``settings`` (core.bake.BakeSettings), the save of the pair included.

    Terms: a fixed part (libraries a first bake loads), per face (geometry and the mesh
    copies), per piece, per active voxel (bounded by
    the pieces and the grid, which overestimates them), the clipper's batches (per face, and
    its last axis' N x slabs table, :func:`_last_axis_cells`), OpenVDB's leaves in the save,
    the basic type's spheres, textured meshes' piece moments and mip pyramids, the sheets' edge
    arrays, per-corner colours. ``mesh`` must be the mesh as it will be clipped (the bake calls this after the
    twin merge and the merge order); ``geometry``: ``mesh.face_geometry()`` when the caller
    has it.
    """
    g = mesh.face_geometry() if geometry is None else geometry
    F = len(mesh.faces)
    if pieces is None:
        pieces = _pieces(g, grid.h, F)
    voxels = min(pieces, float(grid.size))
    # OpenVDB leaves (8^3 voxels) holding an active voxel: at most the pieces of a clip by
    # 8-voxel cells, the grid's leaves, and the voxels
    leaves = min(voxels, _pieces(g, 8.0 * grid.h, F),
                 float(np.prod([-(-d // 8) for d in grid.dims], dtype=np.float64)))
    peak = (FIXED_BYTES + pieces * PIECE_BYTES + voxels * VOXEL_BYTES + F * FACE_BYTES
            + min(F, _BATCH_FACES) * BATCH_FACE_BYTES * 2
            + _last_axis_cells(mesh, grid, g) * LAST_AXIS_BYTES
            + leaves * VDB_LEAF_BYTES)
    if mesh.uvs is not None and any(m.image is not None for m in mesh.materials):
        peak += pieces * TEXTURE_PIECE_BYTES + _texture_lookup(mesh)
    if getattr(mesh, "colors", None) is not None:
        peak += pieces * COLOUR_PIECE_BYTES
    if settings.kind == "basic":
        peak += voxels * (settings.points or 24) * BASIC_BYTES_PER_DIRECTION
    correlated = getattr(settings, "model", "plain") == "correlated"
    if settings.sheets or correlated:  # (the correlated model groups pieces by sheet too)
        peak += F * SHEET_FACE_BYTES
    if correlated:
        peak += voxels * CORRELATION_VOXEL_BYTES
    return pieces, peak


def estimate_clip(mesh, grid, geometry=None) -> tuple:
    """(estimated sub-polygons, estimated peak bytes) of ``core.clip.clip_mesh`` with its
    defaults (vertices and centroids: every axis cuts polygons, no last-axis table)."""
    g = mesh.face_geometry() if geometry is None else geometry
    F = len(mesh.faces)
    pieces = _pieces(g, grid.h, F)
    peak = (pieces * (CLIP_PIECE_BYTES + OUTLINE_BYTES) + F * FACE_BYTES
            + min(F, _BATCH_FACES) * BATCH_FACE_BYTES * 2)
    return pieces, peak


def check_clip(mesh, grid, budget=None, geometry=None) -> None:
    """Refuse a clip whose estimate exceeds the budget."""
    check_coordinates(mesh.vertices)
    pieces, peak = estimate_clip(mesh, grid, geometry)
    refuse_over(peak, budget, f"this clip (~{pieces:.3g} sub-polygons on a "
                f"{'x'.join(map(str, grid.dims))} grid)", "lower the resolution")


# -- render -----------------------------------------------------------------------------------

#: Per ray (pixel x sample): its image position (2 float64), colour and transmittance, the
#: image before the samples are averaged, and the stratified jitter's temporaries.
RAY_BYTES = 112.0
#: Per ray in flight (a chunk): origins, directions, box entry, the DDA's state.
CHUNK_RAY_BYTES = 600.0
#: Per cell of the active voxels' padded box: the march table (4 float32 + 4 per hot-spot
#: light) and one light pass's dense density, sheet id and sheet share.
BOX_CELL_BYTES = 28.0
BOX_CELL_BYTES_PER_LIGHT = 16.0
#: Per active voxel: positions, directions, densities, emission, per light a few (V, 3).
RENDER_VOXEL_BYTES = 400.0
RENDER_VOXEL_BYTES_PER_LIGHT = 200.0
#: Per stored point (improved: registered normals; basic: sphere directions).
RENDER_POINT_BYTES = 120.0


def estimate_render(texture, scene, samples: int = 1, chunk: int = 1 << 17,
                    hotspot=None) -> float:
    """Estimated peak bytes of rendering ``texture`` with ``scene`` (a core.scene.Scene)."""
    cam = scene.camera
    rays = float(cam.width) * float(cam.height) * float(samples)
    V = texture.n_voxels
    if V:
        ijk = texture.grid.unravel(texture.voxels)
        box = float(np.prod(ijk.max(axis=0) - ijk.min(axis=0) + 3, dtype=np.float64))
        del ijk
    else:
        box = 0.0
    lights = len(scene.lights)
    boosted = lights if hotspot is not None else 0
    points = getattr(texture, "n_points", 0) or 0
    try:
        points = float(points)
    except (TypeError, ValueError):
        points = 0.0
    return (FIXED_BYTES + rays * RAY_BYTES + min(rays, float(chunk)) * CHUNK_RAY_BYTES
            + box * (BOX_CELL_BYTES + 4.0 * 4 * boosted + BOX_CELL_BYTES_PER_LIGHT)
            + V * (RENDER_VOXEL_BYTES + RENDER_VOXEL_BYTES_PER_LIGHT * lights)
            + points * RENDER_POINT_BYTES)


def check_render(texture, scene, samples: int = 1, chunk: int = 1 << 17, hotspot=None,
                 budget=None) -> None:
    cam = scene.camera
    peak = estimate_render(texture, scene, samples, chunk, hotspot)
    refuse_over(peak, budget, f"this render ({cam.width}x{cam.height} pixels x {samples} "
                f"samples, {texture.n_voxels} active voxels)",
                "lower the resolution or the samples")


# -- load -------------------------------------------------------------------------------------

#: Decoding a stored element to the texture's float64 arrays (core.textures.*.from_arrays),
#: with the temporaries of the conversion: bytes per stored element.
DECODED_ELEMENT_BYTES = 40.0


def estimate_load(file_bytes: int, entries) -> float:
    """Estimated peak bytes of loading a sidecar of ``file_bytes`` whose table ``entries``
    (dicts with "nbytes" and "shape") declare its arrays: the file, each inflated array and
    its copy, and the decoded texture."""
    raw = float(sum(e["nbytes"] for e in entries))
    elements = float(sum(math.prod(e["shape"]) for e in entries))
    return FIXED_BYTES + float(file_bytes) + 2.0 * raw + elements * DECODED_ELEMENT_BYTES
