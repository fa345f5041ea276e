"""The .vdb render proxy: exact sparse round trip, world placement, corruption caught."""
import os

import numpy as np
import pytest

from core import vdb as V
from core.errors import FormatError, InputError
from core.grid import Grid


def _sample(seed=0, n=300):
    g = Grid((0.1, -2.0, 3.0), 0.25, (12, 10, 9))
    rng = np.random.default_rng(seed)
    vox = np.sort(rng.choice(g.size, n, replace=False))
    d = rng.random(n).astype(np.float32)
    c = rng.random((n, 3)).astype(np.float32)
    d[:7] = 0.0          # equal to the density background: must stay active
    c[3:11] = 0.0        # equal to the colour background: must stay active
    c[20] = -1.0         # equal to the first sentinel candidate
    d[21] = -1.0
    return g, vox, d, c


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    p = tmp_path_factory.mktemp("vdb") / "s.vdb"
    g, vox, d, c = _sample()
    size = V.write_vdb(p, g, vox, density=d, color=c, metadata={"resolution": 32, "kind": "basic"},
                       pair_id="pair-1")
    assert size == os.path.getsize(p)
    return p, g, vox, d, c


def test_round_trip_exact(written):
    p, g, vox, d, c = written
    r = V.read_vdb(p)
    assert np.array_equal(r["voxels"], vox)
    assert np.array_equal(r["density"], d) and r["density"].dtype == np.float32
    assert np.array_equal(r["color"], c)
    assert np.array_equal(r["index"], np.arange(len(vox)))
    assert r["grid"] == g and r["h"] == g.h and r["pair_id"] == "pair-1"
    assert r["metadata"] == {"resolution": 32, "kind": "basic"}
    assert r["active_voxels"] == len(vox)


def test_active_sets_equal_in_every_grid(written):
    p, g, vox, d, c = written
    vdb = V._vdb()
    data = open(p, "rb").read()
    grids, _ = vdb.readAll(str(p))
    for grid in grids:
        assert grid.activeVoxelCount() == len(vox), grid.name
        assert grid.name in V.GRID_TYPES
        assert grid["aniso3dtex_pair_id"] == "pair-1"


def test_transform_puts_voxel_centres_at_grid_centres(written):
    p, g, vox, d, c = written
    vdb = V._vdb()
    ijk = g.unravel(vox)
    for grid in vdb.readAll(str(p))[0]:
        world = np.array([grid.transform.indexToWorld(tuple(float(x) for x in v)) for v in ijk[:50]])
        assert np.allclose(world, g.centers(vox[:50]), rtol=0, atol=1e-12)
        assert np.allclose(grid.transform.voxelSize(), g.h)


def test_metadata_only_read(written):
    p, g, *_ = written
    m = V.read_vdb_metadata(p)
    assert m["grid"] == g and m["pair_id"] == "pair-1" and m["metadata"]["resolution"] == 32


def test_slabbed_copy_matches(tmp_path, monkeypatch):
    g, vox, d, c = _sample(3, 500)
    monkeypatch.setattr(V, "SLAB_VOXELS", 50)
    V.write_vdb(tmp_path / "a.vdb", g, vox, density=d, color=c, metadata={}, pair_id="p")
    r = V.read_vdb(tmp_path / "a.vdb")
    assert np.array_equal(r["voxels"], vox) and np.array_equal(r["density"], d)
    assert np.array_equal(r["color"], c)


