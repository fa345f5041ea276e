"""OpenVDB's file format, written from NumPy arrays (the write side of ``core.vdb``).

Why not the ``openvdb`` module's ``copyFromArray`` + ``write``: a grid is built from dense
boxes (every box voxel scanned, ~10 ns each, one thread, the GIL held) and then serialised
voxel by voxel; for the bake's nine grids that was 0.13 s at 128^3 and 0.8 s at 256^3, more
than OpenVDB needs to level-set the same mesh. The tree of a set of active voxels is fixed by
their coordinates, and all the grids of a bake share it, so it is laid out once here
(vectorised) and each grid's payload is one scatter of its values into that layout.

What is written is what OpenVDB 12 writes for a ``Tree_*_5_4_3`` grid (file format version
224, ``io::Archive::write``): the header, the file metadata, then per grid its descriptor
(name, type, byte offsets), compression flags, metadata, transform, topology (root ->
32^3 internal nodes -> 16^3 internal nodes -> 8^3 leaves, each node's child and value masks)
and the leaves' buffers (value mask, a mask-compression byte, the active values). The
compression is ``COMPRESS_ACTIVE_MASK`` alone: only active values are stored, inactive ones
are the background (what OpenVDB's blosc would add saves ~10 % on these float payloads).
The grid statistics OpenVDB adds (``file_bbox_min/max``, ``file_voxel_count``,
``file_mem_bytes``, ``file_compression``) are written the same way; ``file_mem_bytes`` is
OpenVDB 12's in-memory size of such a tree (:data:`_MEM_BYTES`, measured, and compared with
OpenVDB's own figure in tests/test_vdb.py). The transform's bytes are OpenVDB's own: it
serialises an empty grid with the transform and the bytes are copied (its matrix
decomposition rounds the scale its own way).

Only non-negative coordinates below 2^31 are supported (a Grid's voxel indices).
"""
from __future__ import annotations

import hashlib
import struct
import uuid
from dataclasses import dataclass

import numpy as np

FILE_VERSION = 224  # OPENVDB_FILE_VERSION of OpenVDB 12
LIBRARY_VERSION = (12, 0)
_MAGIC = 0x56444220  # "VDB " as OpenVDB's int64 magic number
COMPRESS_ACTIVE_MASK = 0x2
_NO_MASK_OR_INACTIVE_VALS = 0  # leaf/node mask-compression byte: inactive values = background

#: value type -> (OpenVDB tree type, numpy dtype of one component, components)
TYPES = {"float": ("Tree_float_5_4_3", "<f4", 1), "vec3s": ("Tree_vec3s_5_4_3", "<f4", 3),
         "int32": ("Tree_int32_5_4_3", "<i4", 1)}
#: OpenVDB 12's memUsage() of a Tree_*_5_4_3 per value size: (base, per 32^3 node, per 16^3
#: node, per leaf) bytes -- what its writer records as ``file_mem_bytes`` (fitted exactly on
#: grids it built; tests/test_vdb.py compares with OpenVDB's figure)
_MEM_BYTES = {4: (1304, 270348, 33804, 2144), 12: (1320, 532492, 66572, 6240)}


def _string(s: str) -> bytes:
    b = s.encode("utf-8")
    return struct.pack("<I", len(b)) + b


class Int64(int):
    """An int stored as OpenVDB's int64 metadata whatever its size (the grid statistics)."""


def _meta_value(value) -> tuple:
    """(OpenVDB metadata type name, value bytes) of a Python value, typed as the ``openvdb``
    module types them (int -> int32 when it fits, else int64; float -> double)."""
    if isinstance(value, Int64):
        return "int64", struct.pack("<q", int(value))
    if isinstance(value, bool):
        return "bool", struct.pack("<?", value)
    if isinstance(value, (int, np.integer)):
        v = int(value)
        return ("int32", struct.pack("<i", v)) if -2**31 <= v < 2**31 else ("int64", struct.pack("<q", v))
    if isinstance(value, (float, np.floating)):
        return "double", struct.pack("<d", float(value))
    if isinstance(value, str):
        return "string", value.encode("utf-8")
    if isinstance(value, tuple) and len(value) == 3 and all(isinstance(v, int) for v in value):
        return "vec3i", struct.pack("<3i", *value)
    raise TypeError(f"unsupported VDB metadata value {value!r}")


def meta_map(items: dict) -> bytes:
    """A MetaMap as ``MetaMap::writeMeta`` writes it: count, then (name, type, size, value)
    per entry in name order (OpenVDB keeps them in a std::map)."""
    out = [struct.pack("<I", len(items))]
    for name in sorted(items):
        typ, data = _meta_value(items[name])
        out += [_string(name), _string(typ), struct.pack("<I", len(data)), data]
    return b"".join(out)


