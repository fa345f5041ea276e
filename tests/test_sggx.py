"""core.sggx: the SGGX fit of a texture's projected-area density, and core.vdb's extra grids
that carry it."""
import numpy as np
import pytest

from core import sggx, vdb as V
from core.bake import bake
from core.directions import direction_set
from core.errors import InputError
from core.grid import Grid
from core.samples import make_flakes, make_tree


def _rho_one_orientation(n, area, dirs):
    return area * np.abs(dirs @ n)


def test_one_orientation_is_exact():
    dirs = direction_set(sggx.FIT_DIRECTIONS)
    n = np.array([0.3, -0.5, 0.81])
    n /= np.linalg.norm(n)
    rho = _rho_one_orientation(n, 0.7, dirs)[None, :]
    s = sggx.fit(rho, dirs)
    test = direction_set(300)
    assert np.allclose(sggx.sigma(s, test)[0], _rho_one_orientation(n, 0.7, test), atol=1e-9)
    assert sggx.sigma_max(s)[0] == pytest.approx(0.7)


def test_isotropic_is_exact_and_fit_is_psd():
    dirs = direction_set(sggx.FIT_DIRECTIONS)
    rng = np.random.default_rng(0)
    rho = np.vstack([np.full(len(dirs), 0.25), rng.random((50, len(dirs)))])  # noisy: indefinite LS
    s = sggx.fit(rho, dirs)
    assert np.allclose(sggx.sigma(s[:1], direction_set(100)), 0.25)
    eig = np.linalg.eigvalsh(sggx.to_matrices(s))
    assert eig.min() >= -1e-12


def test_tree_fit_is_far_closer_than_the_isotropic_density():
    mesh = make_tree(seed=1, polygons=5000)
    lo, hi = mesh.bounds()
    tex = bake(mesh, Grid.from_bounds(lo, hi, 24), kind="improved", points=24).texture
    s = sggx.fit_texture(tex)
    iso = sggx.fit(np.repeat(tex.isotropic_density()[:, None], 8, axis=1), direction_set(8))
    err, err_iso = sggx.fit_error(tex, s), sggx.fit_error(tex, iso)
    assert err < 0.12 and err < 0.3 * err_iso, (err, err_iso)  # measured 0.100 vs 0.405
    # the blocked evaluation equals the texture's own
    d = direction_set(10)
    assert np.allclose(sggx.texture_density(tex, d), tex.density(d), rtol=1e-12, atol=1e-12)


def test_horizontal_flakes_fit_exactly():
    mesh = make_flakes(2000, "horizontal", seed=2)
    lo, hi = mesh.bounds()
    tex = bake(mesh, Grid.from_bounds(lo, hi, 8), kind="improved", points=24).texture
    s = sggx.fit_texture(tex)
    assert sggx.fit_error(tex, s) < 1e-9
    assert np.allclose(s[:, [0, 1, 3, 4, 5]], 0.0, atol=1e-9)  # only Szz


@pytest.mark.parametrize("kind", ["isotropic", "basic"])
def test_other_kinds_fit(kind):
    mesh = make_flakes(3000, "random", seed=3)
    lo, hi = mesh.bounds()
    tex = bake(mesh, Grid.from_bounds(lo, hi, 6), kind=kind, points=24).texture
    grids = sggx.volume_grids(tex)
    assert set(grids) == set(sggx.VOLUME_GRIDS)
    assert all(g.shape == (tex.n_voxels,) and g.dtype == np.float32 for g in grids.values())


def test_vdb_extra_grids_round_trip(tmp_path):
    ov = pytest.importorskip("core.bundled").openvdb()
    g = Grid((0, 0, 0), 0.5, (4, 4, 4))
    vox = np.array([0, 5, 17, 63])
    extra = {"a": np.array([0.0, 1.0, 2.0, 3.0]), "b": np.arange(12.0).reshape(4, 3)}
    path = str(tmp_path / "x.vdb")
    V.write_vdb(path, g, vox, density=np.ones(4), color=np.zeros((4, 3)), metadata={},
                pair_id="p", extra=extra)
    info = V.read_vdb(path)  # the reader ignores the extra grids, the base ones are intact
    assert np.array_equal(info["voxels"], vox)
    grids, _ = ov.readAll(path)
    by = {gr.name: gr for gr in grids}
    assert by["a"].activeVoxelCount() == 4 and by["b"].activeVoxelCount() == 4  # 0.0 stays active
    ijk = g.unravel(vox)
    acc = by["a"].getConstAccessor()
    assert [acc.getValue(tuple(int(c) for c in p)) for p in ijk] == [0.0, 1.0, 2.0, 3.0]
    accb = by["b"].getConstAccessor()
    assert tuple(accb.getValue(tuple(int(c) for c in ijk[3]))) == (9.0, 10.0, 11.0)


