"""Baking: mesh -> clipped pieces -> surfels -> a texture of the chosen type.

``iter_bake`` is the one implementation; it is a job (core.jobs) so the CLI, the headless
script and the add-on's modal operator all drive the same code. Before anything large is
allocated, :func:`core.budget.estimate_memory` bounds the peak and the bake refuses with the estimate
when it exceeds the budget (default half the physical memory).
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from .budget import check_coordinates, estimate_memory, refuse_over, resolve_budget
from .clip import iter_clip
from .correlation import voxel_correlation
from .subvoxel import main_continues, occupied_boxes
from .errors import InputError
from .grid import Grid
from .jobs import Progress, run, scaled
from .mesh import FaceGeometry, Mesh
from .memory import small_pages
from .sheets import closed_bodies, edge_pairs, face_sheets, voxel_sheets
from .shells import find_shells
from .surfels import surfels_from
from .textures import KINDS, BasicTexture, ImprovedTexture, IsotropicTexture
from .textures.improved import DEFAULT_MERGE_DEG, merge_order
from .tolerances import CLOSED_PERIMETER_REL


#: The renderer's attenuation models (core.correlation): the default first.
MODELS = ("correlated", "plain")


@dataclass
class BakeSettings:
    kind: str = "improved"
    points: int | None = 24  # K for improved (None = all), N directions for basic
    m: float | None = None  # basic interpolation exponent (None = measured default)
    one_sided: bool = False
    merge_deg: float = DEFAULT_MERGE_DEG
    sheets: bool = False  # store core.sheets.VoxelSheets (the renderer's sheet correction)
    #: "correlated": store core.correlation's per-voxel clumping (the default renderer model);
    #: "plain": the method's independent exp(-rho) attenuations, nothing more
    model: str = "correlated"
    shells: bool = True  # thin two-layer shells count once (core.shells)
    #: with "correlated": also store each voxel's occupied box (core.subvoxel; the renderer's
    #: "extent" term). Off by default: measured, it moves the sample tree's far view from
    #: -4.1 to -9.1 % luminance (docs/fidelity.md, density inside a voxel)
    extent: bool = False
    memory_budget: int | None = None  # bytes (> 0); None = half the physical memory

    def check(self) -> "BakeSettings":
        if self.kind not in KINDS:
            raise InputError(f"unknown texture type {self.kind!r}; choose one of {', '.join(KINDS)}")
        if self.points is not None and (int(self.points) != self.points or self.points < 1):
            raise InputError(f"points must be an integer >= 1, got {self.points!r}")
        if self.kind == "basic" and self.points is not None and self.points < 6:
            raise InputError(f"the basic type needs at least 6 directions, got {self.points}")
        if self.m is not None and not (np.isfinite(self.m) and self.m > 0):
            raise InputError(f"m must be a positive number, got {self.m!r}")
        if self.model not in MODELS:
            raise InputError(f"unknown model {self.model!r}; choose one of {', '.join(MODELS)}")
        if not (np.isfinite(self.merge_deg) and 0 <= self.merge_deg < 90):
            raise InputError(f"merge tolerance must be in [0, 90) degrees, got {self.merge_deg!r}")
        resolve_budget(self.memory_budget)
        return self

    def params(self) -> dict:
        return {"kind": self.kind, "points": self.points, "m": self.m,
                "one_sided": self.one_sided, "merge_deg": self.merge_deg, "sheets": self.sheets,
                "model": self.model, "shells": self.shells,
                **({"extent": True} if self.extent else {})}


@dataclass
class BakeResult:
    texture: object
    stats: dict = field(default_factory=dict)


def iter_bake(mesh: Mesh, grid: Grid, settings: BakeSettings):
    """Job: bake ``mesh`` on ``grid``. Returns a :class:`BakeResult`."""
    with small_pages():  # see core.memory
        settings.check()
        mesh.validate()
        check_coordinates(mesh.vertices)
        n_input = mesh.n_faces
        # back-to-back copies of two-sided faces (how real assets fake two-sidedness) would count
        # the surface twice
        mesh, twins = mesh.merge_twin_faces()
        geometry = mesh.face_geometry()
        closed_faces = 0
        tb = time.perf_counter()
        # the faces' edge pairs, once: the meshes below only rewind or renumber faces
        pairs = edge_pairs(mesh) if settings.sheets or settings.model == "correlated" else None
        if settings.model == "correlated":
            mesh, closed_faces, pairs, rewound = _one_sided_bodies(mesh, geometry,
                                                                   settings.one_sided, pairs)
            geometry = _rewound_geometry(mesh, geometry, rewound)
        bodies_seconds = time.perf_counter() - tb  # the edge pairs and the closed bodies
        if settings.kind == "improved":
            # faces numbered in merge order: the clipper's (voxel, face) order is then already
            # registration's grouping, which skips a sort of every piece
            order, face_bins = merge_order(geometry.normal, mesh.material, settings.merge_deg)
            mesh, geometry = mesh.take_faces(order), geometry.take(order)
            pairs = None if pairs is None else pairs.take(order)
        else:
            face_bins = None
        # estimated on the faces in the order the clipper batches them (core.budget)
        pieces, peak = estimate_memory(mesh, grid, settings, geometry)
        refuse_over(peak, settings.memory_budget,
                    f"this bake (~{pieces:.3g} sub-polygons on a "
                    f"{'x'.join(map(str, grid.dims))} grid)",
                    "lower the resolution or raise the memory budget")
        # after the estimate, which charges the search's bound (per face and one block of
        # candidate pairs, core.shells.search_bytes)
        two_sided = mesh.two_sided_materials(settings.one_sided)
        # the sheets and the correlation's per-sheet data need the final mesh only: found on
        # one more thread beside the thin-shell search and the clip (whose serial parts leave
        # a core idle), collected after registration
        side_job = _SideJob(_sheet_data, mesh, geometry, pairs, settings.one_sided) \
            if settings.sheets or settings.model == "correlated" else None
        # the thin-shell search needs the final mesh only, and the clip needs nothing of it
        # (its weights scale the pieces' areas after the texture lookup): it runs beside the
        # clip on one more thread (core.budget charges both at once), and a refusal of its
        # work bound stops the clip at its next batch (one thread: it runs before the clip)
        cancel = threading.Event()
        shell_job = _SideJob(_timed, find_shells, mesh, geometry, grid.h,
                             two_sided & bool(settings.shells), cancel)
        try:
            result = yield from _clip_and_register(mesh, grid, geometry, settings, shell_job,
                                                   face_bins, side_job)
        finally:
            cancel.set()  # (a no-op once the search is done)
            shell_job.close()
            if side_job is not None:
                side_job.close()
        tex, stats, shells = result
        stats["seconds"]["bodies"] = bodies_seconds
        stats["seconds"]["total"] += bodies_seconds
        stats.update(polygons=n_input, twin_faces=twins, closed_faces=closed_faces,
                     **shells.stats())
        return BakeResult(tex, stats)


def _timed(fn, *args):
    """(fn(*args), its seconds)."""
    t = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t


def _watched(job, side):
    """The job ``job``'s progress, raising the error of ``side`` (a :class:`_SideJob`) as
    soon as it has one; ``job``'s result."""
    try:
        while True:
            try:
                p = next(job)
            except StopIteration as done:
                return done.value
            side.raise_error()
            yield p
    finally:
        job.close()


