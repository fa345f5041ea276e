"""The ``.vdb`` render proxy: three sparse OpenVDB grids Blender's Volume object can show.

Grids (all with the same active voxels, the texture's active voxels, and the same transform):

* ``density`` — FloatGrid, background 0: isotropic density per voxel (attenuation
  exp(-density * path length in voxel units)).
* ``color`` — Vec3SGrid, background (0, 0, 0): S-weighted mean diffuse colour Kd.
* ``index`` — Int32Grid, background -1: record number of the voxel in the ``.a3t`` sidecar.

Transform: linear, uniform scale ``h``, translation ``origin + h/2``. OpenVDB puts voxel
centres at integer index coordinates, and we use the texture grid's (i, j, k) as the VDB
coordinate, so voxel (i, j, k)'s centre lands at ``origin + h * (i + 0.5, j + 0.5, k + 0.5)``
— exactly ``Grid.centers`` — and its cell covers Grid's ``origin + h*[i, i+1)``. The
transform is in world units, so a Volume object with the identity matrix sits where the mesh
was baked.

Writing: ``core.vdb_file`` serialises the grids from NumPy arrays in OpenVDB's own file format
(the tree of the active voxels laid out once, each grid one scatter of its values): the
``openvdb`` module's dense ``copyFromArray`` + ``write`` took longer than OpenVDB's level set of
the same mesh (measured in docs/performance.md). Every texture voxel is active in every grid,
whatever its value (a black colour, a zero density). Reading stays with the ``openvdb``
module: dense boxes are copied out in slabs along i (at most ``SLAB_VOXELS`` voxels each) to
bound memory.

Integrity. OpenVDB files carry no checksum, and OpenVDB 12 *aborts the process* (SIGABRT)
or allocates until the OOM killer strikes on some flipped or truncated files (measured: a
random byte flip of a 38 kB file aborted Python within 300 trials; truncation was OOM-killed).
So a corrupt file must never reach OpenVDB. ``write_vdb`` appends a 48-byte trailer after the
OpenVDB data::

    8 bytes  b"A3TVSUM1"
    32 bytes SHA-256 of the OpenVDB bytes before the trailer
    uint64   little-endian length of those bytes

OpenVDB readers (Blender included, tested) ignore bytes after the last grid. ``read_vdb``
checks the trailer before OpenVDB opens the file. As a second line, every grid's metadata
holds ``aniso3dtex_digest``: the SHA-256 of pair id, grid geometry, active coordinates and
values, recomputed on read.
"""
from __future__ import annotations

import hashlib
import json
import os
import struct

import numpy as np

from . import bundled
from .errors import FormatError, InputError
from .grid import Grid
from . import files, vdb_file
from .files import commit, temp_path

VDB_FORMAT_VERSION = 1
GRID_TYPES = {"density": "FloatGrid", "color": "Vec3SGrid", "index": "Int32Grid"}
META = "aniso3dtex_"
#: Largest dense box (in voxels) the reader copies out of OpenVDB at once.
SLAB_VOXELS = 8 * 2**20
TRAILER_MAGIC = b"A3TVSUM1"
TRAILER_SIZE = 48


def _vdb():
    return bundled.openvdb()


def transform_matrix(grid: Grid) -> list:
    """The 4x4 index-to-world matrix (OpenVDB row-vector form, translation in the last row)."""
    h = float(grid.h)
    t = [float(o) + h / 2 for o in grid.origin]
    return [[h, 0.0, 0.0, 0.0], [0.0, h, 0.0, 0.0], [0.0, 0.0, h, 0.0], [t[0], t[1], t[2], 1.0]]


def grid_json(grid: Grid) -> str:
    """Canonical JSON of a grid's geometry (floats as floats, ints as ints)."""
    return json.dumps({"origin": [float(v) for v in grid.origin], "h": float(grid.h),
                       "dims": [int(v) for v in grid.dims]}, sort_keys=True)


