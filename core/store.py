"""Saving and loading a baked texture: the pair ``PREFIX.vdb`` (render proxy, ``core.vdb``)
+ ``PREFIX.a3t`` (full payload, ``core.sidecar``). Front ends call only ``save``, ``load``
and ``info``.

Texture protocol (implemented by ``core.textures``): ``kind`` (str), ``grid`` (Grid),
``voxels`` ((V,) int64 sorted linear indices), ``params`` (JSON-able dict), ``to_arrays()``
(name -> per-voxel arrays; record i belongs to voxels[i]), ``isotropic_density()`` (V,),
``mean_color()`` (V, 3), and ``core.textures.KINDS[kind].from_arrays(grid, voxels, arrays,
params)``. What a file may hold is ``core.schema``'s table: ``load`` and ``info`` check the
declared arrays against it before inflating any, then their values (a file can be intact yet
inconsistent: written by a buggy program, or crafted). An optional ``points`` attribute
(directions per voxel) is recorded for ``info``.

Replacing both files or neither. ``save`` writes both files to fsynced temp files in the
target directory first; only when both are complete does it rename them — the VDB first, the
sidecar last — and fsyncs the directory once, after the second rename. A failure before the first rename leaves the old pair untouched and no temp
files. The residual window is between the two ``os.replace`` calls (microseconds; a crash or
power cut there, or an error in the second rename): the new VDB then sits beside the old
sidecar. Both files carry the bake's random ``pair_id``; ``load`` compares them (and the
grids) and raises "... do not belong together", so a torn pair is detected, never loaded.
"""
from __future__ import annotations

import contextlib
import os
import uuid

import numpy as np

from . import files, quantize, schema, sidecar, vdb
from .errors import FormatError, InputError
from .grid import Grid
from .memory import small_pages
from .correlation import VoxelCorrelation
from .sheets import VoxelSheets

VDB_EXT = ".vdb"
SIDECAR_EXT = ".a3t"
#: PREFIX.directional.vdb: the Directional Volume material's file (core.directional_vdb)
DIRECTIONAL_SUFFIX = ".directional"
RESERVED = ("voxels", "sheet_phi", "sheet_main", "sheet_share", "corr_omega", "corr_phi",
            "corr_size")


def paths(prefix) -> tuple:
    prefix = os.fspath(prefix)
    return prefix + VDB_EXT, prefix + SIDECAR_EXT


def new_pair_id() -> str:
    return uuid.uuid4().hex


def save(prefix, texture) -> dict:
    """Write ``PREFIX.vdb`` and ``PREFIX.a3t``; returns {path: size in bytes}.

    The two files are prepared at once: the VDB on a worker thread (the optional sheets' and
    correlation's arrays on a second) while this one encodes and compresses the sidecar --
    NumPy, zlib and the file writes release the GIL, so the one-threaded stretches of each
    overlap the other. NumPy's huge-page advice is off meanwhile (core.memory: the encodings'
    many short-lived arrays of a few MB; sample tree at 256^3: system time 1.0 -> 0.3 s of a
    3.8 CPU s save)."""
    with small_pages():
        return _save(prefix, texture)


