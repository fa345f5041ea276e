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

# the clipper's largest batches: core.clip.batch_faces makes smaller ones for small meshes, but
# they are charged at this size (which also covers peak parts not proportional to a batch:
# charged at their own size, decorativePlant at 64^3 came out at 0.95x its peak)
from .clip import BATCH_FACES as _BATCH_FACES
from .clip import LAST_AXIS_CHUNK as _LAST_AXIS_CHUNK
from .correlation import PIECE_BLOCK as _CORRELATION_BLOCK
from .errors import InputError
from .jobs import THREADS
from .shells import search_bytes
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
#: The basic type's dense spheres per voxel and direction: the sample tree (20k triangles,
#: 64^3, 96 directions) peaked at ~205 B per voxel and direction in its registration
#: (bench/memory.py, 2026-12-15: 791 MiB for 40,291 voxels; 144 B here gave 0.88 of it).
BASIC_BYTES_PER_DIRECTION = 216.0
#: Per face: its geometry, the twin-merged and merge-ordered copies of the mesh's arrays.
FACE_BYTES = 300.0
#: The clipper's per-batch working set per face of the batch (the padded (N, W) arrays).
BATCH_FACE_BYTES = 2000.0
#: Per piece, what the clipper holds until it returns: each batch's key and area, and their
#: merge (concatenated, argsort order, sorted, voxel and face, area: ~8 int64/float64), with
#: centroids and moments (M, 5) float64 when kept, the batch's copy and the sorted one.
CLIP_HELD_BYTES = 100.0
CLIP_MOMENT_BYTES = 90.0
#: The clipper's working set per piece of a batch in flight (core.clip._clip_batch), from
#: what it allocates: the last axis (core.clip._last_axis_pass) writes each piece's area,
#: source, slab and (M, 5) moments (64 B), maps them to parent and cell (24 B), the chunks are
#: concatenated (a second copy) and the zero-area pieces dropped (a third); the batch's
#: output is then keyed, sorted and gathered (~100 B); the polygons entering the last axis
#: (at most one per piece: two (N, W <= 9) float64 arrays and three int64, ~170 B) stay
#: bound meanwhile.
BATCH_PIECE_BYTES = 450.0
#: Per polygon of a last-axis chunk (core.clip.LAST_AXIS_CHUNK of them per pass): the six
#: (W + 1, N) prefix tables, the coordinates and relative vertices (N, W) and one plane's
#: crossing temporaries, W <= 9: ~2 KB.
LAST_AXIS_POLYGON_BYTES = 2048.0
#: The save's working set (core.store.save prepares both files at once, so both sides are
#: held together): per texture point (at most one per piece) the VDB side's density and
#: colour sums over the points and the sidecar's encoded copies (measured with tracemalloc:
#: 170-190 B a point on the sample tree at 64^3 and decorativePlant at 128^3 and 256^3,
#: with the SGGX fit the save no longer runs: core.directional_vdb); per voxel the three
#: grids' float32 payloads, their tree-order copies and the sidecar's per-voxel arrays
#: (~150 B measured; 350 B covers the fixed parts below a few 10^5 voxels); per leaf the
#: writer's layout (a 512-byte mask row, its packing) and buffer scatter indices (~1.3 KB).
#: The ``openvdb`` module's trees and dense slabs are no longer built.
SAVE_PIECE_BYTES = 150.0
SAVE_VOXEL_BYTES = 350.0
WRITER_LEAF_BYTES = 1536.0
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
#: core.correlation's per-piece work, per piece of a block in flight (core.bake sums it
#: beside registration, so both working sets are held at once): tracemalloc peak less what
#: it returns, one thread, the sample tree at 50^3, 430 bytes a piece of PIECE_BLOCK
#: (its F-sized inputs included).
CORRELATION_BLOCK_PIECE_BYTES = 500.0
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


