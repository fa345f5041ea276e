"""The ``.a3t`` sidecar: a texture's full per-voxel payload in a small binary container that
NumPy and the standard library alone can read (byte layout in ``docs/format.md``).

Layout (all integers little-endian)::

    0    8 bytes   magic  b"\\x89A3T\\r\\n\\x1a\\n"
    8    uint32    format version (FORMAT_VERSION)
    12   uint32    reserved, 0
    16   uint64    H = length of the JSON header in bytes
    24   H bytes   UTF-8 JSON: {"version", "header", "arrays": [table entries]}
    ...  payload   the arrays' bytes (zlib or raw), at the offsets named in the table
    end  32 bytes  SHA-256 of every byte before it

Why SHA-256 rather than crc32 + length: it costs ~2 ms per MB (measured 560 MB/s; zlib at
level 6 is ~10x slower, so the write is dominated by compression anyway), detects corruption
with certainty rather than 1 - 2**-32, and doubles as a content id. The version is read before the
checksum so that a newer file is reported as newer, not as corrupt.

Compression (measured on the 64-voxel ``sample:tree``, 61k active voxels, at level 6): each
array is zlib-compressed when that makes it smaller. basic 19.6 MB raw -> 5.7 MB (0.29),
improved 9.3 -> 2.1 MB (0.22), isotropic 1.29 -> 0.60 MB (0.47). Reading compressed costs 0.2 s
for the basic file vs 0.07 s raw. The writer deflates at ``ZLIB_LEVEL`` in 1 MB pieces on the
core's threads (``_deflate_all``); each array is still one ordinary zlib stream.

Writes are atomic: a temp file in the target's directory, fsync, ``os.replace``, then a
best-effort fsync of the directory. ``prepare_sidecar`` + ``commit`` split this in two so
``core.store`` can write two files and rename them together.
"""
from __future__ import annotations

import hashlib
import json
import os
import struct
import zlib

import numpy as np

from . import files
from .errors import FormatError, InputError

FORMAT_VERSION = 1
MAGIC = b"\x89A3T\r\n\x1a\n"
_PREAMBLE = struct.Struct("<8sIIQ")  # magic, version, reserved, header length
_DIGEST = 32
#: Stored dtypes (always little-endian). Anything else is refused on write and on read.
DTYPES = ("|b1", "|u1", "|i1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f2", "<f4", "<f8")
ENCODINGS = ("raw", "zlib")
_MAX_HEADER = 64 * 2**20  # a sane bound so a corrupt length cannot make us allocate terabytes
_MAX_NDIM = 8
#: deflate expands at most ~1032:1 (zlib's FAQ); an array declaring more than this many bytes
#: per stored byte is refused before it is inflated.
ZLIB_MAX_RATIO = 1032
_ZLIB_SLACK = 64
#: zlib level of the writer. Measured on the sample tree's improved:24 payload (arrays summed,
#: pieced deflate, bench/write.py's texture): 256^3, 17.46 MB at level 6 in 2.27 CPU s; level
#: 4: +0.6 % bytes in 0.87 s; level 1: +4.3 % in 0.67 s. 50^3: level 4 +0.4 %, level 1 +2.6 %.
#: Level 1 is the fastest for a few percent (the budget: +10 % at 50^3); any level reads back
#: the same way.
ZLIB_LEVEL = 1


# -- atomic files: core.files (kept importable here for core.vdb and older callers) ------------
temp_path, commit = files.temp_path, files.commit


# -- writing ------------------------------------------------------------------------------
def write_sidecar(path, header: dict, arrays: dict, *, compress: bool = True,
                  level: int = ZLIB_LEVEL) -> int:
    """Write ``header`` (JSON-able dict) and ``arrays`` (name -> ndarray) to ``path``
    atomically. ``level``: zlib level 1 (fast) .. 9. Returns the file size in bytes."""
    tmp = prepare_sidecar(path, header, arrays, compress=compress, level=level)
    size = os.path.getsize(tmp)
    commit(tmp, path)
    return size


def prepare_sidecar(path, header: dict, arrays: dict, *, compress: bool = True,
                    level: int = ZLIB_LEVEL) -> str:
    """Write the sidecar to a fsynced temp file next to ``path`` and return its name."""
    blob_parts, table = _encode_arrays(arrays, compress, level)
    with temp_path(path) as tmp:
        _write_file(tmp, header, blob_parts, table)
        return tmp