def transform_bytes(vdb, xform, scratch) -> bytes:
    """The serialised transform (map type name + map) exactly as OpenVDB writes it: read
    back from a file of one empty grid written by the ``openvdb`` module to ``scratch`` (the
    writer's own temp file, overwritten next: the output's folder is the one place known to
    be writable)."""
    g = vdb.FloatGrid(0.0)
    g.name = "t"
    g.transform = xform
    vdb.write(scratch, [g])
    with open(scratch, "rb") as f:
        data = f.read()
    p = 20 + 1 + 36  # magic, versions, offsets flag, UUID
    p = _skip_meta(data, p)
    p += 4  # grid count
    for _ in range(3):  # unique name, type, instance parent
        p += 4 + struct.unpack_from("<I", data, p)[0]
    _, block_pos, _ = struct.unpack_from("<qqq", data, p)
    p += 24 + 4  # stream positions, compression flags
    p = _skip_meta(data, p)
    # an empty float tree's topology: buffer count, background, tile and child counts
    return data[p:block_pos - 16]


#: :func:`linear_transform_bytes`'s results by matrix (a few grids a session; bounded).
_TRANSFORMS: dict = {}


def linear_transform_bytes(vdb, matrix, scratch) -> bytes:
    """:func:`transform_bytes` of ``vdb.createLinearTransform(matrix)``, once per matrix in a
    process: the bytes depend on the matrix alone, and each save wrote, read back and then
    overwrote a scratch file for them (one more file operation in the output folder, whose
    wall time under load was up to 15 ms of a 20 ms save)."""
    key = tuple(tuple(float(v) for v in row) for row in matrix)
    data = _TRANSFORMS.get(key)
    if data is None:
        data = transform_bytes(vdb, vdb.createLinearTransform(matrix), scratch)
        if len(_TRANSFORMS) >= 64:
            _TRANSFORMS.clear()
        _TRANSFORMS[key] = data
    return data


def _skip_meta(data: bytes, p: int) -> int:
    (count,) = struct.unpack_from("<I", data, p)
    p += 4
    for _ in range(count):
        for _ in range(3):  # name, type name, value (each length-prefixed)
            p += 4 + struct.unpack_from("<I", data, p)[0]
    return p


@dataclass
class Layout:
    """The tree of a set of active voxels, shared by every grid written on it."""

    order: np.ndarray  # (V,) voxels in tree order (indices into the caller's arrays)
    leaf_masks: np.ndarray  # (L, 64) uint8 value masks of the leaves, in tree order
    leaf_counts: np.ndarray  # (L,) active voxels per leaf
    leaf_key: np.ndarray  # (L,) int64 root << 27 | 16^3 node's offset << 12 | leaf's offset
    n4_starts: np.ndarray  # first leaf of each 16^3 node
    n5_starts: np.ndarray  # first 16^3 node of each 32^3 node
    n5_origins: list  # (x, y, z) of each 32^3 node
    bbox: tuple  # (min ijk, max ijk) of the active voxels as int tuples, or None

    @property
    def n_voxels(self) -> int:
        return int(len(self.order))