def _save(prefix, texture) -> dict:
    from concurrent.futures import ThreadPoolExecutor

    vdb_path, a3t_path = paths(check_prefix(prefix))
    grid = texture.grid
    voxels = np.asarray(texture.voxels, dtype=np.int64)
    V = len(voxels)
    params = dict(texture.params)
    pair_id = new_pair_id()
    points = getattr(texture, "n_points", getattr(texture, "points", None))
    header = {
        "kind": str(texture.kind),
        "params": params,
        "grid": grid.to_dict(),
        "pair_id": pair_id,
        "active_voxels": V,
        "points": None if points is None else int(points),
        "vdb_file": os.path.basename(vdb_path),
        "vdb_format_version": vdb.VDB_FORMAT_VERSION,
    }
    d = os.path.dirname(os.path.abspath(vdb_path))
    if not os.path.isdir(d):
        raise InputError(f"output folder {d} does not exist")

    written = []  # the VDB worker's temp file, known even when a Ctrl-C loses its future

    def prepare_vdb():
        density = np.asarray(texture.isotropic_density(), dtype=np.float32)
        color = np.asarray(texture.mean_color(), dtype=np.float32)
        # the base grids only: the Directional Volume material's grids are derived from the
        # sidecar when a Volume needs them (core.directional_vdb)
        path = vdb.prepare_vdb(vdb_path, grid, voxels, density=density, color=color,
                               metadata={"kind": header["kind"], "params": params},
                               pair_id=pair_id)
        written.append(path)
        return path

    def extra_arrays():  # the optional per-voxel data, beside the texture's own arrays
        extra = {}
        sheets = getattr(texture, "sheets", None)
        if sheets is not None:  # optional, every kind: core.sheets.VoxelSheets
            extra.update(_sheet_arrays(sheets, V))
        corr = getattr(texture, "correlation", None)
        if corr is not None:  # optional, every kind: core.correlation.VoxelCorrelation
            extra.update(corr.to_arrays(V))
        return extra

    def prepare_sidecar(extra_job):
        arrays = dict(texture.to_arrays())
        for name in RESERVED:
            if name in arrays:
                raise InputError(f"texture arrays may not use the reserved name {name!r}")
        arrays.update(extra_job.result())
        return sidecar.prepare_sidecar(a3t_path, header, {"voxels": voxels, **arrays})

    tmp_vdb = tmp_a3t = None
    job = extra_job = None
    try:
        # three jobs on two workers and this thread: the VDB (its colours, grids and file),
        # the optional per-voxel arrays, the texture's arrays and then the sidecar's deflate
        # and file, which waits for the second (sample tree at 256^3 on 2 cores: the sidecar's
        # encodings were the critical path, ~2x the VDB's)
        with ThreadPoolExecutor(2) as pool:
            try:  # (the second submit starts a thread: a Ctrl-C there must reach the finally)
                job = pool.submit(prepare_vdb)
                extra_job = pool.submit(extra_arrays)
                tmp_a3t = prepare_sidecar(extra_job)
            finally:  # the VDB is waited for whatever happened here, so its temp is removed
                interrupt = None if extra_job is None else _wait_shielded(extra_job)
                if job is not None:
                    interrupt = _wait_shielded(job) or interrupt
                    if job.exception() is None:
                        tmp_vdb = job.result()
                if interrupt is not None:
                    raise interrupt
        failed = job.exception()
        if failed is not None:
            raise failed
        sizes = {vdb_path: os.path.getsize(tmp_vdb), a3t_path: os.path.getsize(tmp_a3t)}
        # one fsync of the folder, after the second rename, makes both durable (same folder;
        # a crash before it may keep either rename, a torn pair load refuses: the same
        # window as between the renames). Each file's own fsync, before its rename, stays:
        # without it a crash could leave a renamed file empty. (littlePlant at 50^3: a save
        # is ~20 ms, each fsync 0.1-18 ms under load.)
        sidecar.commit(tmp_vdb, vdb_path, sync_dir=False)
        tmp_vdb = None
        written.clear()
        sidecar.commit(tmp_a3t, a3t_path)
        tmp_a3t = None
    finally:
        for t in (tmp_vdb, tmp_a3t, *written):
            if t is not None:
                with contextlib.suppress(OSError):
                    os.unlink(t)
    return sizes


def _wait_shielded(job):
    """Wait until ``job`` is done even if interrupted (Ctrl-C while waiting: the worker would
    finish unseen and leave its temp file); returns the interrupt to raise afterwards, or
    None. The wait lasts at most the rest of one VDB write."""
    from concurrent.futures import wait

    interrupt = None
    while True:
        try:
            wait([job])
            return interrupt
        except BaseException as e:  # KeyboardInterrupt, SystemExit from a signal handler
            interrupt = e


