"""core.directional_vdb: a bake's .vdb holds the base grids only; the Directional Volume's
file is derived from the pair on demand, reused while it belongs to the pair, made again when
it does not, never half-written; an older .vdb with the grids is used as it is."""
import os

import numpy as np
import pytest

from core import directional_vdb as D, sggx, store, vdb as V
from core.bake import bake
from core.errors import InputError
from core.grid import Grid
from core.samples import make_flakes

def _openvdb():
    return pytest.importorskip("core.bundled").openvdb()


def _texture(seed=4, res=5):
    mesh = make_flakes(600, "horizontal", seed=seed)
    lo, hi = mesh.bounds()
    return bake(mesh, Grid.from_bounds(lo, hi, res), kind="improved", points=24).texture


def _grid_values(path, name, ijk):
    grids, _ = _openvdb().readAll(path)
    acc = {g.name: g for g in grids}[name].getConstAccessor()
    return np.array([acc.getValue(tuple(int(c) for c in p)) for p in ijk])


def test_save_writes_no_directional_grids_and_ensure_derives_them(tmp_path):
    tex = _texture()
    prefix = str(tmp_path / "f")
    store.save(prefix, tex)
    names = set(V.read_vdb_metadata(prefix + ".vdb")["grids"])
    assert names == {"density", "color", "index"}
    path = D.ensure(prefix)
    assert path == prefix + ".directional.vdb" and os.path.isfile(path)
    meta = V.read_vdb_metadata(path)
    assert set(sggx.VOLUME_GRIDS) <= set(meta["grids"])
    assert meta["pair_id"] == V.read_vdb_metadata(prefix + ".vdb")["pair_id"]
    # the grids are the fit of the texture the pair holds, on the same active voxels
    loaded = store.load(prefix)
    want = sggx.volume_grids(loaded)
    info = V.read_vdb(path)
    assert np.array_equal(info["voxels"], loaded.voxels)
    ijk = loaded.grid.unravel(loaded.voxels)
    for name in sggx.GRIDS:
        assert np.allclose(_grid_values(path, name, ijk), want[name], rtol=1e-6, atol=1e-9), name
    assert np.abs(want["sggx_zz"]).max() > 0  # horizontal flakes: S_zz carries the density
    assert not [p for p in os.listdir(tmp_path) if ".tmp" in p]


def test_a_current_file_is_reused_and_a_new_bake_makes_it_again(tmp_path):
    prefix = str(tmp_path / "f")
    store.save(prefix, _texture())
    path = D.ensure(prefix)
    st = os.stat(path)
    assert D.is_current(prefix)
    assert D.ensure(prefix) == path
    st2 = os.stat(path)
    assert (st2.st_ino, st2.st_mtime_ns) == (st.st_ino, st.st_mtime_ns)  # not rewritten
    store.save(prefix, _texture(seed=5))  # a new bake: a new pair id
    assert not D.is_current(prefix)
    D.ensure(prefix)
    assert D.is_current(prefix)
    assert V.read_vdb_metadata(path)["pair_id"] == V.read_vdb_metadata(prefix + ".vdb")["pair_id"]


def test_a_corrupt_derived_file_is_made_again(tmp_path):
    prefix = str(tmp_path / "f")
    store.save(prefix, _texture())
    path = D.ensure(prefix)
    data = bytearray(open(path, "rb").read())
    data[len(data) // 2] ^= 0xFF
    open(path, "wb").write(bytes(data))
    assert not D.is_current(prefix)
    assert D.ensure(prefix) == path
    V.read_vdb(path)  # intact again (trailer and digest checked)


def test_an_older_vdb_with_the_grids_is_used_as_it_is(tmp_path):
    tex = _texture()
    prefix = str(tmp_path / "old")
    store.save(prefix, tex)
    pair_id = V.read_vdb_metadata(prefix + ".vdb")["pair_id"]
    # what bakes before session 5 wrote: the directional grids in PREFIX.vdb itself
    V.write_vdb(prefix + ".vdb", tex.grid, tex.voxels, density=tex.isotropic_density(),
                color=tex.mean_color(), metadata={"kind": tex.kind, "params": tex.params},
                pair_id=pair_id, extra=sggx.volume_grids(tex))
    assert D.ensure(prefix) == prefix + ".vdb"
    assert not os.path.exists(D.path_for(prefix))
    store.load(prefix, verify_vdb=True)  # and the pair still loads


def test_files_missing_the_side_colour_are_made_again(tmp_path):
    """The Directional material reads the SGGX and the side-colour grids (VOLUME_GRIDS): a
    derived file or a session-4 PREFIX.vdb carrying the SGGX grids alone is not enough (the
    Volume would show one colour), so ensure derives a file with all of them."""
    tex = _texture()
    prefix = str(tmp_path / "f")
    store.save(prefix, tex)
    pair_id = V.read_vdb_metadata(prefix + ".vdb")["pair_id"]
    sggx_only = {k: v for k, v in sggx.volume_grids(tex).items() if k in sggx.GRIDS}
    for target in (D.path_for(prefix), prefix + ".vdb"):
        V.write_vdb(target, tex.grid, tex.voxels, density=tex.isotropic_density(),
                    color=tex.mean_color(), metadata={"kind": tex.kind, "params": tex.params},
                    pair_id=pair_id, extra=sggx_only)
    assert not D.is_current(prefix)
    path = D.ensure(prefix)
    assert path == D.path_for(prefix)
    assert set(sggx.VOLUME_GRIDS) <= set(V.read_vdb_metadata(path)["grids"])
    assert D.is_current(prefix)
    # without the sidecar to derive the rest from, the SGGX grids alone still render
    os.unlink(path)
    os.unlink(prefix + ".a3t")
    assert D.ensure(prefix) == prefix + ".vdb"


def test_a_failed_derivation_leaves_no_file(tmp_path, monkeypatch):
    prefix = str(tmp_path / "f")
    store.save(prefix, _texture())
    before = sorted(os.listdir(tmp_path))

    def boom(texture, *a, **k):
        raise MemoryError("fit")

    monkeypatch.setattr(sggx, "volume_grids", boom)
    with pytest.raises(MemoryError):
        D.ensure(prefix)
    assert sorted(os.listdir(tmp_path)) == before


def test_missing_sidecar_is_one_error(tmp_path):
    prefix = str(tmp_path / "f")
    store.save(prefix, _texture())
    os.unlink(prefix + ".a3t")
    with pytest.raises(InputError, match="a3t.*missing"):
        D.ensure(prefix)


def test_a_prefix_cannot_name_a_derived_file(tmp_path):
    with pytest.raises(InputError, match="directional"):
        store.save(str(tmp_path / "tree.directional"), _texture())
    assert not list(tmp_path.iterdir())


def test_a_folder_in_the_derived_files_place_is_refused_before_the_fit(tmp_path, monkeypatch):
    """A folder named PREFIX.directional.vdb: one InputError naming it, before the texture is
    loaded and fitted (not an OSError about a hidden temp file after all the work)."""
    prefix = str(tmp_path / "f")
    store.save(prefix, _texture())
    os.mkdir(D.path_for(prefix))
    fitted = []
    monkeypatch.setattr(sggx, "volume_grids", lambda *a, **k: fitted.append(1) or {})
    with pytest.raises(InputError, match=r"f\.directional\.vdb: .*existing folder"):
        D.ensure(prefix)
    assert not fitted
    assert sorted(os.listdir(tmp_path)) == ["f.a3t", "f.directional.vdb", "f.vdb"]