def layout(ijk: np.ndarray) -> Layout:
    """The tree over voxels ``ijk`` (V, 3) int: unique, in [0, 2^31), sorted by (x, y, z)
    (a Grid's sorted linear indices, unravelled)."""
    ijk = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
    V = len(ijk)
    none = np.zeros(0, np.int64)
    if V == 0:
        return Layout(none, np.zeros((0, 64), np.uint8), none, none, none, none, [], None)
    x, y, z = (np.ascontiguousarray(ijk[:, c]) for c in range(3))
    hi = max(int(x.max()), int(y.max()), int(z.max()))
    if min(int(x.min()), int(y.min()), int(z.min())) < 0 or hi >= 2**31:
        raise ValueError("vdb_file.layout needs voxel coordinates in [0, 2^31)")
    # tree order: 32^3 nodes by origin (lexicographic, as the root's std::map<Coord>), then
    # the 16^3 child's offset in it, the leaf's offset in that (all x-major), as one key per
    # leaf; within a leaf OpenVDB orders voxels by (x, y, z) offset, which is the callers'
    # order (sorted linear indices), so a stable sort by the leaf key alone is the tree order
    wide = hi >= 4096  # more than one 32^3 node per axis: the key needs int64
    it = np.int64 if wide else np.int32
    x, y, z = x.astype(it), y.astype(it), z.astype(it)
    leaf_key = ((x >> 7) << 10 | (y >> 7 & 31) << 5 | (z >> 7 & 31)) << 12
    leaf_key |= (x >> 3 & 15) << 8 | (y >> 3 & 15) << 4 | (z >> 3 & 15)
    if wide:
        # the 32^3 node's rank among the distinct origins (in their lexicographic order), not
        # its packed origin: a packed (x, y, z) >> 12 takes up to 57 bits, and shifted past the
        # 27 bits below it wraps int64 (coordinates past 2^24 then merged or misplaced nodes)
        packed = (x >> 12) << 38 | (y >> 12) << 19 | (z >> 12)  # each < 2^19
        root = np.unique(packed, return_inverse=True)[1].reshape(-1).astype(np.int64)
        leaf_key = (root << 27) | (leaf_key & ((1 << 27) - 1))
    order = np.argsort(leaf_key, kind="stable")
    leaf_key = leaf_key[order]
    first = np.ones(V, dtype=bool)
    first[1:] = leaf_key[1:] != leaf_key[:-1]
    starts = np.flatnonzero(first)
    off = ((x & 7) << 6 | (y & 7) << 3 | (z & 7))[order]
    if not np.all((off[1:] > off[:-1]) | first[1:]):
        raise ValueError("vdb_file.layout needs unique voxels sorted by (x, y, z)")
    L = len(starts)
    bits = np.zeros((L, 512), dtype=bool)
    bits[np.cumsum(first) - 1, off] = True
    leaf_masks = np.packbits(bits, axis=1, bitorder="little")  # NodeMask: word-LE, bit n
    lk = leaf_key[starts].astype(np.int64)
    n4_key = lk >> 12
    n4_starts = np.flatnonzero(np.concatenate([[True], n4_key[1:] != n4_key[:-1]]))
    n5_key = n4_key[n4_starts] >> 15
    n5_starts = np.flatnonzero(np.concatenate([[True], n5_key[1:] != n5_key[:-1]]))
    corner = ijk[order[starts[n4_starts[n5_starts]]]]
    origins = [tuple(int(c) for c in (v >> 12) << 12) for v in corner]
    lo = tuple(int(ijk[:, c].min()) for c in range(3))
    hi = tuple(int(ijk[:, c].max()) for c in range(3))
    return Layout(order, leaf_masks, np.diff(np.append(starts, V)), lk, n4_starts, n5_starts,
                  origins, (lo, hi))


def _tiles(lay: Layout, payload: np.ndarray) -> np.ndarray:
    """(L,) bool: the leaves OpenVDB stores as an active tile instead -- all 512 voxels
    active with one value (``tools::copyFromDense`` prunes those; so do we, so a file holds
    the tree OpenVDB would build). ``payload`` (V, components) in tree order."""
    full = lay.leaf_counts == 512
    if not full.any():
        return full
    starts = np.cumsum(lay.leaf_counts) - lay.leaf_counts
    same = np.ones(len(full), dtype=bool)
    for c in range(payload.shape[1]):
        col = payload[:, c]
        same &= np.minimum.reduceat(col, starts) == np.maximum.reduceat(col, starts)
    return full & same


def _topology(lay: Layout, tiles: np.ndarray, tile_values: np.ndarray) -> bytes:
    """The topology after the background: no root tiles, then each 32^3 node (origin, child
    and value masks, a mask-compression byte: its inactive values are the background and it
    has no active tiles) and its 16^3 children the same way -- their active tiles' values
    after the byte -- each followed by its child leaves' value masks."""
    parts = [struct.pack("<II", 0, len(lay.n5_starts))]
    if not len(lay.n5_starts):
        return parts[0]
    L = len(lay.leaf_key)
    n4_key = lay.leaf_key[lay.n4_starts] >> 12
    n4_ends = np.append(lay.n4_starts[1:], L)
    n5_ends = np.append(lay.n5_starts[1:], len(lay.n4_starts))
    zero4096 = bytes(4096)
    for n5, (a5, b5) in enumerate(zip(lay.n5_starts.tolist(), n5_ends.tolist())):
        child = np.zeros(32768, dtype=bool)
        child[n4_key[a5:b5] & 32767] = True
        parts += [struct.pack("<3i", *lay.n5_origins[n5]),
                  np.packbits(child, bitorder="little").tobytes(), zero4096, b"\x00"]
        for a4, b4 in zip(lay.n4_starts[a5:b5].tolist(), n4_ends[a5:b5].tolist()):
            slot = lay.leaf_key[a4:b4] & 4095
            tile = tiles[a4:b4]
            child = np.zeros(4096, dtype=bool)
            active = np.zeros(4096, dtype=bool)
            child[slot[~tile]] = True
            active[slot[tile]] = True
            parts += [np.packbits(child, bitorder="little").tobytes(),
                      np.packbits(active, bitorder="little").tobytes(), b"\x00",
                      tile_values[a4:b4][tile].tobytes() if len(tile_values) else b"",
                      lay.leaf_masks[a4:b4][~tile].tobytes()]
    return b"".join(parts)