def check_prefix(prefix) -> str:
    """``prefix`` as a str if it names a file prefix (``out/tree`` -> ``out/tree.vdb`` and
    ``out/tree.a3t``); an empty string or a folder (a trailing slash) raises InputError."""
    text = os.fspath(prefix)
    if not text:
        raise InputError("the output prefix is empty; give a file prefix such as out/tree "
                         "(writes out/tree.vdb and out/tree.a3t)")
    if text.endswith(("/", os.sep)) or os.path.basename(text) in (".", ".."):
        raise InputError(f"the output prefix {text!r} names a folder; add a file name: "
                         f"{os.path.join(text, 'NAME')!r} writes NAME.vdb and NAME.a3t there")
    if text.endswith((VDB_EXT, SIDECAR_EXT)):  # 'out/tree.vdb' would write out/tree.vdb.vdb
        stem = text[: -len(VDB_EXT if text.endswith(VDB_EXT) else SIDECAR_EXT)]
        raise InputError(f"the output prefix {text!r} ends in a file extension; give the prefix "
                         f"alone: {stem!r} writes {stem}{VDB_EXT} and {stem}{SIDECAR_EXT}")
    if text.endswith(DIRECTIONAL_SUFFIX):  # PREFIX.directional.vdb is a bake's derived file
        raise InputError(f"the output prefix {text!r} ends in {DIRECTIONAL_SUFFIX!r}, the name of "
                         f"a bake's Directional Volume file; choose another name")
    for path in paths(text):  # both checked before either is replaced
        files.check_target(path, "texture file")
    return text


class _PairMismatch(FormatError):
    """The two files carry different pair ids (or grids)."""


def _read_pair(prefix, verify_vdb: bool, budget=None):
    """:func:`_read_pass`, once more if the files' pair ids differ: a save replaces the VDB
    and then the sidecar, so a reader that read the old sidecar and then the new VDB sees a
    mismatch although the save completes microseconds later (a reader racing a writer got
    that ~15 % of the time). A pair that still differs is torn, and refused."""
    try:
        return _read_pass(prefix, verify_vdb, budget)
    except _PairMismatch:
        return _read_pass(prefix, verify_vdb, budget)


def _read_pass(prefix, verify_vdb: bool, budget=None):
    """Read and validate a pair: header, VDB metadata and the declared arrays (against the
    kind's schema) before any array is inflated, then the arrays' values. ``load`` and
    ``info`` both go through here, so ``info`` accepts exactly what ``load`` accepts."""
    vdb_path, a3t_path = paths(prefix)
    where = f"{a3t_path}: "
    got = {}

    def check(header, declared):
        for key, typ in (("kind", str), ("params", dict), ("grid", dict), ("pair_id", str)):
            if not isinstance(header.get(key), typ):
                raise FormatError(f"{where}sidecar header lacks a valid '{key}'")
        schema.check_kind(header["kind"], where)
        try:
            grid = Grid.from_dict(header["grid"])
        except Exception as e:
            raise FormatError(f"{where}sidecar grid is invalid ({e})") from None
        vinfo = vdb.read_vdb(vdb_path) if verify_vdb else vdb.read_vdb_metadata(vdb_path)
        if vinfo["pair_id"] != header["pair_id"] or vinfo["grid"] != grid:
            raise _PairMismatch(
                f"{vdb_path} and {a3t_path} do not belong together (pair ids {vinfo['pair_id']} "
                f"vs {header['pair_id']}): they come from different bakes, or a save was "
                f"interrupted; bake again")
        V = vinfo["active_voxels"]
        if header.get("active_voxels", V) != V:
            raise FormatError(f"{vdb_path} and {a3t_path} do not belong together: "
                              f"{V} vs {header.get('active_voxels')!r} active voxels")
        got.update(grid=grid, vinfo=vinfo, dims=schema.check_table(header["kind"], declared, V, where))

    header, arrays = sidecar.read_sidecar(a3t_path, check, budget)
    grid, vinfo = got["grid"], got["vinfo"]
    voxels = arrays.pop("voxels")
    if len(voxels) and (voxels[0] < 0 or voxels[-1] >= grid.size or np.any(np.diff(voxels) <= 0)):
        raise FormatError(f"{where}'voxels' are not sorted unique indices inside the grid")
    if verify_vdb and not np.array_equal(vinfo["voxels"], voxels):
        raise FormatError(f"{vdb_path} and {a3t_path} do not belong together: active voxels differ")
    schema.check_values(header["kind"], arrays, got["dims"], header["params"], where)
    return header, grid, voxels, arrays, vinfo


