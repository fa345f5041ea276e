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
    c[20] = -1.0         # negative values round-trip too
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


def test_slabbed_read_matches(tmp_path, monkeypatch):
    g, vox, d, c = _sample(3, 500)
    V.write_vdb(tmp_path / "a.vdb", g, vox, density=d, color=c, metadata={}, pair_id="p")
    monkeypatch.setattr(V, "SLAB_VOXELS", 50)  # the reader copies dense slabs of this size
    r = V.read_vdb(tmp_path / "a.vdb")
    assert np.array_equal(r["voxels"], vox) and np.array_equal(r["density"], d)
    assert np.array_equal(r["color"], c)


def test_sphere_shell_round_trip(tmp_path):
    # a sphere shell: leaves of every fill, black colours and zero densities (equal to the
    # backgrounds) staying active
    g = Grid((0.0, 0.0, 0.0), 0.1, (30, 31, 29))
    ijk = np.argwhere(np.ones(g.dims, bool))
    r = np.linalg.norm(ijk - (np.asarray(g.dims) - 1) / 2, axis=1)
    vox = g.ravel(ijk[(r > 9) & (r < 11)])
    rng = np.random.default_rng(4)
    d = rng.random(len(vox)).astype(np.float32)
    c = rng.random((len(vox), 3)).astype(np.float32)
    d[::7], c[::5] = 0.0, 0.0
    V.write_vdb(tmp_path / "s.vdb", g, vox, density=d, color=c, metadata={}, pair_id="p")
    back = V.read_vdb(tmp_path / "s.vdb")
    assert np.array_equal(back["voxels"], vox) and np.array_equal(back["index"], np.arange(len(vox)))
    assert np.array_equal(back["density"], d) and np.array_equal(back["color"], c)


def _tree_case():
    """Voxels over several 16^3 and 32^3 nodes (x past 4096: two root children), partial
    leaves, a full leaf of one value (OpenVDB keeps it as an active tile) and a full leaf of
    varying values; sorted by (x, y, z)."""
    rng = np.random.default_rng(7)
    pts = [rng.integers(0, 200, size=(300, 3)), rng.integers(4090, 4300, size=(200, 3)) * [1, 0, 0]
           + rng.integers(0, 40, size=(200, 3)) * [0, 1, 1]]
    full = np.argwhere(np.ones((8, 8, 8), bool))
    pts += [full + [16, 24, 8], full + [40, 0, 64]]
    ijk = np.unique(np.concatenate(pts), axis=0)  # (lexicographic: sorted by x, y, z)
    values = rng.random((len(ijk), 3)).astype(np.float32)
    in_tile = np.all((ijk >= [16, 24, 8]) & (ijk < [24, 32, 16]), axis=1)
    values[::9] = 0.0  # background-valued active voxels
    values[in_tile] = [0.25, 0.5, 0.75]
    return ijk, values