def _clip_and_register(mesh, grid, geometry, settings, shell_job, face_bins, side_job):
    """Job: the clip, the texture lookup, registration, the sheets and the correlation data
    -> (texture, stats, shells); ``shell_job``: the thin-shell search beside the clip
    (:func:`_timed` core.shells.find_shells)."""
    t_start = time.perf_counter()
    if not shell_job.threaded:
        # one thread, nothing beside the clip: the search first, so that its refusal still
        # comes before the clip's work (not after the whole clip and texture lookup)
        shell_job.result()
    t0 = time.perf_counter()
    # textures are averaged over each piece's UV footprint: its centroid and second
    # moments (core.surfels); outlines are never needed
    textured = mesh.textured
    # (and per-corner colours at each piece's centroid)
    wanted = textured or mesh.colors is not None
    if textured and mesh.colors is None:  # only the textured materials' faces
        wanted = mesh.textured_materials()[mesh.material]
    boxes = settings.model == "correlated" and settings.extent
    if boxes:  # and every piece's, for core.subvoxel's boxes
        wanted = True
    sub = yield from _watched(scaled(iter_clip(mesh, grid, with_vertices=False,
                                               with_centroids=wanted, validate=False,
                                               geometry=geometry), 0.0, 0.8), shell_job)
    t1 = time.perf_counter()
    yield Progress(0.8, "registering micro-surfaces")
    surfels = surfels_from(sub, mesh, one_sided=settings.one_sided, moments=boxes)
    t_texture = time.perf_counter()
    extent, t_extent = None, 0.0
    if boxes and len(surfels) and side_job is not None:
        # (the sheets' job runs beside the clip: done by now, mostly)
        sheet = side_job.result().sheet
        t_extent = time.perf_counter()
        extent = _extent(surfels, mesh, grid, sheet)
        t_extent = time.perf_counter() - t_extent
    surfels.moments = sub.moments_b12 = None  # freed before registration's peak
    shells, shell_seconds = shell_job.result()
    t_waited = time.perf_counter()
    if shells.faces:
        surfels.S = surfels.S * shells.weight[surfels.face]
    if len(surfels) == 0:
        raise InputError("nothing to bake: no face of the mesh has visible area inside the grid")
    params = dict(settings.params(), grid=grid.to_dict(), facet_size=mesh.facet_size(geometry.area))
    corr_job = None
    if settings.model == "correlated":
        # the correlation data reads the pieces and the sheets only: summed beside
        # registration (whose serial parts leave a core idle), on the voxels the pieces hold
        v = surfels.voxel
        n_voxels = int(np.count_nonzero(v[1:] != v[:-1])) + 1
        weight = shells.weight if shells.faces else None
        corr_job = _SideJob(lambda: _correlation(side_job.result(), grid, surfels, n_voxels,
                                                 weight))
    try:
        tex, t_registered, sheets = yield from _register(surfels, grid, params, settings,
                                                         face_bins, side_job)
        t_sheets = time.perf_counter()
        if corr_job is not None:
            tex.correlation = corr_job.result()
            if tex.correlation.omega.shape[0] != tex.n_voxels:
                raise ValueError(f"correlation over {tex.correlation.omega.shape[0]} voxels, "
                                 f"the texture has {tex.n_voxels}")
            if extent is not None and tex.correlation.main is not None:
                # a main sheet going on into a neighbour is placed along rays by its run
                # (the renderer's continuity): that voxel's box is the whole voxel
                extent[main_continues(tex.voxels, grid.dims, tex.correlation.main)] = (0.0, 1.0)
            tex.correlation.extent = extent
    finally:
        if corr_job is not None:
            corr_job.close()
    t2 = time.perf_counter()
    yield Progress(1.0, "baked")
    stats = dict(sub.summary(), points=tex.n_points,
                 # "shells": the search's own seconds, beside the clip (within "total")
                 seconds={"clip": t1 - t0, "register": t2 - t1 - (t_waited - t_texture),
                          "total": t2 - t_start, "shells": shell_seconds,
                          # register's parts: the texture lookup (surfels), registration
                          # proper, the sheets and the correlation data (beside registration:
                          # the wait for it after)
                          "register_parts": {"texture": t_texture - t1,
                                             # (the search's end, when it is the later)
                                             "shells_wait": t_waited - t_texture,
                                             "registration": t_registered - t_waited,
                                             "sheets": t_sheets - t_registered,
                                             # (with core.subvoxel's boxes)
                                             "correlation": t2 - t_sheets + t_extent}})
    stats.update(active_voxels=tex.n_voxels)
    return tex, stats, shells


