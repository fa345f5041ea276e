"""The Directional Volume material's VDB, ``PREFIX.directional.vdb``: derived from a bake's
pair when a Volume first needs it, not written by every bake.

Only the add-on's Directional material (Cycles' OSL) reads the per-voxel SGGX grids
(``core.sggx.volume_grids``); fitting them costs as much as the rest of the write (sample
tree at 256^3: ~1 s of a 3.7 s save). So ``core.store.save`` writes ``PREFIX.vdb`` with the
base grids alone, and :func:`ensure` makes the directional file from ``PREFIX.a3t`` (which
holds the whole texture): the base grids of the loaded texture plus the directional ones,
with the pair's ``pair_id``. The file is reused while its pair id matches the sidecar's and
it carries every grid ``volume_grids`` lists today (``VOLUME_GRIDS``); otherwise it is written again (a temp
file, then a rename: never half-written). A ``PREFIX.vdb`` of an older bake that carries the
directional grids itself is used as it is.

The name cannot be another bake's ``.vdb``: ``core.store.check_prefix`` refuses prefixes
ending in ``DIRECTIONAL_SUFFIX``.

Reconstruction (``reconstruct``). Cycles reads a volume grid with a stochastic trilinear
lookup: each lookup picks one of the eight voxels around the point with the trilinear
weights, each grid independently. The ray marcher holds one constant value per voxel. Two
consequences on foliage, a sparse cloud of dense card voxels:

* trilinear spreads a voxel over the cells around it (a tent of +-1 voxel instead of a box
  of +-1/2), which keeps each ray's depth on average but covers more of the image (1 - e^-t
  is concave): the bush's Directional Volume covered 11 % more than the ray marcher with the
  same depth toward the eye. So the derived file holds each voxel as ``SUPERSAMPLE``^3 voxels
  of edge h / k (densities per the new voxel length: density / k, S / k^2): the blend then
  spans a band of h / k at the voxels' faces (docs/fidelity.md measures the gain and cost);
* a lookup in that band picks the colour's voxel and S's independently, so beside empty space
  the colour reads empty (black) while S reads the voxel: a pure absorber. So the colour and
  the side grids are dilated by one voxel into empty space (density and S zero there): their
  value there is the density-weighted mean of the occupied neighbours'.
"""
from __future__ import annotations

import os

import numpy as np

from . import files, sggx, sidecar, store, vdb
from .errors import FormatError, InputError
from .grid import MAX_VOXELS, Grid

DIRECTIONAL_SUFFIX = store.DIRECTIONAL_SUFFIX
#: Each voxel of the derived file becomes k^3 voxels of edge h / k (``reconstruct``); 3 brings
#: the bush's Directional Volume within 5 % of the polygons' coverage (2: +5.7 %, 1: +11.6 %;
#: docs/fidelity.md).
SUPERSAMPLE = 3
#: Supersampling is lowered (down to 1) while the derived file's voxels (the k^3 children and a
#: bound on the ring, ``supersample_for``) pass this: the file takes ~73 bytes a voxel (16 float
#: grids), so ~150 MB here (the ring: 8 % of the children on the sample tree at k = 3, 60 % on
#: the bush, 3.6x for isolated voxels). At k = 1 (bakes of more than 2^18 voxels) nothing is
#: lowered further: the file is the bake's voxels and their ring.
MAX_RECONSTRUCTED_VOXELS = 1 << 21
#: Version of the reconstruction policy, stored in the derived file's parameters: a file of
#: another version (or none) is derived again.
RECONSTRUCTION_VERSION = 1
#: The metadata key holding {"version", "supersample", "dilation"}.
RECONSTRUCTION_KEY = "cycles_reconstruction"


def path_for(prefix) -> str:
    """``PREFIX.directional.vdb`` of the bake ``prefix``."""
    return os.fspath(prefix) + DIRECTIONAL_SUFFIX + store.VDB_EXT


def prefix_of(vdb_path) -> str | None:
    """The bake prefix whose ``.vdb`` is ``vdb_path`` (None if it does not end in .vdb)."""
    p = os.fspath(vdb_path)
    return p[: -len(store.VDB_EXT)] if p.endswith(store.VDB_EXT) else None


def has_grids(path, names=sggx.VOLUME_GRIDS) -> bool:
    """Whether the VDB ``path`` carries every grid of ``names``: by default all the Directional
    material reads (core.sggx.VOLUME_GRIDS: the SGGX matrix and the side colour);
    ``sggx.GRIDS`` is enough for it to render (one colour per voxel)."""
    return set(names) <= set(vdb.read_vdb_metadata(path)["grids"])


def is_current(prefix) -> bool:
    """Whether ``PREFIX.directional.vdb`` exists, belongs to the pair (same pair id as the
    sidecar), carries every grid of ``core.sggx.VOLUME_GRIDS`` and was reconstructed by this
    version's policy (``RECONSTRUCTION_VERSION``)."""
    target = path_for(prefix)
    if not os.path.isfile(target):
        return False
    try:
        header, _ = sidecar.read_declared(store.paths(prefix)[1])
        meta = vdb.read_vdb_metadata(target)
    except FormatError:  # a corrupt derived file is made again; a corrupt sidecar fails in ensure
        return False
    rec = meta["metadata"].get(RECONSTRUCTION_KEY) if isinstance(meta["metadata"], dict) else None
    return (meta["pair_id"] == header.get("pair_id") and set(sggx.VOLUME_GRIDS) <= set(meta["grids"])
            and isinstance(rec, dict) and rec.get("version") == RECONSTRUCTION_VERSION)