def _batch_pieces(geometry, h: float) -> float:
    """Pieces of the clipper's largest batches, summed over the ones its threads clip at once
    (batches of consecutive good faces at core.clip's largest size; per face the estimate of
    :func:`_pieces`)."""
    good_idx = np.flatnonzero(geometry.good)
    if not len(good_idx):
        return 0.0
    per_face = (1.0 + geometry.perimeter[good_idx] / h
                + 2.0 * (geometry.area[good_idx] / h / h))
    per_batch = np.add.reduceat(per_face, np.arange(0, len(good_idx), _BATCH_FACES))
    return float(np.sort(per_batch)[::-1][:THREADS].sum())


#: Cells of the coarse grids :func:`_box_cells` marks (a few MB of float64 and their sums).
BOX_CELLS = 1 << 21


def _face_boxes(mesh, geometry, grid) -> tuple:
    """(lo, hi) (G, 3): the good faces' bounding boxes in voxel units (the vertices converted
    once, then gathered)."""
    faces = mesh.faces[geometry.good]
    u = grid.to_voxel_units(mesh.vertices)
    a, b, c = u[faces[:, 0]], u[faces[:, 1]], u[faces[:, 2]]
    return np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)


def _box_cells(boxes, grid, cell: int) -> float:
    """Cells of ``cell``^3 voxels that the bounding ``boxes`` (:func:`_face_boxes`) meet:
    every active voxel lies in one (a face's pieces lie in its box). One difference array over
    the coarse grid (+1/-1 at each box's corners, summed along the three axes): no loop over
    faces or cells."""
    dims = np.asarray(grid.dims, dtype=np.int64)
    n = -(-dims // cell)
    lo, hi = np.floor(boxes[0] / cell), np.floor(boxes[1] / cell)
    keep = np.all((hi >= 0) & (lo < n), axis=1)
    lo = np.clip(lo[keep], 0, n - 1).astype(np.int64)
    hi = np.clip(hi[keep], 0, n - 1).astype(np.int64) + 1  # exclusive
    if not len(lo):
        return 0.0
    m = n + 1
    size = int(np.prod(m))
    plus, minus = [], []
    for cx in (0, 1):
        for cy in (0, 1):
            for cz in (0, 1):
                key = ((hi[:, 0] if cx else lo[:, 0]) * m[1] + (hi[:, 1] if cy else lo[:, 1])) * m[2] \
                    + (hi[:, 2] if cz else lo[:, 2])
                (minus if (cx + cy + cz) % 2 else plus).append(key)
    diff = (np.bincount(np.concatenate(plus), minlength=size)
            - np.bincount(np.concatenate(minus), minlength=size)).astype(np.int32).reshape(tuple(m))
    for axis in range(3):
        np.cumsum(diff, axis=axis, out=diff)
    return float(np.count_nonzero(diff[:-1, :-1, :-1] > 0))


def _occupancy(mesh, geometry, grid) -> tuple:
    """Upper bounds on (active voxels, OpenVDB leaves of 8^3 voxels) from the faces' boxes:
    voxels by cells of the smallest edge whose grid has at most BOX_CELLS cells (times the
    voxels of a cell), leaves by cells of 8 voxels (of a multiple of 8 on huge grids)."""
    size = float(np.prod(np.asarray(grid.dims, dtype=np.float64)))
    if not np.any(geometry.good):
        return 0.0, 0.0
    edge = max(1, math.ceil((size / BOX_CELLS) ** (1.0 / 3.0)))
    while float(np.prod(-(-np.asarray(grid.dims, dtype=np.float64) // edge))) > BOX_CELLS:
        edge += 1
    boxes = _face_boxes(mesh, geometry, grid)
    voxels = min(_box_cells(boxes, grid, edge) * edge ** 3, size)
    leaf = 8 * max(1, -(-edge // 8))
    leaves = _box_cells(boxes, grid, leaf) * (leaf // 8) ** 3
    return voxels, leaves


def _texture_lookup(mesh) -> float:
    """Peak bytes of the textures' lookups beyond the per-piece terms (core.surfels): one mip
    pyramid per distinct image, and each thread's block of taps."""
    from .jobs import THREADS

    images = {id(m.image): np.asarray(m.image) for m in mesh.materials if m.image is not None}
    texels = sum(float(im.shape[0]) * float(im.shape[1]) for im in images.values())
    return texels * PYRAMID_TEXEL_BYTES + THREADS * LOOKUP_THREAD_BYTES


def estimate_memory(mesh, grid, settings, geometry=None, pieces=None) -> tuple:
    """(estimated sub-polygons, estimated peak bytes) of baking ``mesh`` on ``grid`` with
    ``settings``: the largest phase of :func:`bake_phases`."""
    pieces, phases = bake_phases(mesh, grid, settings, geometry, pieces)
    return pieces, max(phases.values())


def bake_phases(mesh, grid, settings, geometry=None, pieces=None) -> tuple:
    """(estimated sub-polygons, {phase: estimated peak bytes}) of baking ``mesh`` on ``grid`` with
    ``settings`` (core.bake.BakeSettings), the save of the pair included.

    The peak is the largest of three phases', which do not overlap (the clipper's batch
    working sets are freed before registration, the pieces before the pair is written); each
    has a fixed part (libraries a first bake loads) and per face (geometry, mesh copies):

    * the clip: the pieces it holds and merges (with their moments when textured, extent or
      coloured), its batches in flight (per face, per piece of the batches,
      :func:`_batch_pieces`, and the last axis' chunk tables), and the thin-shell search
      beside it (core.shells.search_bytes; held into registration's texture lookup too);
    * registration: per piece, per active voxel (bounded by the pieces and by the voxels the
      faces' bounding boxes meet, :func:`_occupancy`, which overestimates them), the basic type's spheres, textured meshes' piece lookups and mip
      pyramids, per-corner colours, the sheets' edge arrays, the correlated model's
      per-voxel sums;
    * the save: the texture (per voxel, the basic type's spheres, the correlated model's
      arrays), what the two files' preparation holds at once (per point, per voxel, per
      leaf of the VDB writer) and the SGGX fit's blocks.

    ``mesh`` must be the mesh as it will be clipped (the bake calls this after the twin merge
    and the merge order); ``geometry``: ``mesh.face_geometry()`` when the caller has it.
    """
    g = mesh.face_geometry() if geometry is None else geometry
    F = len(mesh.faces)
    if pieces is None:
        pieces = _pieces(g, grid.h, F)
    # active voxels: at most the pieces and the voxels the faces' boxes meet; OpenVDB leaves
    # (8^3 voxels) holding one: at most those, the pieces of a clip by 8-voxel cells, and the
    # leaves the boxes meet
    box_voxels, box_leaves = _occupancy(mesh, g, grid)
    voxels = min(pieces, float(grid.size), box_voxels)
    leaves = min(voxels, _pieces(g, 8.0 * grid.h, F), box_leaves)
    batch = min(F, _BATCH_FACES)
    chunk = min(batch, _LAST_AXIS_CHUNK)
    textured = mesh.textured
    colours = getattr(mesh, "colors", None) is not None
    # core.subvoxel's boxes read every piece's moments: the clip keeps them (core.bake)
    boxes = getattr(settings, "model", "plain") == "correlated" and getattr(settings, "extent",
                                                                             False)
    common = FIXED_BYTES + F * FACE_BYTES
    clip = (common + pieces * (CLIP_HELD_BYTES
                               + (CLIP_MOMENT_BYTES if textured or colours or boxes else 0))
            + batch * BATCH_FACE_BYTES * 2 + _batch_pieces(g, grid.h) * BATCH_PIECE_BYTES
            + THREADS * chunk * LAST_AXIS_POLYGON_BYTES)
    register = common + pieces * PIECE_BYTES + voxels * VOXEL_BYTES

    save = (common + voxels * (VOXEL_BYTES + SAVE_VOXEL_BYTES) + pieces * SAVE_PIECE_BYTES
            + leaves * WRITER_LEAF_BYTES)
    if textured:
        register += pieces * TEXTURE_PIECE_BYTES + _texture_lookup(mesh)
    if colours:
        register += pieces * COLOUR_PIECE_BYTES
    if settings.kind == "basic":
        spheres = voxels * (settings.points or 24) * BASIC_BYTES_PER_DIRECTION
        register += spheres
        save += spheres
    correlated = getattr(settings, "model", "plain") == "correlated"
    # the sheets (core.bake._sheet_data) are found beside the search and the clip and held
    # until registration's end: their edge arrays count in all three phases
    sheets = F * SHEET_FACE_BYTES if settings.sheets or correlated else 0.0
    register += sheets
    clip += sheets
    if correlated:
        register += voxels * CORRELATION_VOXEL_BYTES \
            + min(pieces, THREADS * _CORRELATION_BLOCK) * CORRELATION_BLOCK_PIECE_BYTES
        save += voxels * CORRELATION_VOXEL_BYTES
    if getattr(settings, "shells", True):
        two = mesh.two_sided_materials(getattr(settings, "one_sided", False))
        # the search's own bound (per face and normal-bin entry, and one block of pairs
        # whatever their number, core.shells), held beside the clip's (core.bake runs the
        # search beside the clip) and the texture lookup after it
        search = search_bytes(mesh, g, two)
        clip += search
        register += search
    phases = {"clip": clip, "register": register, "save": save}
    return pieces, phases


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
#: Per cell and hot-spot-corrected light: the march table's j, H and g columns (7 float32). The
#: correlated model boosts every light (core.render.iter_frame) without ``hotspot``.
BOX_CELL_BYTES_PER_BOOSTED = 28.0
#: The correlated model's hot-spot term on a light pass (core.render.shared_light_depth): per
#: box cell the dense [sqrt(sigma_eye / sigma_light), 1 / sheet size, mean plane (3), its
#: weight] and a copy of 1 / sheet size (float32 each).
SHARED_CELL_BYTES = 28.0
#: The correlated model's sheet continuity (core.render._runs, _sheet_run): per box cell the
#: dense main sheet (int32), its share (float32) and side (int8), beside the march table; per
#: ray in flight its run state (int32 + 2 float32) and _sheet_run's float32 temporaries.
CONTINUITY_CELL_BYTES = 9.0
CONTINUITY_RAY_BYTES = 48.0
#: The correlated model's occupied boxes (core.render._boxes, core.subvoxel): per box cell
#: the dense voxel row (int32); per active voxel its box and extinction (7 float32) and
#: view_boxes' float64 temporaries; per ray in flight _box_depth's chord temporaries.
EXTENT_CELL_BYTES = 4.0
EXTENT_VOXEL_BYTES = 200.0
EXTENT_RAY_BYTES = 160.0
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
    from . import render as _render  # (core.render imports this module)

    corr = getattr(texture, "correlation", None)
    boosted = lights if hotspot is not None or (
        corr is not None and "hotspot" in _render.CORRELATION_TERMS) else 0
    shared = bool(corr is not None and "hotspot" in _render.CORRELATION_TERMS)
    runs = bool(V and corr is not None and getattr(corr, "main", None) is not None
                and "continuity" in _render.CORRELATION_TERMS)
    extent = bool(V and corr is not None and getattr(corr, "extent", None) is not None
                  and "extent" in _render.CORRELATION_TERMS)
    points = getattr(texture, "n_points", 0) or 0
    try:
        points = float(points)
    except (TypeError, ValueError):
        points = 0.0
    return (FIXED_BYTES + rays * RAY_BYTES
            + min(rays, float(chunk)) * (CHUNK_RAY_BYTES + CONTINUITY_RAY_BYTES * runs
                                         + EXTENT_RAY_BYTES * extent)
            + box * (BOX_CELL_BYTES + BOX_CELL_BYTES_PER_BOOSTED * boosted
                     + BOX_CELL_BYTES_PER_LIGHT + SHARED_CELL_BYTES * shared
                     + CONTINUITY_CELL_BYTES * runs + EXTENT_CELL_BYTES * extent)
            + V * (RENDER_VOXEL_BYTES + RENDER_VOXEL_BYTES_PER_LIGHT * lights
                   + EXTENT_VOXEL_BYTES * extent)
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