def _digest(pair_id, grid, ijk, index, density, color) -> str:
    h = hashlib.sha256(b"aniso3dtex-vdb-v1\0")
    h.update(json.dumps(pair_id).encode() + b"\0" + grid_json(grid).encode())
    for a, dt in ((ijk, "<i4"), (index, "<i4"), (density, "<f4"), (color, "<f4")):
        h.update(np.ascontiguousarray(a, dtype=dt).tobytes())
    return h.hexdigest()


def _check_inputs(grid, voxels, density, color, index):
    if not isinstance(grid, Grid):
        raise InputError("write_vdb needs a core.grid.Grid")
    voxels = np.asarray(voxels)
    if voxels.ndim != 1 or voxels.dtype.kind not in "iu":
        raise InputError(f"voxels must be a (V,) integer array, got {voxels.dtype} {voxels.shape}")
    voxels = voxels.astype(np.int64)
    V = len(voxels)
    if V and (voxels[0] < 0 or voxels[-1] >= grid.size or np.any(np.diff(voxels) <= 0)):
        raise InputError("voxels must be sorted, unique linear indices inside the grid")
    density = np.asarray(density, dtype=np.float32).reshape(-1)
    color = np.asarray(color, dtype=np.float32)
    index = np.arange(V, dtype=np.int32) if index is None else np.asarray(index)
    if density.shape != (V,) or color.shape != (V, 3) or index.shape != (V,):
        raise InputError(f"density (V,), color (V, 3) and index (V,) must match {V} voxels; got "
                         f"{density.shape}, {color.shape}, {index.shape}")
    if not (np.all(np.isfinite(density)) and np.all(np.isfinite(color))):
        raise InputError("density and color must be finite")
    if index.dtype.kind not in "iu" or (V and (index.min() < 0 or index.max() > 2**31 - 1)):
        raise InputError("index values must be integers in [0, 2**31)")
    return voxels, density, color, index.astype(np.int32)


def write_vdb(path, grid: Grid, voxels, *, density, color, index=None, metadata: dict,
              pair_id: str, extra=None) -> int:
    """Write the three grids to ``path`` atomically; returns the file size in bytes.

    voxels : (V,) int sorted linear indices; density : (V,) float; color : (V, 3) float;
    index : (V,) int record numbers (default 0..V-1); metadata : JSON-able bake parameters;
    extra : optional {name: (V,) or (V, 3) float} written as more float / vector grids with
    the same active voxels (e.g. core.sggx's directional grids); readers ignore them.
    """
    tmp = prepare_vdb(path, grid, voxels, density=density, color=color, index=index,
                      metadata=metadata, pair_id=pair_id, extra=extra)
    size = os.path.getsize(tmp)
    commit(tmp, path)
    return size