@pytest.mark.parametrize("extra, msg", [({"density": np.ones(2)}, "taken"),
                                        ({"a": np.ones(3)}, "must be"),
                                        ({"a": np.array([1.0, np.nan])}, "finite")])
def test_vdb_extra_grids_bad_input(tmp_path, extra, msg):
    g = Grid((0, 0, 0), 1.0, (2, 1, 1))
    with pytest.raises(InputError, match=msg):
        V.write_vdb(str(tmp_path / "x.vdb"), g, np.array([0, 1]), density=np.ones(2),
                    color=np.zeros((2, 3)), metadata={}, pair_id="p", extra=extra)
    assert not list(tmp_path.iterdir())


def test_textures_without_directional_density_get_their_isotropic_density():
    class Plain:
        def isotropic_density(self):
            return np.array([0.5, 2.0])

    grids = sggx.volume_grids(Plain())
    s = np.stack([grids[n] for n in sggx.GRIDS], axis=1)
    assert np.allclose(sggx.sigma(s, direction_set(20)), [[0.5], [2.0]])


def test_closed_form_projection_matches_eigh():
    rng = np.random.default_rng(5)
    s = rng.normal(size=(3000, 6))  # mostly indefinite, some with 2 or 3 negative eigenvalues
    v = rng.normal(size=(500, 3))
    v /= np.linalg.norm(v, axis=1)[:, None]
    # near-repeated eigenvalues (ill-conditioned eigenvectors), rank one, zero, already PSD
    near = np.tile([1.0, 1.0, 1.0, 0, 0, 0], (500, 1)) - sggx._outer(v, np.full(500, 1.0 + 1e-9))
    rank_one = sggx._outer(v, rng.random(500))
    s = np.vstack([s, near, rank_one, -rank_one, np.zeros((5, 6)), sggx.project_psd(s[:100])])
    lam, vec = np.linalg.eigh(sggx.to_matrices(s))
    m = np.einsum("vij,vj,vkj->vik", vec, np.maximum(lam, 0.0), vec)
    want = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], m[:, 0, 1], m[:, 0, 2], m[:, 1, 2]], axis=1)
    scale = np.abs(s).max(axis=1, keepdims=True)
    assert np.all(np.abs(sggx.project_psd(s) - want) <= 1e-9 * scale + 1e-15)


def test_closed_form_and_float32_fit_equal_the_symmetric_least_squares():
    """fit_texture (one-axis voxels in closed form, the rest in float32, the one-sided linear
    term as m m^T) equals the float64 least-squares fit of the mean square of rho(d) and
    rho(-d), the symmetric sigma's best fit, on a tree with one-sided bark."""
    mesh = make_tree(seed=3, polygons=4000)
    lo, hi = mesh.bounds()
    tex = bake(mesh, Grid.from_bounds(lo, hi, 20), kind="improved", points=24).texture
    assert not tex.two_sided.all() and tex.two_sided.any()
    one, _ = sggx._rank_one(tex, sggx._improved_terms(tex))
    assert 0.05 < one.mean() < 0.95  # both paths are exercised
    dirs = direction_set(sggx.FIT_DIRECTIONS)
    sym = 0.5 * (sggx.texture_density(tex, dirs) ** 2 + sggx.texture_density(tex, -dirs) ** 2)
    want = sggx.project_psd(sym @ sggx._pinv(dirs).T)
    got = sggx.fit_texture(tex)
    scale = np.abs(want).max(axis=1)
    # measured 1.2e-5 (one-axis voxels: RANK_ONE_SLACK's band), 2.7e-6 (float32) of each
    # voxel's largest entry
    assert np.all(np.abs(got - want).max(axis=1) <= 1e-4 * scale + 1e-12)
