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
"""
from __future__ import annotations

import os

from . import files, sggx, sidecar, store, vdb
from .errors import FormatError, InputError

DIRECTIONAL_SUFFIX = store.DIRECTIONAL_SUFFIX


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
    sidecar) and carries every grid of ``core.sggx.VOLUME_GRIDS``."""
    target = path_for(prefix)
    if not os.path.isfile(target):
        return False
    try:
        header, _ = sidecar.read_declared(store.paths(prefix)[1])
        meta = vdb.read_vdb_metadata(target)
    except FormatError:  # a corrupt derived file is made again; a corrupt sidecar fails in ensure
        return False
    return meta["pair_id"] == header.get("pair_id") and set(sggx.VOLUME_GRIDS) <= set(meta["grids"])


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
    vdb.write_vdb(target, texture.grid, texture.voxels, density=texture.isotropic_density(),
                  color=texture.mean_color(), metadata={"kind": str(texture.kind),
                                                        "params": dict(texture.params)},
                  pair_id=pair_id, extra=sggx.volume_grids(texture))
    return target