def _check_extra(extra, n_voxels) -> dict:
    """{name: float32 (V,) or (V, 3)} for the optional extra grids; InputError if unusable."""
    out = {}
    for name, values in (extra or {}).items():
        if not isinstance(name, str) or not name or name in GRID_TYPES:
            raise InputError(f"extra VDB grid name {name!r} is empty or taken by a base grid")
        a = np.asarray(values, dtype=np.float32)
        if a.shape not in ((n_voxels,), (n_voxels, 3)):
            raise InputError(f"extra VDB grid {name!r} must be ({n_voxels},) or ({n_voxels}, 3), "
                             f"got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise InputError(f"extra VDB grid {name!r} must be finite")
        out[name] = a
    return out


def prepare_vdb(path, grid: Grid, voxels, *, density, color, index=None, metadata: dict,
                pair_id: str, extra=None) -> str:
    """Write the VDB to a fsynced temp file next to ``path``; return the temp's name."""
    vdb = _vdb()
    voxels, density, color, index = _check_inputs(grid, voxels, density, color, index)
    extra = _check_extra(extra, len(voxels))
    if not isinstance(pair_id, str) or not pair_id:
        raise InputError("pair_id must be a non-empty string")
    try:
        params_json = json.dumps(metadata if metadata is not None else {}, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise InputError(f"VDB metadata is not JSON-serialisable: {e}") from None
    ijk = grid.unravel(voxels).astype(np.int32)
    meta = {
        META + "format_version": VDB_FORMAT_VERSION,
        META + "pair_id": pair_id,
        META + "grid": grid_json(grid),
        META + "voxel_size": float(grid.h),
        META + "active_voxels": int(len(voxels)),
        META + "params": params_json,
        META + "digest": _digest(pair_id, grid, ijk, index, density, color),
    }
    grids = [("density", "float", density, 0.0, meta, "fog volume"),
             ("color", "vec3s", color, (0.0, 0.0, 0.0), meta, None),
             ("index", "int32", index, -1, meta, None)]
    grids += [(name, "vec3s" if a.ndim == 2 else "float", a, (0.0, 0.0, 0.0) if a.ndim == 2 else 0.0,
               meta, None) for name, a in extra.items()]
    lay = vdb_file.layout(ijk)
    file_meta = {k: meta[k] for k in (META + "format_version", META + "pair_id", META + "grid")}
    with temp_path(path) as tmp:
        xform = vdb_file.linear_transform_bytes(vdb, transform_matrix(grid), tmp)
        with open(tmp, "wb") as f:
            digest = vdb_file.write(f, lay, grids, file_meta, xform)
            length = f.tell()
            f.write(TRAILER_MAGIC + digest + struct.pack("<Q", length))
            f.flush()
            os.fsync(f.fileno())
        return tmp


def verify_trailer(path) -> int:
    """Check the checksum trailer; returns the OpenVDB data length. FormatError if bad."""
    from .budget import resolve_budget

    data = files.read_bytes(path, "VDB file", limit=resolve_budget(None), error=FormatError)
    n = len(data) - TRAILER_SIZE
    if n < 0 or data[n:n + 8] != TRAILER_MAGIC:
        raise _bad(path, "no aniso3dtex checksum trailer (truncated, or not written by aniso3dtex)")
    (length,) = struct.unpack_from("<Q", data, n + 40)
    if length != n:
        raise _bad(path, f"checksum trailer records {length} bytes of VDB data, file has {n}")
    if hashlib.sha256(memoryview(data)[:n]).digest() != data[n + 8:n + 40]:
        raise _bad(path, "checksum mismatch (file is truncated or corrupt)")
    _check_string_metadata(path, data, n)
    return n


#: How OpenVDB writes a string metadata value: its type name ("string", length-prefixed), then
#: the value's byte count and bytes.
_STRING_META = struct.pack("<I", 6) + b"string"


def _check_string_metadata(path, data, end) -> None:
    """Every string metadata value must be UTF-8: the Python bindings convert one that is not
    with an exception they cannot pass on, which aborts the process (a crafted file with a
    valid trailer; in Blender, Blender itself). Checked on the raw bytes, before OpenVDB."""
    at = data.find(_STRING_META, 0, end)
    while at >= 0:
        start = at + len(_STRING_META)
        if start + 4 > end:
            break
        (size,) = struct.unpack_from("<I", data, start)
        try:
            bytes(data[start + 4:min(start + 4 + size, end)]).decode("utf-8")
        except UnicodeDecodeError:
            raise _bad(path, f"a string metadata value (byte {start + 4}) is not UTF-8 text") from None
        at = data.find(_STRING_META, start, end)


# -- reading ------------------------------------------------------------------------------
def _bad(path, problem):
    return FormatError(f"{path}: not a valid aniso3dtex VDB: {problem}")


def _open(path, metadata_only):
    vdb = _vdb()
    path = os.fspath(path)
    files.check_regular(path, "VDB file", error=FormatError)  # (no FIFO, device or folder)
    verify_trailer(path)  # never hand a corrupt file to OpenVDB: it can abort the process
    try:
        if metadata_only:
            grids = vdb.readAllGridMetadata(path)
        else:
            grids, _ = vdb.readAll(path)
    except Exception as e:  # OpenVDB raises RuntimeError, OSError, ValueError, ... on bad files
        raise _bad(path, f"OpenVDB cannot read it ({type(e).__name__}: {e})") from None
    by_name = {}
    for g in grids:
        by_name.setdefault(g.name, g)
    for name, tname in GRID_TYPES.items():
        g = by_name.get(name)
        if g is None:
            raise _bad(path, f"grid '{name}' is missing (file truncated?)")
        if type(g).__name__ != tname:
            raise _bad(path, f"grid '{name}' is a {type(g).__name__}, expected {tname}")
    return by_name


def _parse_meta(path, by_name):
    try:
        metas = {n: dict(by_name[n].metadata) for n in GRID_TYPES}
    except (RuntimeError, UnicodeError) as e:  # a key that is not UTF-8 (the bindings raise)
        raise _bad(path, f"OpenVDB cannot read its metadata ({e})") from None
    keys = ("format_version", "pair_id", "grid", "voxel_size", "active_voxels", "params", "digest")
    m0 = metas["index"]
    for k in keys:
        if META + k not in m0:
            raise _bad(path, f"metadata '{META + k}' is missing (not written by aniso3dtex?)")
        for n in ("density", "color"):
            if metas[n].get(META + k) != m0[META + k]:
                raise _bad(path, f"grid '{n}' disagrees with 'index' on metadata '{META + k}'")
    version = m0[META + "format_version"]
    if not isinstance(version, int) or version < 1:
        raise _bad(path, f"unknown VDB format version {version!r}")
    if version > VDB_FORMAT_VERSION:
        raise FormatError(f"{path}: written by a newer version ({version}) of aniso3dtex; "
                          f"this reader knows up to {VDB_FORMAT_VERSION}")
    try:
        grid = Grid.from_dict(json.loads(m0[META + "grid"]))
        params = json.loads(m0[META + "params"])
    except Exception as e:
        raise _bad(path, f"metadata is corrupt ({e})") from None
    pair_id = m0[META + "pair_id"]
    if not isinstance(pair_id, str):
        raise _bad(path, "metadata 'pair_id' is not a string")
    active = m0[META + "active_voxels"]
    if isinstance(active, bool) or not isinstance(active, int) or not 0 <= active <= grid.size:
        raise _bad(path, f"metadata 'active_voxels' {active!r} is not a count within the grid")
    # The transform must be the one write_vdb sets.
    t = by_name["index"].transform
    expect = np.asarray(transform_matrix(grid))
    try:
        got_t = np.asarray(t.indexToWorld((0.0, 0.0, 0.0)), dtype=np.float64)
        axes = np.asarray([t.indexToWorld(tuple(e)) for e in np.eye(3)], dtype=np.float64) - got_t
    except Exception as e:  # pragma: no cover
        raise _bad(path, f"grid transform is unusable ({e})") from None
    if not (np.allclose(got_t, expect[3, :3], rtol=1e-12, atol=1e-12 * grid.h)
            and np.allclose(axes, expect[:3, :3], rtol=1e-12, atol=1e-12 * grid.h)):
        raise _bad(path, "grid transform does not match the grid geometry in its metadata")
    return {"format_version": version, "pair_id": pair_id, "grid": grid, "origin": grid.lower,
            "h": grid.h, "dims": grid.dims, "metadata": params,
            "active_voxels": m0[META + "active_voxels"], "digest": m0[META + "digest"],
            "translation": got_t, "grid_metadata": metas, "grids": sorted(by_name)}


def read_vdb_metadata(path) -> dict:
    """Grid geometry, pair id, bake parameters and ``grids`` (the names of all the file's
    grids, the base ones and any extra), without reading the voxel trees."""
    return _parse_meta(os.fspath(path), _open(path, metadata_only=True))


def read_vdb(path) -> dict:
    """Read a VDB written by ``write_vdb``. Returns ``read_vdb_metadata``'s keys plus
    ``ijk`` (V, 3) int64, ``voxels`` (V,) int64 linear indices (sorted), ``bbox`` ((3,), (3,))
    inclusive index bounds or None, ``index`` (V,) int32, ``density`` (V,) float32 and
    ``color`` (V, 3) float32 — each grid's values at the active voxels."""
    path = os.fspath(path)
    by_name = _open(path, metadata_only=False)
    info = _parse_meta(path, by_name)
    grid = info["grid"]
    gi, gd, gc = by_name["index"], by_name["density"], by_name["color"]
    try:
        counts = [g.activeVoxelCount() for g in (gi, gd, gc)]
        backgrounds = (gi.background, gd.background, tuple(gc.background))
    except Exception as e:  # pragma: no cover
        raise _bad(path, f"grids are unreadable ({e})") from None
    V = info["active_voxels"]
    if counts != [V] * 3:
        raise _bad(path, f"active voxel counts {counts} do not match the recorded {V}")
    if backgrounds != (-1, 0.0, (0.0, 0.0, 0.0)):
        raise _bad(path, f"unexpected grid backgrounds {backgrounds}")
    ijk_parts, idx_parts, den_parts, col_parts = [], [], [], []
    bbox = None
    if V:
        lo, hi = (np.asarray(c, dtype=np.int64) for c in gi.evalActiveVoxelBoundingBox())
        bbox = (lo, hi)
        if np.any(lo < 0) or np.any(hi >= np.asarray(grid.dims)):
            raise _bad(path, f"active voxels {lo.tolist()}..{hi.tolist()} lie outside the grid {grid.dims}")
        ny, nz = int(hi[1] - lo[1] + 1), int(hi[2] - lo[2] + 1)
        thick = max(1, SLAB_VOXELS // (3 * ny * nz))
        for i0 in range(int(lo[0]), int(hi[0]) + 1, thick):
            shape = (min(thick, int(hi[0]) + 1 - i0), ny, nz)
            corner = (i0, int(lo[1]), int(lo[2]))
            di = np.empty(shape, np.int32)
            dd = np.empty(shape, np.float32)
            dc = np.empty(shape + (3,), np.float32)
            try:
                gi.copyToArray(di, corner)
                gd.copyToArray(dd, corner)
                gc.copyToArray(dc, corner)
            except Exception as e:  # pragma: no cover
                raise _bad(path, f"cannot read voxel values ({e})") from None
            rel = np.argwhere(di != -1)  # C order, so the result is sorted by linear index
            ijk_parts.append(rel + np.asarray(corner))
            idx_parts.append(di[rel[:, 0], rel[:, 1], rel[:, 2]])
            den_parts.append(dd[rel[:, 0], rel[:, 1], rel[:, 2]])
            col_parts.append(dc[rel[:, 0], rel[:, 1], rel[:, 2]])
    cat = lambda parts, shape, dt: np.concatenate(parts) if parts else np.zeros(shape, dt)
    ijk = cat(ijk_parts, (0, 3), np.int64).astype(np.int64)
    index = cat(idx_parts, (0,), np.int32)
    density = cat(den_parts, (0,), np.float32)
    color = cat(col_parts, (0, 3), np.float32)
    if len(ijk) != V:
        raise _bad(path, f"{len(ijk)} voxels carry a record number, {V} are active")
    if _digest(info["pair_id"], grid, ijk, index, density, color) != info["digest"]:
        raise _bad(path, "content digest mismatch (file is corrupt)")
    info.update(ijk=ijk, voxels=grid.ravel(ijk), bbox=bbox, index=index, density=density, color=color)
    return info
