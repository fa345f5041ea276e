"""core.directional_vdb: a bake's .vdb holds the base grids only; the Directional Volume's
file is derived from the pair on demand, reused while it belongs to the pair, made again when
it does not, never half-written; an older .vdb with the grids is used as it is."""
import os

import numpy as np
import pytest

from core import directional_vdb as D, sggx, side_color, store, vdb as V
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
    # the grids are the fit of the texture the pair holds, each voxel held as k^3 voxels of
    # edge h / k (S / k^2, density / k) and a ring of empty voxels around them
    loaded = store.load(prefix)
    want = sggx.volume_grids(loaded)
    k = D.supersample_for(len(loaded.voxels), loaded.grid.dims)
    assert k == D.SUPERSAMPLE > 1
    assert meta["metadata"][D.RECONSTRUCTION_KEY] == {"version": D.RECONSTRUCTION_VERSION,
                                                      "supersample": k, "dilation": 1}
    assert meta["h"] == pytest.approx(loaded.grid.h / k)
    assert np.allclose(meta["origin"], loaded.grid.lower - loaded.grid.h / k)
    fine = meta["grid"]
    corner = loaded.grid.unravel(loaded.voxels) * k + 1  # each voxel's first child
    for off in ((0, 0, 0), (k - 1, k - 1, k - 1), (0, k - 1, 0)):
        ijk = corner + np.array(off)
        for name in sggx.GRIDS:
            assert np.allclose(_grid_values(path, name, ijk), want[name] / k ** 2, rtol=1e-6,
                               atol=1e-9), name
        assert np.allclose(_grid_values(path, "density", ijk), loaded.isotropic_density() / k,
                           rtol=1e-6)
    info = V.read_vdb(path)
    children = len(loaded.voxels) * k ** 3
    assert len(info["voxels"]) > children  # the ring
    d = np.asarray(info["density"])
    assert (d > 0).sum() == (loaded.isotropic_density() > 0).sum() * k ** 3
    # the extinction is kept: sum of density x h^2 (a column's depth times its area)
    assert (d.astype(np.float64) * fine.h ** 2).sum() == pytest.approx(
        (loaded.isotropic_density() * loaded.grid.h ** 2).sum(), rel=1e-5)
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


def test_a_file_of_another_reconstruction_is_made_again(tmp_path):
    # a derived file written before the reconstruction (session 6: the bake's voxels as they
    # are) carries every grid and the pair id, and is derived again
    tex = _texture()
    prefix = str(tmp_path / "f")
    store.save(prefix, tex)
    pair_id = V.read_vdb_metadata(prefix + ".vdb")["pair_id"]
    V.write_vdb(D.path_for(prefix), tex.grid, tex.voxels, density=tex.isotropic_density(),
                color=tex.mean_color(), metadata={"kind": tex.kind, "params": tex.params},
                pair_id=pair_id, extra=sggx.volume_grids(tex))
    assert not D.is_current(prefix)
    D.ensure(prefix)
    assert D.is_current(prefix)
    assert V.read_vdb_metadata(D.path_for(prefix))["h"] < tex.grid.h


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


def _two_voxels():
    g = Grid((0.0, 0.0, 0.0), 0.1, (4, 4, 4))
    vox = np.sort(g.ravel(np.array([[1, 1, 1], [2, 1, 1]])))
    extra = {**{n: np.array([1.0, 4.0]) for n in sggx.GRIDS},
             **{n: np.array([0.5, -0.5]) for n in side_color.GRIDS}}
    return g, vox, np.array([1.0, 3.0]), np.array([[1.0, 0, 0], [0, 0, 1.0]]), extra