@pytest.mark.parametrize("slab", [60, 700, 2**20])
def test_slabs_fitted_to_their_voxels_round_trip(tmp_path, monkeypatch, slab):
    # a sphere shell: each slab along i covers a different j, k range (tight boxes); black
    # colours and zero densities exercise the sentinel fill; thin and single slabs alike
    g = Grid((0.0, 0.0, 0.0), 0.1, (30, 31, 29))
    ijk = np.argwhere(np.ones(g.dims, bool))
    r = np.linalg.norm(ijk - (np.asarray(g.dims) - 1) / 2, axis=1)
    vox = g.ravel(ijk[(r > 9) & (r < 11)])
    rng = np.random.default_rng(4)
    d = rng.random(len(vox)).astype(np.float32)
    c = rng.random((len(vox), 3)).astype(np.float32)
    d[::7], c[::5] = 0.0, 0.0
    monkeypatch.setattr(V, "WRITE_SLAB_VOXELS", slab)
    slabs = V._slabs(g, vox)
    assert all(int(np.prod(shape)) * 3 <= max(slab, 3 * shape[1] * shape[2]) for _, _, shape, _ in slabs)
    assert (len(slabs) > 3) == (slab < 2**20)
    V.write_vdb(tmp_path / "s.vdb", g, vox, density=d, color=c, metadata={}, pair_id="p")
    back = V.read_vdb(tmp_path / "s.vdb")
    assert np.array_equal(back["voxels"], vox) and np.array_equal(back["index"], np.arange(len(vox)))
    assert np.array_equal(back["density"], d) and np.array_equal(back["color"], c)


def test_empty_texture(tmp_path):
    g = Grid((0, 0, 0), 1.0, (2, 2, 2))
    V.write_vdb(tmp_path / "e.vdb", g, np.zeros(0, np.int64), density=np.zeros(0),
                color=np.zeros((0, 3)), metadata={}, pair_id="p")
    r = V.read_vdb(tmp_path / "e.vdb")
    assert len(r["voxels"]) == 0 and r["bbox"] is None


def test_bad_inputs(tmp_path):
    g, vox, d, c = _sample()
    with pytest.raises(InputError):
        V.write_vdb(tmp_path / "x.vdb", g, vox[::-1], density=d, color=c, metadata={}, pair_id="p")
    with pytest.raises(InputError):
        V.write_vdb(tmp_path / "x.vdb", g, vox, density=d[:-1], color=c, metadata={}, pair_id="p")
    bad = d.copy()
    bad[0] = np.nan
    with pytest.raises(InputError):
        V.write_vdb(tmp_path / "x.vdb", g, vox, density=bad, color=c, metadata={}, pair_id="p")
    assert not os.listdir(tmp_path)


def _expect_format_error(path):
    with pytest.raises(FormatError) as ei:
        V.read_vdb(path)
    assert str(path) in str(ei.value)
    return str(ei.value)


def test_flipped_and_truncated(written, tmp_path):
    # OpenVDB itself aborts the process on some corrupt files: the trailer must catch all.
    p = written[0]
    data = p.read_bytes()
    rng = np.random.default_rng(5)
    bad = tmp_path / "bad.vdb"
    for _ in range(100):
        b = bytearray(data)
        b[int(rng.integers(0, len(b)))] ^= int(rng.integers(1, 256))
        bad.write_bytes(bytes(b))
        _expect_format_error(bad)
    for _ in range(100):
        bad.write_bytes(data[: int(rng.integers(0, len(data)))])
        _expect_format_error(bad)


def test_missing_and_foreign_files(tmp_path):
    assert "not found" in _expect_format_error(tmp_path / "none.vdb")
    vdb = V._vdb()
    foreign = tmp_path / "foreign.vdb"
    vdb.write(str(foreign), [vdb.FloatGrid()])
    assert "trailer" in _expect_format_error(foreign)


def test_atomic_failure_keeps_old(written, tmp_path, monkeypatch):
    p = tmp_path / "s.vdb"
    g, vox, d, c = _sample()
    V.write_vdb(p, g, vox, density=d, color=c, metadata={}, pair_id="old")
    before = p.read_bytes()
    monkeypatch.setattr(os, "replace", lambda a, b: (_ for _ in ()).throw(OSError("nope")))
    with pytest.raises(OSError):
        V.write_vdb(p, g, vox, density=d, color=c, metadata={}, pair_id="new")
    monkeypatch.undo()
    assert p.read_bytes() == before and os.listdir(tmp_path) == ["s.vdb"]