def _register(surfels, grid, params, settings, face_bins, side_job):
    """Job: the texture of ``surfels`` and the voxel sheets -> (texture, seconds at
    registration's end, core.bake._Sheets or None)."""
    if settings.kind == "improved":
        # the correlated bake folds the pieces beyond K into their nearest points (their
        # orientation kept); the plain model keeps the method's isotropic remainder
        tex = ImprovedTexture.register(surfels, grid, params, points=settings.points,
                                       merge_deg=settings.merge_deg, face_bins=face_bins,
                                       fold=settings.model == "correlated")
    elif settings.kind == "basic":
        tex = BasicTexture.register(surfels, grid, params, n_dirs=settings.points or 24, m=settings.m)
    else:
        tex = IsotropicTexture.register(surfels, grid, params)
    t_registered = time.perf_counter()
    sheets = None
    if side_job is not None:
        yield Progress(0.95, "finding sheets")
        sheets = side_job.result()
    if settings.sheets:
        tex.sheets = voxel_sheets(surfels.voxel, surfels.face, surfels.S, sheets.sheet,
                                  tex.n_voxels)
    return tex, t_registered, sheets


def _one_sided_bodies(mesh, geometry, one_sided, pairs):
    """The correlated model's closed bodies (core.sheets.closed_bodies): a closed surface's
    inside is never seen nor lit from outside, so its two-sided faces are one-sided facing
    out -- two walls a ray crosses count once, on the eye side and the light side alike, and
    only the outer facets reflect. Cut-out materials (an image with alpha below 1 somewhere:
    the inside shows through) stay two-sided. (mesh, faces made one-sided, its edge pairs)."""
    eligible = mesh.two_sided_materials(one_sided) & np.array(
        [m.image is None or m.image.shape[-1] < 4 or bool(np.all(m.image[..., 3] >= 1.0))
         for m in mesh.materials], dtype=bool)
    if not eligible.any():
        return mesh, 0, pairs, None
    closed, inward = closed_bodies(mesh, geometry, pairs)
    sel = closed & eligible[mesh.material]
    if not sel.any():
        return mesh, 0, pairs, None
    rewound = sel & inward
    return (mesh.one_sided_bodies(closed, inward, eligible), int(np.count_nonzero(sel)),
            pairs.rewound(rewound), rewound)