def test_reconstruct_supersamples_and_dilates_exactly():
    g, vox, dens, col, extra = _two_voxels()
    for k in (1, 2, 3):
        fine, fv, d, c, idx, ex = D.reconstruct(g, vox, dens, col, extra, k)
        assert fine.h == pytest.approx(g.h / k)
        assert np.allclose(fine.lower, g.lower - g.h / k)  # padded by one new voxel
        assert np.all(np.diff(fv) > 0)
        # the block of 2k x k x k children and its ring: (2k + 2) x (k + 2) x (k + 2)
        assert len(fv) == (2 * k + 2) * (k + 2) ** 2
        inside = d > 0
        assert inside.sum() == 2 * k ** 3
        assert (d * fine.h ** 2).sum() == pytest.approx((dens * g.h ** 2).sum())  # the depth kept
        src = idx[inside]
        assert np.allclose(d[inside], dens[src] / k)
        assert np.allclose(ex["sggx_xx"][inside], extra["sggx_xx"][src] / k ** 2)
        assert np.all(ex["sggx_zz"][~inside] == 0)  # S (extinction) is not dilated
        assert np.allclose(c[inside], col[src])
        # every ring voxel: the density-weighted mean colour and side term of the children
        # among its 26 neighbours (brute force over this small block)
        ijk = fine.unravel(fv)
        occupied = {tuple(p): n for n, p in enumerate(ijk) if inside[n]}
        mixed = 0
        for n in np.nonzero(~inside)[0]:
            nbs = [occupied[q] for q in (tuple(ijk[n] + o) for o in D._NEIGHBOURS) if q in occupied]
            assert nbs, "a ring voxel without an occupied neighbour"
            w = d[nbs] / d[nbs].sum()
            assert np.allclose(c[n], w @ c[nbs], atol=1e-6)
            assert np.allclose(ex["side_x"][n], w @ ex["side_x"][nbs], atol=1e-6)
            mixed += len(set(idx[nbs])) > 1
        assert mixed > 0  # some ring voxels border both


def test_the_supersampling_is_lowered_for_large_files(monkeypatch):
    monkeypatch.setattr(D, "SUPERSAMPLE", 3)
    monkeypatch.setattr(D, "MAX_RECONSTRUCTED_VOXELS", 1000)
    assert D.supersample_for(37) == 3  # 27 x 37 <= 1000
    assert D.supersample_for(38) == 2  # 27 x 38 > 1000 >= 8 x 38
    assert D.supersample_for(126) == 1


def test_the_supersampling_keeps_the_padded_grid_within_the_voxel_limit():
    # a sparse bake of a large grid: 600^3 voxels is a valid Grid, (3 x 600 + 2)^3 is not
    from core.grid import MAX_VOXELS

    g = Grid((0.0, 0.0, 0.0), 0.01, (600, 600, 600))
    vox = np.sort(g.ravel(np.array([[0, 0, 0], [599, 599, 599]])))
    extra = {n: np.array([1.0, 1.0]) for n in sggx.GRIDS}
    k = D.supersample_for(len(vox), g.dims)
    assert k == 2  # (2 x 600 + 2)^3 fits, (3 x 600 + 2)^3 does not
    fine = D.reconstruct(g, vox, np.ones(2), np.ones((2, 3)), extra, k)[0]
    assert int(np.prod(fine.dims)) <= MAX_VOXELS


def test_the_supersampling_bound_counts_the_ring(monkeypatch):
    # isolated voxels: each becomes k^3 children and a ring of (k + 2)^3 - k^3 (3.6x at k = 3),
    # so the cap on the file's voxels must count the ring as well as the children
    g = Grid((0.0, 0.0, 0.0), 0.1, (40, 40, 40))
    lat = np.stack(np.meshgrid(*(np.arange(1, 40, 3),) * 3, indexing="ij"), -1).reshape(-1, 3)[:100]
    vox = np.sort(g.ravel(lat))
    extra = {n: np.ones(len(vox)) for n in sggx.GRIDS}
    monkeypatch.setattr(D, "SUPERSAMPLE", 3)
    monkeypatch.setattr(D, "MAX_RECONSTRUCTED_VOXELS", 27 * len(vox) + 100)  # the children fit
    for cap in (27 * len(vox) + 100, 125 * len(vox), 64 * len(vox)):
        monkeypatch.setattr(D, "MAX_RECONSTRUCTED_VOXELS", cap)
        k = D.supersample_of(g, vox)
        out = D.reconstruct(g, vox, np.ones(len(vox)), np.ones((len(vox), 3)), extra, k)[1]
        assert k == 1 or len(out) <= cap, (cap, k, len(out))
        assert k == {27 * len(vox) + 100: 1, 125 * len(vox): 3, 64 * len(vox): 2}[cap]