def test_writer_builds_the_tree_openvdb_builds(tmp_path):
    # the same grids built by the openvdb module voxel by voxel (pruned as copyFromArray
    # prunes: constant full leaves become tiles) and written by it: the files read back to
    # the same trees, values, statistics and metadata
    from core import vdb_file

    vdb = V._vdb()
    ijk, values = _tree_case()
    xform = vdb.createLinearTransform([[0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 0.5, 0], [1, 2, 3, 1]])
    cases = [("f", "float", vdb.FloatGrid, values[:, 0], 0.0, "fog volume"),
             ("v", "vec3s", vdb.Vec3SGrid, values, (0.0, 0.0, 0.0), None),
             ("i", "int32", vdb.Int32Grid, (values[:, 1] * 1000).astype(np.int32), -1, None)]
    meta = {"aniso3dtex_k": "x", "aniso3dtex_n": 5, "aniso3dtex_h": 0.25}
    refs = []
    for name, _, cls, vals, bg, klass in cases:
        g = cls(bg)
        g.name = name
        acc = g.getAccessor()
        for c, v in zip(ijk.tolist(), vals.tolist()):
            acc.setValueOn(tuple(c), tuple(v) if isinstance(v, list) else v)
        g.prune((0.0, 0.0, 0.0) if isinstance(bg, tuple) else bg * 0)  # tolerance 0
        g.transform = xform
        if klass:
            g.gridClass = vdb.GridClass.FOG_VOLUME
        for k, v in meta.items():
            g[k] = v
        refs.append(g)
    vdb.write(str(tmp_path / "ref.vdb"), refs, {"aniso3dtex_f": "y"})
    with open(tmp_path / "ours.vdb", "wb") as f:
        vdb_file.write(f, vdb_file.layout(ijk), [(n, t, v, bg, meta, k) for n, t, _, v, bg, k in cases],
                       {"aniso3dtex_f": "y"}, vdb_file.transform_bytes(vdb, xform, str(tmp_path / "t.vdb")))
    ref, ref_meta = vdb.readAll(str(tmp_path / "ref.vdb"))
    ours, our_meta = vdb.readAll(str(tmp_path / "ours.vdb"))
    assert dict(our_meta) == dict(ref_meta)
    probe = np.concatenate([ijk, ijk + [0, 0, 1], [[5000, 5000, 5000], [-3, 0, 0]]])
    for a, b in zip(ref, ours):
        assert (a.name, type(a), a.background) == (b.name, type(b), b.background)
        assert (a.activeVoxelCount(), a.leafCount(), a.nonLeafCount()) == \
               (b.activeVoxelCount(), b.leafCount(), b.nonLeafCount())
        assert a.leafCount() < len(np.unique(ijk >> 3, axis=0))  # the constant leaf is a tile
        skip = ("file_compression", "file_delayed_load")
        assert {k: v for k, v in a.metadata.items() if k not in skip} == \
               {k: v for k, v in b.metadata.items() if k not in skip}
        assert b.transform.indexToWorld((1.0, 2.0, 3.0)) == a.transform.indexToWorld((1.0, 2.0, 3.0))
        ra, rb = a.getConstAccessor(), b.getConstAccessor()
        for c in probe.tolist():
            assert ra.probeValue(tuple(c)) == rb.probeValue(tuple(c))


@pytest.mark.parametrize("big", [4096, 2**24, 2**30, 2**31 - 1])
def test_writer_far_coordinates(tmp_path, big):
    # voxels at 0 and far out on every axis (several 32^3 nodes under the root, the farthest
    # at the coordinate limit): each reads back active with its own value, none merged
    from core import vdb_file

    vdb = V._vdb()
    ijk = np.array([[0, 0, 0], [0, 0, big], [0, big, 0], [big, 0, 0], [big, big - 1, big],
                    [big, big, big]])
    values = np.arange(1, len(ijk) + 1, dtype=np.float32)
    with open(tmp_path / "far.vdb", "wb") as f:
        vdb_file.write(f, vdb_file.layout(ijk), [("f", "float", values, 0.0, {}, None)], {},
                       vdb_file.transform_bytes(vdb, vdb.createLinearTransform(1.0), str(tmp_path / "t.vdb")))
    (g,), _ = vdb.readAll(str(tmp_path / "far.vdb"))
    acc = g.getConstAccessor()
    assert g.activeVoxelCount() == len(ijk)
    assert [acc.probeValue(tuple(c)) for c in ijk.tolist()] == [(float(v), True) for v in values]


def test_writer_refuses_unsorted_voxels():
    from core import vdb_file

    with pytest.raises(ValueError, match="sorted"):
        vdb_file.layout(np.array([[0, 0, 1], [0, 0, 0]]))
    for bad in ([[-1, 0, 0]], [[0, 0, 2**31]]):  # the keys' bit fields would be wrong
        with pytest.raises(ValueError, match=r"\[0, 2\^31\)"):
            vdb_file.layout(np.array(bad))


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


def test_linear_transform_bytes_cached_per_matrix(tmp_path):
    """The cached transform bytes are OpenVDB's own for that matrix, the same on a second
    call (no scratch file written then), and differ for another matrix."""
    from core import vdb_file

    vdb = V._vdb()
    a = [[0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 0.5, 0], [1, 2, 3.25, 1]]
    b = [[0.25, 0, 0, 0], [0, 0.25, 0, 0], [0, 0, 0.25, 0], [1, 2, 3.25, 1]]
    direct = vdb_file.transform_bytes(vdb, vdb.createLinearTransform(a), str(tmp_path / "d.vdb"))
    assert vdb_file.linear_transform_bytes(vdb, a, str(tmp_path / "s1.vdb")) == direct
    assert vdb_file.linear_transform_bytes(vdb, a, str(tmp_path / "s2.vdb")) == direct
    assert not (tmp_path / "s2.vdb").exists()  # the second came from the cache
    assert vdb_file.linear_transform_bytes(vdb, b, str(tmp_path / "s3.vdb")) != direct