def _rewound_geometry(mesh, geometry, rewound):
    """``mesh.face_geometry()`` from the geometry before the faces ``rewound`` (F,) bool (or
    None) had their corners reversed: those faces computed again (the same bits as a whole
    recomputation), the others kept."""
    if rewound is None or not rewound.any():
        return geometry
    idx = np.flatnonzero(rewound)
    part = mesh.take_faces(idx).face_geometry()
    out = FaceGeometry(geometry.normal.copy(), geometry.double_area.copy(),
                       geometry.perimeter.copy(), geometry.good.copy())
    out.normal[idx], out.double_area[idx] = part.normal, part.double_area
    out.perimeter[idx], out.good[idx] = part.perimeter, part.good
    return out


class _SideJob:
    """``fn(*args)`` on one more thread (``core.jobs.THREADS`` > 1; else when asked), its
    result or error at :meth:`result`; :meth:`close` waits for it (a cancelled bake leaves
    no work behind)."""

    def __init__(self, fn, *args):
        from .jobs import THREADS

        self._pool = self._future = None
        self._call = (fn, args)
        if THREADS > 1:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(1)
            self._future = self._pool.submit(fn, *args)

    def result(self):
        if self._future is None:  # (one thread: run here, once)
            if self._call is not None:
                fn, args = self._call
                self._value, self._call = fn(*args), None
            return self._value
        return self._future.result()

    @property
    def threaded(self) -> bool:
        """Whether the job runs on a thread of its own (else at :meth:`result`)."""
        return self._future is not None

    def raise_error(self):
        """Raise the job's error if it has failed already."""
        f = self._future
        if f is not None and f.done() and f.exception() is not None:
            raise f.exception()

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)