def load(prefix, *, verify_vdb: bool = False, budget=None):
    """Read the pair back into a texture of its kind. ``verify_vdb`` also reads every VDB
    voxel and checks the active set equals the sidecar's (the trailer checksum is always
    checked). ``budget``: bytes the load may take (None: core.budget's default)."""
    header, grid, voxels, arrays, _ = _read_pair(prefix, verify_vdb, budget)
    from . import textures  # lazy: the texture classes import numpy-heavy modules

    kind = textures.KINDS[header["kind"]]  # (core.schema checked the kind)
    sheets = _sheets_from(arrays)
    corr = VoxelCorrelation.from_arrays(arrays, len(voxels))  # (core.schema checked them)
    texture = kind.from_arrays(grid, voxels, arrays, header["params"])
    texture.sheets = sheets
    texture.correlation = corr
    return texture


def _sheet_arrays(sheets, n_voxels) -> dict:
    for name in ("phi", "main", "main_share"):
        a = np.asarray(getattr(sheets, name))
        if a.shape != (n_voxels,):
            raise InputError(f"texture sheets.{name} has shape {a.shape}, expected ({n_voxels},)")
    for name in ("phi", "main_share"):
        a = np.asarray(getattr(sheets, name))
        if not np.all((a >= 0) & (a <= 1)):  # (NaN fails too)
            raise InputError(f"texture sheets.{name} must lie in [0, 1]")
    if n_voxels and (sheets.main.min() < 0 or sheets.main.max() >= 2 ** 32):
        raise InputError("texture sheets.main must be sheet ids in 0 .. 2^32 - 1")
    return {"sheet_phi": quantize.unorm_encode(np.clip(sheets.phi, 0.0, 1.0), 8),
            "sheet_main": sheets.main.astype(np.uint32),
            "sheet_share": quantize.unorm_encode(np.clip(sheets.main_share, 0.0, 1.0), 8)}


def _sheets_from(arrays):
    """Pop the optional sheet arrays (core.schema: all three or none) -> VoxelSheets or None."""
    if "sheet_phi" not in arrays:
        return None
    got = {k: arrays.pop(k) for k in ("sheet_phi", "sheet_main", "sheet_share")}
    return VoxelSheets(quantize.unorm_decode(got["sheet_phi"], 8, np.float64),
                       got["sheet_main"].astype(np.int64),
                       quantize.unorm_decode(got["sheet_share"], 8, np.float64))


def info(prefix) -> dict:
    """Summary for ``python -m core info PREFIX``: kind, params, grid, active voxels, points,
    sizes and versions. Raises FormatError exactly where ``load`` would (one validation)."""
    vdb_path, a3t_path = paths(prefix)
    header, grid, voxels, arrays, vinfo = _read_pair(prefix, verify_vdb=False)
    return {
        "prefix": os.fspath(prefix),
        "kind": header["kind"],
        "params": header["params"],
        "grid": grid.to_dict(),
        "active_voxels": int(len(voxels)),
        "occupancy": float(len(voxels)) / grid.size,
        "points": header.get("points"),
        "pair_id": header["pair_id"],
        "arrays": {k: {"dtype": v.dtype.str, "shape": list(v.shape)} for k, v in arrays.items()},
        "bytes": {vdb_path: os.path.getsize(vdb_path), a3t_path: os.path.getsize(a3t_path)},
        "bytes_per_voxel": (os.path.getsize(vdb_path) + os.path.getsize(a3t_path)) / max(1, len(voxels)),
        "sidecar_format_version": sidecar.FORMAT_VERSION,
        "vdb_format_version": vinfo["format_version"],
    }