def _buffers(lay: Layout, payload: np.ndarray, leaves: np.ndarray) -> np.ndarray:
    """The buffers of leaves ``leaves`` (bool (L,)): per leaf its value mask, the
    mask-compression byte and its active values, as one uint8 array; ``payload`` (V, c) in
    tree order."""
    itemsize = payload.dtype.itemsize * payload.shape[1]
    counts = lay.leaf_counts
    data = payload
    if not leaves.all():
        data = payload[np.repeat(leaves, counts)]
        counts = counts[leaves]
    data = np.ascontiguousarray(data).view(np.uint8).reshape(-1)
    head = 64 + 1
    sizes = head + counts * itemsize
    starts = np.cumsum(sizes) - sizes
    out = np.empty(int(sizes.sum()), dtype=np.uint8)
    hpos = (starts[:, None] + np.arange(head)).reshape(-1)
    is_head = np.zeros(len(out), dtype=bool)
    is_head[hpos] = True
    heads = np.zeros((len(counts), head), dtype=np.uint8)  # column 64: byte 0, see _topology
    heads[:, :64] = lay.leaf_masks[leaves]
    out[hpos] = heads.reshape(-1)
    out[~is_head] = data
    return out


def write(f, lay: Layout, grids: list, file_meta: dict, transform: bytes) -> bytes:
    """Write a VDB file to the open binary file ``f``; returns the SHA-256 of its bytes.

    ``grids``: [(name, value type (a key of TYPES), values (V,) or (V, 3) in the caller's
    voxel order, background, grid metadata dict, grid class name or None)]."""
    h = hashlib.sha256()

    def emit(chunks):  # streamed grid by grid: one grid's buffers in memory at a time
        for chunk in chunks:
            h.update(chunk)
            f.write(chunk)

    out = [struct.pack("<qIII", _MAGIC, FILE_VERSION, *LIBRARY_VERSION), b"\x01",
           str(uuid.uuid4()).upper().encode("ascii"), meta_map(file_meta),
           struct.pack("<i", len(grids))]
    emit(out)
    pos = sum(len(b) for b in out)
    n5, n4 = len(lay.n5_starts), len(lay.n4_starts)
    plain = None  # the topology of grids without tiles: the same for all
    for name, vtype, values, background, meta, grid_class in grids:
        tree_type, comp_dtype, comps = TYPES[vtype]
        payload = np.asarray(values, dtype=comp_dtype).reshape(lay.n_voxels, comps)[lay.order]
        tiles = _tiles(lay, payload)
        tile_values = payload[np.cumsum(lay.leaf_counts) - lay.leaf_counts] if tiles.any() else payload[:0]
        nl = int(len(tiles) - tiles.sum())
        base, m5, m4, ml = _MEM_BYTES[4 * comps]
        stats = {"file_compression": "active values", "name": name,
                 "file_voxel_count": Int64(lay.n_voxels),
                 "file_mem_bytes": Int64(base + m5 * n5 + m4 * n4 + ml * nl)}
        lo, hi = lay.bbox or ((2**31 - 1,) * 3, (-2**31,) * 3)  # OpenVDB's empty bbox
        stats["file_bbox_min"], stats["file_bbox_max"] = lo, hi
        if grid_class is not None:
            stats["class"] = grid_class
        bg = np.asarray(background, dtype=comp_dtype).reshape(comps).tobytes()
        head = b"".join([_string(name), _string(tree_type), _string("")])
        body = [struct.pack("<I", COMPRESS_ACTIVE_MASK), meta_map({**meta, **stats}), transform,
                struct.pack("<i", 1), bg, None]
        if tiles.any():
            body[-1] = _topology(lay, tiles, tile_values)
        else:
            plain = body[-1] = plain if plain is not None else _topology(lay, tiles, tile_values)
        grid_pos = pos + len(head) + 24
        block_pos = grid_pos + sum(len(b) for b in body)
        buffers = _buffers(lay, payload, ~tiles)
        end_pos = block_pos + len(buffers)
        emit([head, struct.pack("<qqq", grid_pos, block_pos, end_pos), *body, buffers])
        pos = end_pos
    return h.digest()