@dataclass
class _Sheets:
    """The mesh's sheets (core.sheets.face_sheets) and the correlation's per-sheet data."""

    sheet: np.ndarray  # (F,) sheet id per face
    shell: np.ndarray  # (F,) shell id per face
    flip: np.ndarray  # (F,) bool: wound against its shell
    flat: np.ndarray  # per sheet id: |sum A N| / sum A
    perimeter: np.ndarray  # per sheet id: the faces' perimeters less the edges they share
    closed: np.ndarray  # per sheet id: no free edge
    two: np.ndarray  # (F,) bool: a two-sided face


def _sheet_data(mesh, geometry, pairs, one_sided) -> _Sheets:
    """:class:`_Sheets` of ``mesh``: per sheet its flatness |sum A N| / sum A and perimeter
    (``flip``: the faces wound against their shell, whose normals are negated for the
    sheets' and shells' area vectors)."""
    sheet, joins, flip, shell = face_sheets(mesh, geometry, with_joins=True, with_flip=True,
                                            with_shells=True, pairs=pairs)
    F = mesh.n_faces
    area = geometry.area
    oriented = np.where(flip[:, None], -geometry.normal, geometry.normal)
    s_area = np.bincount(sheet, weights=area, minlength=F)
    vec = np.stack([np.bincount(sheet, weights=area * oriented[:, c], minlength=F)
                    for c in range(3)], 1)
    safe = np.where(s_area > 0, s_area, 1.0)
    flat = np.linalg.norm(vec, axis=1) / safe
    perimeter = np.bincount(sheet, weights=geometry.perimeter - 2.0 * joins, minlength=F)
    # a closed sheet's perimeter is 0 up to rounding (every edge joined; the rounding decided
    # before between a size of 0 and of ~1e16): its size is a square's of its area, sqrt(A),
    # which 4 A / P gives a square leaf
    closed = perimeter <= CLOSED_PERIMETER_REL * np.bincount(sheet, weights=geometry.perimeter,
                                                             minlength=F)
    return _Sheets(sheet, shell, flip, flat, perimeter, closed,
                   mesh.two_sided_materials(one_sided)[mesh.material])


def _correlation(sheets, grid, surfels, n_voxels, face_weight=None):
    """core.correlation's data: per sheet (``sheets``: :func:`_sheet_data`) its flatness and
    its size 4 A / P in voxels (A its opaque area, P its perimeter); ``face_weight``:
    core.shells' per-face weights (None: no thin shell)."""
    F = len(sheets.sheet)
    sheet = sheets.sheet
    # the opaque area: a cut-out card's leaves are its alpha share of it (the pieces' S holds
    # their texture's mean alpha; a thin shell's layer its weight, undone here)
    S = surfels.S if face_weight is None else surfels.S / face_weight[surfels.face]
    opaque = np.bincount(sheet[surfels.face], weights=S, minlength=F) * grid.h ** 2
    closed = sheets.closed
    size = np.where(closed, np.sqrt(opaque),
                    4.0 * opaque / np.where(closed, 1.0, sheets.perimeter)) / grid.h
    normals = np.where(sheets.flip[:, None], -surfels.face_normals, surfels.face_normals)
    return voxel_correlation(surfels.voxel, surfels.face, surfels.S, sheets.two, normals,
                             sheet, size, n_voxels, sheets.flat, face_weight, sheets.shell)


def _extent(surfels, mesh, grid, sheet):
    """core.subvoxel's occupied box of every active voxel, from the pieces' moments."""
    return occupied_boxes(surfels.voxel, surfels.face, surfels.S, surfels.moments,
                          grid.to_voxel_units(mesh.vertices), mesh.faces, sheet, grid.dims)


def bake(mesh: Mesh, grid: Grid, settings: BakeSettings | None = None, **kw) -> BakeResult:
    """Synchronous :func:`iter_bake`; keyword arguments build the BakeSettings."""
    return run(iter_bake(mesh, grid, settings or BakeSettings(**kw)))