def _encode_arrays(arrays: dict, compress: bool, level: int = ZLIB_LEVEL):
    if not isinstance(arrays, dict):
        raise InputError("sidecar arrays must be a dict of name -> numpy array")
    raws, table = [], []
    for name, value in arrays.items():
        if not isinstance(name, str) or not name:
            raise InputError(f"sidecar array names must be non-empty strings, got {name!r}")
        a = np.asarray(value)
        dt = a.dtype.newbyteorder("<") if a.dtype.kind in "biuf" else a.dtype
        if dt.str not in DTYPES:
            raise InputError(f"sidecar array {name!r} has dtype {a.dtype}, which is not storable "
                             f"(allowed: {', '.join(DTYPES)})")
        raws.append(memoryview(np.ascontiguousarray(a, dtype=dt).reshape(-1).view(np.uint8)))
        table.append({"name": name, "dtype": dt.str, "shape": [int(s) for s in a.shape],
                      "encoding": "raw", "offset": 0, "length": 0, "nbytes": len(raws[-1])})
    packed = _deflate_all(raws, level, [_worth_deflating(r, level) for r in raws]) if compress \
        else [None] * len(raws)
    parts = []
    for raw, z, entry in zip(raws, packed, table):
        data = raw
        if z is not None and len(z) < len(raw):
            data, entry["encoding"] = z, "zlib"
        entry["length"] = len(data)
        parts.append(data)
    return parts, table


#: Deflate works on pieces of this many bytes, all arrays' pieces on ``core.jobs.THREADS``
#: threads (zlib releases the GIL). Each piece is primed with the 32 kB before it (deflate's
#: whole window), so the stream compresses as well as one deflate pass would.
DEFLATE_PIECE = 1 << 20
_WINDOW = 1 << 15


#: An array is stored raw, without trying to deflate it whole, when a sample of it
#: (``_SAMPLE`` bytes at each of its start, middle and end) deflates to more than this share of
#: its size: float16 areas, the correlation's per-voxel codes (sample tree at 128^3: 0.89-0.92,
#: 2.9-9 MB/s of one loaded core at level 1, the slowest pieces of the write). Storing them raw
#: costs ~3 % of the sidecar's bytes (docs/performance.md, "Session 5: the write").
RAW_ABOVE = 0.88
_SAMPLE = 1 << 14