def ensure(prefix) -> str:
    """The path of a VDB with the directional grids for the bake ``prefix``: ``PREFIX.vdb``
    if it carries them all (or the SGGX ones and no ``.a3t`` is beside it to derive the rest
    from), else ``PREFIX.directional.vdb``, derived from the pair now unless it is current. InputError / FormatError naming the problem otherwise."""
    prefix = os.fspath(prefix)
    vdb_path, a3t_path = store.paths(prefix)
    if os.path.isfile(vdb_path) and has_grids(vdb_path):
        return vdb_path
    if not os.path.isfile(a3t_path):
        if os.path.isfile(vdb_path) and has_grids(vdb_path, sggx.GRIDS):
            return vdb_path  # an older bake without its sidecar: one colour per voxel
        raise InputError(f"{vdb_path} lacks the directional grids and {a3t_path}, which they are "
                         f"derived from, is missing: bake again, or use the Isotropic material")
    if is_current(prefix):
        return path_for(prefix)
    _check_target(prefix)  # before the load and the fit, not at the final rename
    return write(prefix, store.load(prefix))


def _check_target(prefix) -> None:
    files.check_target(path_for(prefix), "Directional Volume file")


def write(prefix, texture, pair_id: str | None = None) -> str:
    """Write ``PREFIX.directional.vdb`` for ``texture`` (the base grids and the directional
    ones) atomically; ``pair_id``: the pair's (default: read from ``PREFIX.a3t``)."""
    _check_target(prefix)
    target = path_for(prefix)
    if pair_id is None:
        pair_id = sidecar.read_declared(store.paths(prefix)[1])[0]["pair_id"]
    k = supersample_of(texture.grid, texture.voxels)
    grid, voxels, density, color, index, extra = reconstruct(
        texture.grid, texture.voxels, texture.isotropic_density(), texture.mean_color(),
        sggx.volume_grids(texture), k)
    vdb.write_vdb(target, grid, voxels, density=density, color=color, index=index,
                  metadata={"kind": str(texture.kind), "params": dict(texture.params),
                            RECONSTRUCTION_KEY: {"version": RECONSTRUCTION_VERSION,
                                                 "supersample": k, "dilation": 1}},
                  pair_id=pair_id, extra=extra)
    return target


def supersample_for(n_voxels: int, dims=None, exposed=(0, 0, 0)) -> int:
    """The supersampling of a derived file of ``n_voxels`` voxels: ``SUPERSAMPLE``, lowered
    while the file's voxels pass ``MAX_RECONSTRUCTED_VOXELS`` -- the k^3 n children plus at
    most F k^2 + E k + C ring voxels, ``exposed`` = (F, E, C) the pairs (voxel, empty face /
    edge / corner neighbour; :func:`_exposed`) -- or (given the bake's ``dims``) while the
    padded fine grid, k dims + 2, passes ``core.grid.MAX_VOXELS`` (a sparse bake of a large
    grid: Grid refuses the fine grid otherwise)."""
    k = max(int(SUPERSAMPLE), 1)
    faces, edges, corners = (int(e) for e in exposed)

    def too_big(k):
        if k ** 3 * int(n_voxels) + faces * k * k + edges * k + corners > MAX_RECONSTRUCTED_VOXELS:
            return True
        return dims is not None and float(np.prod([int(d) * k + 2.0 for d in dims])) > MAX_VOXELS

    while k > 1 and too_big(k):
        k -= 1
    return k


def supersample_of(grid: Grid, voxels) -> int:
    """:func:`supersample_for` the bake's ``grid`` and active ``voxels`` (the ring bound is
    counted only when k = 2 could pass the children's test)."""
    n = len(voxels)
    if SUPERSAMPLE < 2 or 8 * n > MAX_RECONSTRUCTED_VOXELS:
        return supersample_for(n, grid.dims)
    return supersample_for(n, grid.dims, _exposed(grid, voxels))


def _exposed(grid: Grid, voxels) -> tuple:
    """(F, E, C): the pairs (active voxel, empty face / edge / corner neighbour), cells
    outside the grid counted empty. A fine ring voxel lies in an empty cell beside an active
    one, within its k^2 face layer, k edge line or corner voxel: so F k^2 + E k + C bounds
    the ring."""
    pad = Grid(grid.origin, grid.h, tuple(int(d) + 2 for d in grid.dims))
    lin = np.sort(pad.ravel(grid.unravel(np.asarray(voxels, dtype=np.int64)) + 1))
    ijk = pad.unravel(lin)
    out = [0, 0, 0]
    for d in _NEIGHBOURS:
        out[int(np.abs(d).sum()) - 1] += int((~_member(pad.ravel(ijk + d), lin)).sum())
    return tuple(out)