def _worth_deflating(raw, level) -> bool:
    n = len(raw)
    if n <= 3 * _SAMPLE:
        return True  # small: one deflate costs little, and decides exactly
    sample = b"".join(bytes(raw[a:a + _SAMPLE]) for a in (0, (n - _SAMPLE) // 2, n - _SAMPLE))
    return len(zlib.compress(sample, level)) <= RAW_ABOVE * len(sample)


def _deflate_all(raws: list, level: int, wanted=None) -> list:
    """One zlib stream (RFC 1950) per buffer, the way pigz builds them: raw deflate pieces,
    each but the last ended by a sync flush (a byte-aligned empty stored block, so pieces
    concatenate into one valid deflate stream), between zlib's 2-byte header and the Adler-32
    of the whole buffer. Any zlib reader inflates it as one stream; ``_inflate`` included.
    ``wanted``: per buffer, False leaves it undeflated (None in the result)."""
    from .jobs import map_blocks

    wanted = [True] * len(raws) if wanted is None else wanted
    tasks = [(i, a) for i, raw in enumerate(raws) if wanted[i]
             for a in range(0, len(raw), DEFLATE_PIECE)]

    def piece(k, _stop):
        i, a = tasks[k]
        raw = raws[i]
        end = min(a + DEFLATE_PIECE, len(raw))
        c = zlib.compressobj(level, zlib.DEFLATED, -15, zdict=raw[max(0, a - _WINDOW):a]) \
            if a else zlib.compressobj(level, zlib.DEFLATED, -15)
        return c.compress(raw[a:end]) + c.flush(zlib.Z_FINISH if end == len(raw) else zlib.Z_SYNC_FLUSH)

    pieces = map_blocks(piece, len(tasks), 1) if tasks else []
    head = zlib.compress(b"", level)[:2]  # CMF/FLG as zlib writes them for this level
    out = [[] for _ in raws]
    for (i, _), p in zip(tasks, pieces):
        out[i].append(p)
    return [head + b"".join(p) + struct.pack(">I", zlib.adler32(raw)) if len(raw) and w else None
            for raw, p, w in zip(raws, out, wanted)]


def _header_bytes(header, table, payload_start_guess):
    for entry, off in zip(table, payload_start_guess):
        entry["offset"] = off
    doc = {"version": FORMAT_VERSION, "header": header, "arrays": table}
    try:
        return json.dumps(doc, allow_nan=False, sort_keys=True, separators=(",", ":")).encode("utf-8")
    except (TypeError, ValueError) as e:
        raise InputError(f"sidecar header is not JSON-serialisable: {e}") from None


def _write_file(tmp, header, parts, table):
    if not isinstance(header, dict):
        raise InputError("sidecar header must be a dict")
    # Offsets depend on the header length, which depends on the offsets' digits: iterate
    # until the length is stable (it only grows, so this ends after a few rounds).
    hb = _header_bytes(header, table, [0] * len(table))
    while True:
        offsets, pos = [], _PREAMBLE.size + len(hb)
        for p in parts:
            offsets.append(pos)
            pos += len(p)
        hb_new = _header_bytes(header, table, offsets)
        stable = len(hb_new) == len(hb)
        hb = hb_new
        if stable:
            break
    h = hashlib.sha256()
    with open(tmp, "wb") as f:
        for chunk in (_PREAMBLE.pack(MAGIC, FORMAT_VERSION, 0, len(hb)), hb, *parts):
            f.write(chunk)
            h.update(chunk)
        f.write(h.digest())
        f.flush()
        os.fsync(f.fileno())


# -- reading ------------------------------------------------------------------------------
def read_sidecar(path, check=None, budget=None):
    """Read a sidecar -> ``(header, arrays)``. Any problem raises ``FormatError`` naming the
    file; arrays are returned only after the checksum and every table entry check out.

    ``check(header, declared)``, if given, sees the header and the declared arrays (name ->
    (dtype str, shape tuple)) before anything is inflated and raises to refuse them (core.store
    checks them against the kind's schema there). The file must be a regular file; it, and the
    arrays it declares, must fit the memory budget (bytes, None: core.budget's default)."""
    path, data = _read(path, budget)
    header, table = _parse(path, data)
    _check_declared(path, header, table, len(data), check, budget)
    return header, _inflate(path, data, table)


def read_declared(path, check=None, budget=None):
    """``(header, table entries)`` of a sidecar, checked like :func:`read_sidecar` but with no
    array inflated (``info`` and the memory bench)."""
    path, data = _read(path, budget)
    header, table = _parse(path, data)
    _check_declared(path, header, table, len(data), check, budget)
    return header, table


def read_table(path):
    """The array table entries of a sidecar (dicts: name, dtype, shape, nbytes, ...)."""
    return read_declared(path)[1]


def _read(path, budget):
    from .budget import resolve_budget

    path = os.fspath(path)
    data = files.read_bytes(path, "sidecar", limit=resolve_budget(budget), error=FormatError)
    return path, data


def _bad(path, problem):
    return FormatError(f"{path}: not a valid aniso3dtex sidecar: {problem}")


def _parse(path, data: bytes):
    """(header, checked table entries) of the file's bytes: magic, version, checksum, JSON."""
    n = len(data)
    if n < _PREAMBLE.size:
        if data[: min(n, 8)] != MAGIC[: min(n, 8)]:
            raise _bad(path, "wrong magic bytes (not an .a3t file)")
        raise _bad(path, f"file is truncated ({n} bytes)")
    magic, version, reserved, hlen = _PREAMBLE.unpack_from(data, 0)
    if magic != MAGIC:
        raise _bad(path, "wrong magic bytes (not an .a3t file)")
    if version > FORMAT_VERSION:
        raise FormatError(f"{path}: written by a newer version ({version}) of aniso3dtex; "
                          f"this reader knows up to {FORMAT_VERSION}")
    if version < 1:
        raise _bad(path, f"unknown format version {version}")
    if hlen > _MAX_HEADER or _PREAMBLE.size + hlen + _DIGEST > n:
        raise _bad(path, f"file is truncated or corrupt (header length {hlen}, file {n} bytes)")
    body = memoryview(data)[: n - _DIGEST]
    if hashlib.sha256(body).digest() != data[n - _DIGEST:]:
        raise _bad(path, "checksum mismatch (file is truncated or corrupt)")
    try:
        doc = json.loads(bytes(body[_PREAMBLE.size: _PREAMBLE.size + hlen]).decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise _bad(path, f"header is not valid JSON: {e}") from None
    except RecursionError:
        raise _bad(path, "header is nested too deeply") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("header"), dict) \
            or not isinstance(doc.get("arrays"), list) or doc.get("version") != version:
        raise _bad(path, "header lacks 'version', 'header' or 'arrays', or they disagree")
    payload_start, payload_end = _PREAMBLE.size + hlen, n - _DIGEST
    table, names = [], set()
    for i, entry in enumerate(doc["arrays"]):
        name, dtype, shape, enc, off, length, nbytes = _check_entry(path, i, entry)
        if name in names:
            raise _bad(path, f"array {name!r} appears twice")
        names.add(name)
        if off < payload_start or off + length > payload_end:
            raise _bad(path, f"array {name!r} lies outside the payload ({off}+{length})")
        if enc == "raw" and length != nbytes:
            raise _bad(path, f"array {name!r}: stored length {length} != {nbytes} bytes")
        if enc == "zlib" and nbytes > ZLIB_MAX_RATIO * length + _ZLIB_SLACK:
            raise _bad(path, f"array {name!r} declares {nbytes} bytes from {length} compressed "
                             f"bytes, more than deflate can expand")
        table.append({"name": name, "dtype": dtype, "shape": shape, "encoding": enc,
                      "offset": off, "length": length, "nbytes": nbytes})
    return doc["header"], table


def _check_declared(path, header, table, file_bytes, check, budget):
    """The caller's schema check, then the memory budget, on the declared arrays."""
    if check is not None:
        check(header, {e["name"]: (e["dtype"].str, e["shape"]) for e in table})
    from .budget import estimate_load, refuse_over

    refuse_over(estimate_load(file_bytes, table), budget, f"loading {path}",
                "raise the memory budget or use a machine with more memory")


def _inflate(path, data, table) -> dict:
    body = memoryview(data)[: len(data) - _DIGEST]
    arrays = {}
    for e in table:
        name, nbytes = e["name"], e["nbytes"]
        chunk = body[e["offset"]: e["offset"] + e["length"]]
        if e["encoding"] == "zlib":
            try:
                d = zlib.decompressobj()
                raw = d.decompress(chunk, nbytes + 1)  # bounded: never more than declared
                if not d.eof or d.unused_data or len(raw) != nbytes:
                    raise zlib.error("length mismatch")
            except zlib.error as exc:
                raise _bad(path, f"array {name!r}: compressed data is corrupt ({exc})") from None
        else:
            raw = chunk
        arrays[name] = np.frombuffer(bytearray(raw), dtype=e["dtype"]).reshape(e["shape"])
    return arrays


def _is_int(v):
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _check_entry(path, i, e):
    if not isinstance(e, dict):
        raise _bad(path, f"array table entry {i} is not an object")
    name = e.get("name")
    if not isinstance(name, str) or not name:
        raise _bad(path, f"array table entry {i} has no name")
    dtype, shape, enc = e.get("dtype"), e.get("shape"), e.get("encoding")
    off, length, nbytes = e.get("offset"), e.get("length"), e.get("nbytes")
    if dtype not in DTYPES:
        raise _bad(path, f"array {name!r} has unsupported dtype {dtype!r}")
    if enc not in ENCODINGS:
        raise _bad(path, f"array {name!r} has unknown encoding {enc!r}")
    if not (isinstance(shape, list) and len(shape) <= _MAX_NDIM and all(_is_int(s) for s in shape)):
        raise _bad(path, f"array {name!r} has an invalid shape {shape!r}")
    if not (_is_int(off) and _is_int(length) and _is_int(nbytes)):
        raise _bad(path, f"array {name!r} has invalid offset/length fields")
    dt = np.dtype(dtype)
    expect = dt.itemsize
    for s in shape:
        expect *= s
    if expect != nbytes:
        raise _bad(path, f"array {name!r}: shape {shape} of {dtype} needs {expect} bytes, "
                         f"table says {nbytes}")
    return name, dt, tuple(shape), enc, off, length, nbytes