#: The 26 neighbours of a voxel (trilinear lookups pick among a cell's eight corners).
_NEIGHBOURS = np.array([(i, j, l) for i in (-1, 0, 1) for j in (-1, 0, 1) for l in (-1, 0, 1)
                        if (i, j, l) != (0, 0, 0)], dtype=np.int64)


def reconstruct(grid: Grid, voxels, density, color, extra: dict, k: int):
    """What the derived file holds for Cycles' lookups (module docstring): each voxel as k^3
    voxels of edge h / k (density / k, the SGGX entries / k^2, colours and side terms as they
    are), then one ring of voxels around them (in a grid padded by one voxel) with density
    and S zero, colour and side terms the density-weighted mean of their occupied neighbours'
    (the plain mean where those are all empty). Returns (grid, voxels, density, color, index,
    extra) for ``core.vdb.write_vdb``; index: each new voxel's source record."""
    k = int(k)
    voxels = np.asarray(voxels, dtype=np.int64)
    density = np.asarray(density, dtype=np.float64).reshape(-1)
    color = np.asarray(color, dtype=np.float64).reshape(-1, 3)
    s_names = [n for n in sggx.GRIDS if n in extra]
    c_names = [n for n in extra if n not in s_names]  # colour-like: side terms, anything else
    fine = Grid(tuple(np.asarray(grid.origin, dtype=np.float64) - grid.h / k),
                grid.h / k, tuple(int(d) * k + 2 for d in grid.dims))
    # supersample: voxel v -> its k^3 children, in the padded fine grid
    sub = np.stack(np.meshgrid(*(np.arange(k),) * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    ijk = (grid.unravel(voxels).astype(np.int64) * k + 1)[:, None, :] + sub[None, :, :]
    lin = fine.ravel(ijk.reshape(-1, 3))
    src = np.repeat(np.arange(len(voxels)), len(sub))
    order = np.argsort(lin, kind="stable")
    lin, src = lin[order], src[order]
    # the ring: empty voxels with an occupied neighbour (all inside the padded grid)
    fijk = fine.unravel(lin).astype(np.int64)
    ring = []
    for d in _NEIGHBOURS:  # 26 passes, each over the children (a (V k^3, 26) array is too big)
        nb = fine.ravel(fijk + d)
        ring.append(nb[~_member(nb, lin)])
    ring = np.unique(np.concatenate(ring))
    rijk = fine.unravel(ring).astype(np.int64)
    n = len(ring)
    cols = [color[:, c] for c in range(3)] + [np.asarray(extra[name], dtype=np.float64).reshape(-1)
                                                 for name in c_names]
    wsum, wcount = np.zeros(n), np.zeros(n)
    acc_w, acc_n = np.zeros((n, len(cols))), np.zeros((n, len(cols)))
    best_w, best_src = np.full(n, -1.0), np.zeros(n, dtype=np.int64)
    for d in _NEIGHBOURS:  # 26 passes over the ring
        nb = fine.ravel(rijk + d)
        pos = np.minimum(np.searchsorted(lin, nb), max(len(lin) - 1, 0))
        hit = _member(nb, lin)
        r, s = np.nonzero(hit)[0], src[pos[hit]]
        w = density[s]
        wsum += np.bincount(r, w, minlength=n)
        wcount += np.bincount(r, minlength=n)
        for j, c in enumerate(cols):
            acc_w[:, j] += np.bincount(r, c[s] * w, minlength=n)
            acc_n[:, j] += np.bincount(r, c[s], minlength=n)
        better = w > best_w[r]  # r is unique within one pass
        best_w[r[better]], best_src[r[better]] = w[better], s[better]
    ring_vals = np.where((wsum > 0)[:, None], acc_w / np.maximum(wsum, 1e-300)[:, None],
                         acc_n / np.maximum(wcount, 1.0)[:, None])
    all_lin = np.concatenate([lin, ring])
    order = np.argsort(all_lin, kind="stable")

    def merged(inside, outside):
        return np.concatenate([inside, outside])[order]

    out_density = merged(density[src] / k, np.zeros(len(ring)))
    out_color = merged(color[src], ring_vals[:, :3])
    out_index = merged(src, best_src).astype(np.int32)
    out_extra = {}
    for n in extra:
        a = np.asarray(extra[n], dtype=np.float64).reshape(-1)
        if n in s_names:
            out_extra[n] = merged(a[src] / k ** 2, np.zeros(len(ring))).astype(np.float32)
        else:
            j = 3 + c_names.index(n)
            out_extra[n] = merged(a[src], ring_vals[:, j]).astype(np.float32)
    return (fine, all_lin[order], out_density.astype(np.float32), out_color.astype(np.float32),
            out_index, out_extra)


def _member(a, sorted_b):
    """Whether each of ``a`` is in the sorted array ``sorted_b``."""
    if len(sorted_b) == 0:
        return np.zeros(len(a), dtype=bool)
    pos = np.minimum(np.searchsorted(sorted_b, a), len(sorted_b) - 1)
    return sorted_b[pos] == a
