"""Baking: the three texture types against brute force over the clipped sub-polygons.

Every expected value here is computed independently of core.textures: from core.clip's
pieces (area, normal, voxel) and the mesh's materials, or written down by hand.
"""
from __future__ import annotations

import numpy as np
import pytest

from core.bake import BakeSettings, bake, estimate_memory
from core.clip import clip_mesh
from core.errors import InputError
from core.grid import Grid
from core.mesh import Material, Mesh
from core.samples import make_flakes, make_tree
from core.textures import BasicTexture, ImprovedTexture, IsotropicTexture
from core.tolerances import TEXTURE_MEAN_ABS_EDGE

INV_PI = 1.0 / np.pi


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_dirs(n, seed=0):
    return unit(np.random.default_rng(seed).normal(size=(n, 3)))


def brute_density(mesh, grid, dirs):
    """{voxel: (Q,) sum_i A_i c_i / h^2} over core.clip's pieces; c = |V.N| for two-sided
    materials and max(0, V.N) for one-sided ones (the texture code is not used)."""
    sub = clip_mesh(mesh, grid, with_vertices=False)
    two = np.array([m.two_sided for m in mesh.materials])[mesh.material[sub.face]]
    c = sub.normal @ np.asarray(dirs).T  # (M, Q)
    c = np.where(two[:, None], np.abs(c), np.maximum(c, 0.0))
    w = (sub.area / grid.h ** 2)[:, None] * c
    out = {}
    for v in np.unique(sub.voxel):
        out[int(v)] = w[sub.voxel == v].sum(axis=0)
    return out, sub


def quad(x0, x1, y0, y1, z, normal_up=True):
    """Two triangles of the rectangle [x0,x1]x[y0,y1] at height z; normal +Z or -Z."""
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]]) if normal_up else np.array([[0, 2, 1], [0, 3, 2]])
    return v, f


def square_x(cx, cy, cz, half, facing):
    """Square in the plane x = cx with normal facing*(+X)."""
    v = np.array([[cx, cy - half, cz - half], [cx, cy + half, cz - half],
                  [cx, cy + half, cz + half], [cx, cy - half, cz + half]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    n = np.cross(v[1] - v[0], v[2] - v[0])
    if np.sign(n[0]) != facing:
        f = f[:, ::-1]
    return v, f


@pytest.fixture(scope="module")
def tree():
    mesh = make_tree(polygons=5000)
    lo, hi = mesh.bounds()
    return mesh, Grid.from_bounds(lo, hi, 20)


@pytest.fixture(scope="module")
def tree_exact(tree):
    mesh, grid = tree
    dirs = random_dirs(1000, seed=1)
    exact, sub = brute_density(mesh, grid, dirs)
    return dirs, exact, sub


# -- improved type: exact ---------------------------------------------------------------------
def test_improved_all_points_equals_brute_force(tree, tree_exact):
    mesh, grid = tree
    dirs, exact, sub = tree_exact
    # the registration's arithmetic against the clipper: without core.shells' weights (a few
    # of the tree's random leaves happen to lie on each other, opposite-facing)
    tex = bake(mesh, grid, kind="improved", points=None, merge_deg=0, shells=False).texture
    assert set(tex.voxels.tolist()) == set(exact)
    # several voxels: the most crowded, the one with most bark, and a spread of others
    counts = np.bincount(np.searchsorted(tex.voxels, sub.voxel), minlength=tex.n_voxels)
    bark = np.bincount(np.searchsorted(tex.voxels, sub.voxel[mesh.material[sub.face] == 0]),
                       minlength=tex.n_voxels)
    pick = {int(np.argmax(counts)), int(np.argmax(bark)), *np.linspace(0, tex.n_voxels - 1, 8).astype(int)}
    rho = tex.density(dirs)  # (V, Q)
    assert rho.shape == (tex.n_voxels, len(dirs))
    for i in pick:
        want = exact[int(tex.voxels[i])]
        np.testing.assert_allclose(rho[i], want, rtol=1e-9, atol=1e-15)
        # density_at: one direction per voxel
        for q in (0, 17, 999):
            got = tex.density_at(np.repeat(dirs[q:q + 1], tex.n_voxels, axis=0))[i]
            assert abs(got - want[q]) <= 1e-9 * want[q] + 1e-15
    # all voxels at once, through density_at with a different direction for each voxel
    q = np.arange(tex.n_voxels) % len(dirs)
    want = np.array([exact[int(v)][k] for v, k in zip(tex.voxels, q)])
    np.testing.assert_allclose(tex.density_at(dirs[q]), want, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("model", ["plain", "correlated"])
@pytest.mark.parametrize("K", [1, 3, 6, 24, None])
def test_reducing_points_conserves_area(tree, K, model):
    # the method's remainder (plain) and the correlated bake's fold into the nearest points
    # (tests/test_fold.py) both keep every voxel's area
    mesh, grid = tree
    full = bake(mesh, grid, kind="improved", points=None, merge_deg=0, shells=False,
                model=model).texture
    tex = bake(mesh, grid, kind="improved", points=K, merge_deg=0, shells=False,
               model=model).texture
    assert np.array_equal(tex.voxels, full.voxels)
    np.testing.assert_allclose(tex.total_area(), full.total_area(), rtol=1e-9)
    counts = np.diff(tex.offsets)
    if K is not None:
        assert counts.max() <= K
        if model == "plain":
            assert tex.rS.sum() > 0  # the tree's voxels hold more than K distinct normals
    else:
        assert np.all(tex.rS == 0)
    # the total is the sub-polygons' one-sided-equivalent area (two-sided counts twice)
    sub = clip_mesh(mesh, grid, with_vertices=False)
    two = np.array([m.two_sided for m in mesh.materials])[mesh.material[sub.face]]
    want = np.bincount(np.searchsorted(tex.voxels, sub.voxel),
                       weights=sub.area / grid.h ** 2 * np.where(two, 2, 1), minlength=tex.n_voxels)
    np.testing.assert_allclose(tex.total_area(), want, rtol=1e-9)


def _points_by_voxel(tex):
    """{voxel: rows (S, normal, material) sorted} -- a voxel's points as a set."""
    out = {}
    for i, v in enumerate(tex.voxels):
        a, b = tex.offsets[i], tex.offsets[i + 1]
        rows = np.column_stack([tex.S[a:b], tex.normal[a:b], tex.material[a:b]])
        out[int(v)] = rows[np.lexsort(rows.T[::-1])]
    return out


@pytest.mark.parametrize("K", [1, 3, 8])
def test_kept_points_are_the_largest(tree, K):
    # the method's rule (the plain model; the correlated bake folds the rest into them)
    mesh, grid = tree
    full = bake(mesh, grid, kind="improved", points=None, model="plain").texture
    tex = bake(mesh, grid, kind="improved", points=K, model="plain").texture
    counts = np.diff(full.offsets)
    assert counts.max() > K  # some voxels are ranked
    for i in np.flatnonzero(counts > K)[:50]:
        pts = slice(full.offsets[i], full.offsets[i + 1])
        order = np.argsort(-full.S[pts], kind="stable")
        got = np.sort(tex.S[tex.offsets[i]:tex.offsets[i + 1]])[::-1]
        np.testing.assert_allclose(got, full.S[pts][order][:K], rtol=1e-12)
        # the others fold into the remainder, two-sided ones counting twice
        sides = np.where(full.two_sided[pts], 2.0, 1.0)
        assert tex.rS[i] == pytest.approx((full.S[pts] * sides)[order][K:].sum(), rel=1e-9)


@pytest.mark.parametrize("fold", [False, True])
def test_registration_does_not_depend_on_face_order(tree, fold):
    """The bake numbers faces in merge order so registration needs no sort; surfels of any
    other face order (the sorting path) must register to the same points."""
    from core.surfels import surfels_from
    from core.textures.improved import merge_order

    mesh, grid = tree
    shuffled = mesh.take_faces(np.random.default_rng(3).permutation(mesh.n_faces))
    g = shuffled.face_geometry()
    ordered = shuffled.take_faces(merge_order(g.normal, shuffled.material)[0])
    texs = []
    for m in (shuffled, ordered):
        sub = clip_mesh(m, grid, with_vertices=False, with_centroids=False)
        texs.append(ImprovedTexture.register(surfels_from(sub, m), grid, {}, points=6, fold=fold))
    a, b = texs
    assert np.array_equal(a.voxels, b.voxels)
    assert np.array_equal(np.diff(a.offsets), np.diff(b.offsets))
    pa, pb = _points_by_voxel(a), _points_by_voxel(b)
    for v in pa:
        np.testing.assert_allclose(pa[v], pb[v], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(a.rS, b.rS, rtol=1e-9)
    np.testing.assert_allclose(a.r_kd, b.r_kd, rtol=1e-9)


# -- basic type: interpolation converges -----------------------------------------------------
def test_basic_interpolation_error_falls_with_N(tree, tree_exact):
    mesh, grid = tree
    dirs, exact, _ = tree_exact
    errs = {}
    for n in (6, 26, 162):
        tex = bake(mesh, grid, kind="basic", points=n).texture
        want = np.stack([exact[int(v)] for v in tex.voxels])
        ok = want > 1e-9 * want.max()
        rel = np.abs(tex.density(dirs) - want)[ok] / want[ok]
        errs[n] = (float(rel.mean()), float(np.median(rel)))
    print("basic relative interpolation error (mean, median) by N:", errs)
    for k in (0, 1):
        assert errs[6][k] > errs[26][k] > errs[162][k]
    assert errs[162][0] < 0.5 * errs[6][0] and errs[162][1] < 0.25 * errs[6][1]


# -- horizontal flakes ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def flakes():
    mesh = make_flakes(n=3000, orientation="horizontal", box=(1.0, 1.0, 1.0), seed=3)
    grid = Grid.from_bounds(*mesh.bounds(), 4)
    up, side = np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]])
    exact_up, sub = brute_density(mesh, grid, up)
    return mesh, grid, sub


def test_horizontal_flakes_improved_exact(flakes):
    mesh, grid, sub = flakes
    S = np.bincount(sub.voxel, weights=sub.area / grid.h ** 2, minlength=grid.size)
    tex = bake(mesh, grid, kind="improved", points=24).texture
    S = S[tex.voxels]
    assert np.all(S > 0)
    dirs = np.array([[0, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0], [0, 1.0, 0], unit([1, 1, 0])])
    rho = tex.density(dirs)
    np.testing.assert_allclose(rho[:, 0], S, rtol=1e-9)  # two-sided: same from below
    np.testing.assert_allclose(rho[:, 1], S, rtol=1e-9)
    np.testing.assert_allclose(rho[:, 2:], 0.0, atol=1e-12)
    # at 60 deg from vertical: S cos 60
    v = np.array([[np.sin(np.pi / 3), 0.0, np.cos(np.pi / 3)]])
    np.testing.assert_allclose(tex.density(v)[:, 0], 0.5 * S, rtol=1e-9)
    assert abs(S.sum() - mesh.total_area() / grid.h ** 2) < 1e-9 * S.sum()
    assert tex.n_points == tex.n_voxels  # one normal per voxel: all merged


@pytest.mark.parametrize("n", [26, 162])
def test_horizontal_flakes_basic(flakes, n):
    mesh, grid, sub = flakes
    tex = bake(mesh, grid, kind="basic", points=n).texture
    S = np.bincount(sub.voxel, weights=sub.area / grid.h ** 2, minlength=grid.size)[tex.voxels]
    # the density sphere holds the exact projected area at its own directions
    for d in ([0, 0, 1.0], [0, 0, -1.0], [1.0, 0, 0]):
        i = int(np.argmax(tex.dirs @ d))
        np.testing.assert_allclose(tex.rho[:, i], S * abs(tex.dirs[i, 2]), rtol=1e-9, atol=1e-12)
    up = tex.density(np.array([[0, 0, 1.0]]))[:, 0]
    side = tex.density(np.array([[1.0, 0, 0], [0, 1.0, 0]]))
    tol = 0.1  # interpolation blends neighbours 1/sqrt(N) apart; exact at the points above
    print(n, "up/S", (up / S).min(), "side/S", (side / S[:, None]).max())
    assert np.all(np.abs(up / S - 1) < tol)
    assert np.all(side / S[:, None] < tol)


def test_horizontal_flakes_isotropic_one_value(flakes):
    mesh, grid, sub = flakes
    tex = bake(mesh, grid, kind="isotropic").texture
    S = np.bincount(sub.voxel, weights=sub.area / grid.h ** 2, minlength=grid.size)[tex.voxels]
    rho = tex.density(np.array([[0, 0, 1.0], [1.0, 0, 0]]))
    np.testing.assert_allclose(rho[:, 0], rho[:, 1], rtol=0)
    np.testing.assert_allclose(rho[:, 0], S / 2, rtol=1e-9)  # two-sided area / 2


# -- directional colour -----------------------------------------------------------------------
RED, BLUE = (0.8, 0.0, 0.0), (0.0, 0.0, 0.8)


@pytest.fixture(scope="module")
def red_blue():
    """Three small red squares facing +X and three blue ones facing -X in one unit voxel."""
    mats = [Material("red", kd=RED, two_sided=False), Material("blue", kd=BLUE, two_sided=False)]
    vs, fs, ms = [], [], []
    for k, (x, y, z) in enumerate([(0.3, 0.3, 0.3), (0.5, 0.6, 0.4), (0.7, 0.4, 0.7)]):
        for facing, mat in ((1, 0), (-1, 1)):
            v, f = square_x(x + 0.05 * facing, y, z, 0.08, facing)
            fs.append(f + sum(len(a) for a in vs))
            vs.append(v)
            ms += [mat, mat]
    mesh = Mesh(np.concatenate(vs), np.concatenate(fs), np.array(ms), None, mats)
    grid = Grid((0.0, 0.0, 0.0), 1.0, (1, 1, 1))
    return mesh, grid


@pytest.mark.parametrize("kind,points", [("basic", 6), ("basic", 26), ("improved", 24), ("improved", None)])
def test_directional_colour(red_blue, kind, points):
    mesh, grid = red_blue
    tex = bake(mesh, grid, kind=kind, points=points).texture
    assert tex.n_voxels == 1
    E = np.ones((1, 3))
    px, mx = np.array([[1.0, 0, 0]]), np.array([[-1.0, 0, 0]])
    from_px = tex.radiance(px, px, E)[0]
    from_mx = tex.radiance(mx, mx, E)[0]
    S = 3 * 0.16 ** 2  # per colour
    # basic:26 spreads each normal over its neighbours (45 degrees away, m = 12) for shading
    # and interpolates density between them: the colour stays pure, its level 3.3 % low
    # (density -1.9 %, the spread facets' mean radiance -1.4 %)
    rtol = 0.04 if (kind, points) == ("basic", 26) else 1e-9
    np.testing.assert_allclose(from_px, np.array(RED) * INV_PI * S, rtol=rtol, atol=1e-15)
    np.testing.assert_allclose(from_mx, np.array(BLUE) * INV_PI * S, rtol=rtol, atol=1e-15)


def test_directional_colour_isotropic_same_mix(red_blue):
    mesh, grid = red_blue
    tex = bake(mesh, grid, kind="isotropic").texture
    E = np.ones((1, 3))
    px, mx = np.array([[1.0, 0, 0]]), np.array([[-1.0, 0, 0]])
    a, b = tex.radiance(px, px, E)[0], tex.radiance(mx, mx, E)[0]
    np.testing.assert_allclose(a, b, rtol=1e-12)
    assert a[0] > 0 and a[2] > 0 and abs(a[0] - a[2]) < 1e-12  # purple: equal red and blue


# -- texture colour ---------------------------------------------------------------------------
def split_image(w=64, h=8, alpha=1.0):
    img = np.zeros((h, w, 4), np.float32)
    img[:, : w // 2] = (1.0, 0.0, 0.0, alpha)
    img[:, w // 2:] = (0.0, 0.0, 1.0, alpha)
    return img


def textured_quad(x1, image):
    """A quad [0, x1] x [0, 1] at z = 0.5, u = x / x1, v = y; white material with ``image``."""
    v, f = quad(0.0, x1, 0.0, 1.0, 0.5)
    uv_of = lambda p: (p[0] / x1, p[1])  # noqa: E731
    uvs = np.array([[uv_of(v[i]) for i in tri] for tri in f])
    mat = Material("tex", kd=(1.0, 1.0, 1.0), two_sided=False, image=image)
    return Mesh(v, f, None, uvs, [mat])


def test_texture_colour_one_voxel_per_half():
    mesh = textured_quad(2.0, split_image())
    grid = Grid((0.0, 0.0, 0.0), 1.0, (2, 1, 1))
    for kind in ("isotropic", "improved", "basic"):
        tex = bake(mesh, grid, kind=kind, points=6 if kind == "basic" else 24).texture
        assert tex.n_voxels == 2
        # (core.texture_lookup keeps each piece's taps inside its face and voxel: only the
        # filter's tails reach across the edge)
        np.testing.assert_allclose(tex.mean_color(), [[1, 0, 0], [0, 0, 1]],
                                   atol=TEXTURE_MEAN_ABS_EDGE / 10, err_msg=kind)


def test_texture_colour_straddling_voxel_is_centred_mix():
    """x in [0, 3] in voxels of 1: voxel 1 covers u in [1/3, 2/3], half red half blue."""
    mesh = textured_quad(3.0, split_image(w=2, h=2))
    grid = Grid((0.0, 0.0, 0.0), 1.0, (3, 1, 1))
    tex = bake(mesh, grid, kind="improved", points=None).texture
    np.testing.assert_allclose(tex.mean_color()[1], [0.5, 0, 0.5], atol=1e-9)


def test_texture_colour_straddling_voxel_area_weighted():
    """x in [0, 2], voxels of 0.75: voxel 1 covers x in [0.75, 1.5) -> 1/3 red, 2/3 blue."""
    mesh = textured_quad(2.0, split_image(w=64))
    grid = Grid((0.0, 0.0, 0.0), 0.75, (3, 2, 1))
    tex = bake(mesh, grid, kind="isotropic").texture
    i = int(np.flatnonzero(tex.voxels == grid.ravel([1, 0, 0]))[0])
    # the texture is averaged over each piece's UV footprint (core.texture_lookup), to
    # TEXTURE_MEAN_ABS_EDGE at a hard colour edge; one sample at the piece's centroid would
    # give pure blue here
    np.testing.assert_allclose(tex.mean_color()[i], [1 / 3, 0, 2 / 3], atol=TEXTURE_MEAN_ABS_EDGE)
    np.testing.assert_allclose(tex.mean_color()[0], [1, 0, 0], atol=1e-6)


def test_alpha_cutout_counts_only_opaque_area_and_colour():
    """One voxel holding a card whose left half is transparent red, right half opaque blue."""
    img = split_image(w=64)
    img[:, :32, 3] = 0.0
    mesh = textured_quad(1.0, img)
    tex = bake(mesh, Grid((0.0, 0.0, 0.0), 1.0, (1, 1, 1)), kind="improved", points=None).texture
    np.testing.assert_allclose(tex.density(np.array([[0, 0, 1.0]]))[0, 0], 0.5, atol=0.02)
    np.testing.assert_allclose(tex.mean_color()[0], [0, 0, 1], atol=0.02)


def test_image_alpha_scales_area():
    opaque = bake(textured_quad(2.0, split_image()), Grid((0.0, 0.0, 0.0), 1.0, (2, 1, 1)),
                  kind="isotropic").texture
    half = bake(textured_quad(2.0, split_image(alpha=0.25)), Grid((0.0, 0.0, 0.0), 1.0, (2, 1, 1)),
                kind="isotropic").texture
    np.testing.assert_allclose(opaque.S, [1.0, 1.0], rtol=1e-12)  # one-sided: S = A / h^2
    np.testing.assert_allclose(half.S, 0.25 * opaque.S, rtol=1e-6)
    imp = bake(textured_quad(2.0, split_image(alpha=0.25)), Grid((0.0, 0.0, 0.0), 1.0, (2, 1, 1)),
               kind="improved").texture
    np.testing.assert_allclose(imp.density(np.array([[0, 0, 1.0]]))[:, 0], 0.25, rtol=1e-6)


# -- radiometry -------------------------------------------------------------------------------
KD, KS, NEXP = np.array([0.6, 0.4, 0.2]), 0.3, 10.0


@pytest.fixture(scope="module")
def facet_up():
    v, f = quad(0.2, 0.7, 0.1, 0.9, 0.5)  # area 0.4 in a unit voxel, normal +Z
    mesh = Mesh(v, f, None, None, [Material("m", kd=tuple(KD), ks=KS, n=NEXP, two_sided=False)])
    return mesh, Grid((0.0, 0.0, 0.0), 1.0, (1, 1, 1))


@pytest.mark.parametrize("kind,points", [("improved", 24), ("basic", 6)])
def test_radiometry_thick_limit(facet_up, kind, points):
    mesh, grid = facet_up
    mesh_d = Mesh(mesh.vertices, mesh.faces, None, None,
                  [Material("m", kd=tuple(KD), ks=0.0, n=1.0, two_sided=False)])
    tex = bake(mesh_d, grid, kind=kind, points=points).texture
    z = np.array([[0.0, 0.0, 1.0]])
    E = np.array([[2.0, 3.0, 5.0]])
    rho = tex.density_at(z)[0]
    assert abs(rho - 0.4) < 1e-12
    np.testing.assert_allclose(tex.radiance(z, z, E)[0] / rho, KD * E[0] / np.pi, rtol=1e-12)


def test_radiometry_cosines_at_60_degrees(facet_up):
    mesh, grid = facet_up
    tex = bake(mesh, grid, kind="improved", points=24).texture
    S, E = 0.4, np.array([[1.0, 2.0, 4.0]])
    z = np.array([[0.0, 0.0, 1.0]])
    v60 = np.array([[np.sin(np.pi / 3), 0.0, 0.5]])
    m60 = np.array([[-np.sin(np.pi / 3), 0.0, 0.5]])
    # view at 60 deg, light overhead: coverage cos60, irradiance cos0, R = +Z so R.V = cos60
    want = S * 0.5 * E[0] * (KD / np.pi + KS * (NEXP + 2) / (2 * np.pi) * 0.5 ** NEXP)
    np.testing.assert_allclose(tex.radiance(v60, z, E)[0], want, rtol=1e-12)
    # light at 60 deg, view overhead: N.L = cos60, R = mirror -> R.V = cos60
    np.testing.assert_allclose(tex.radiance(z, v60, E)[0], want, rtol=1e-12)
    # mirror configuration: R.V = 1, both cosines 1/2
    want = S * 0.5 * E[0] * 0.5 * (KD / np.pi + KS * (NEXP + 2) / (2 * np.pi))
    np.testing.assert_allclose(tex.radiance(v60, m60, E)[0], want, rtol=1e-12)
    # from behind a one-sided facet: nothing
    assert np.all(tex.radiance(-z, -z, E) == 0) and tex.density_at(-z)[0] == 0


# -- bad input --------------------------------------------------------------------------------
def test_bad_input_messages(facet_up):
    mesh, grid = facet_up
    with pytest.raises(InputError, match="resolution must be an integer >= 1"):
        Grid.from_bounds((0, 0, 0), (1, 1, 1), 0)
    for p in (0, -3):
        with pytest.raises(InputError, match="points must be an integer >= 1"):
            bake(mesh, grid, kind="improved", points=p)
    with pytest.raises(InputError, match="unknown texture type 'fancy'; choose one of"):
        bake(mesh, grid, kind="fancy")
    with pytest.raises(InputError, match="at least 6 directions"):
        bake(mesh, grid, kind="basic", points=5)


def test_memory_budget_refuses_before_allocating(monkeypatch):
    mesh = make_flakes(n=2000, orientation="random")
    grid = Grid.from_bounds(*mesh.bounds(), 64)
    settings = BakeSettings(kind="improved", points=24, memory_budget=1000)
    pieces, peak = estimate_memory(mesh, grid, settings)

    def boom(*a, **k):
        raise AssertionError("clipping started despite the budget")

    monkeypatch.setattr("core.bake.iter_clip", boom)
    with pytest.raises(InputError) as err:
        bake(mesh, grid, settings)
    msg = str(err.value)
    assert "budget" in msg and f"{pieces:.3g} sub-polygons" in msg
    # the estimate is quoted as a non-zero number, in units that show it
    assert "about 0.0 " not in msg and "budget of 0.0 " not in msg, msg
    assert "budget of 1000 bytes" in msg
    assert f"about {peak / 2**20:.3g} MiB" in msg or f"about {peak / 2**10:.3g} KiB" in msg, msg
    assert "raise the memory budget" in msg


@pytest.mark.parametrize("res", [8, 20, 64])
@pytest.mark.parametrize("which", ["tree", "flakes"])
def test_memory_estimate_bounds_the_pieces(res, which):
    """The estimate's piece count bounds the clip's, so its peak stays on the safe side."""
    mesh = make_tree(polygons=3000) if which == "tree" else make_flakes(n=2000, orientation="random")
    grid = Grid.from_bounds(*mesh.bounds(), res)
    pieces, peak = estimate_memory(mesh, grid, BakeSettings())
    got = len(clip_mesh(mesh, grid, with_vertices=False, with_centroids=False))
    assert got <= pieces <= 2.0 * got
    assert peak > pieces * 130.0


def test_back_to_back_twins_count_once():
    """Real assets fake two-sidedness with reversed copies of each face: a two-sided quad and
    its twin bake to exactly the single quad's density (the twin is dropped and counted); with
    a one-sided material the twin is the sheet's other side and both stay."""
    v = np.array([[0.1, 0.1, 0.5], [0.9, 0.1, 0.5], [0.9, 0.9, 0.5], [0.1, 0.9, 0.5]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    grid = Grid((0.0, 0.0, 0.0), 1.0, (1, 1, 1))
    dirs = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.6, 0.0, 0.8]])
    for two_sided in (True, False):
        mat = [Material("m", two_sided=two_sided)]
        single = bake(Mesh(v, f, None, None, mat), grid, kind="improved", points=None)
        twins = bake(Mesh(v, np.concatenate([f, f[:, ::-1]]), None, None, mat), grid,
                     kind="improved", points=None)
        expected = single.texture.density(dirs)
        if two_sided:
            assert twins.stats["twin_faces"] == 2
            np.testing.assert_allclose(twins.texture.density(dirs), expected, rtol=1e-12)
        else:
            assert twins.stats["twin_faces"] == 0
            # one-sided: each side counts toward its own hemisphere -> |cos| S overall
            np.testing.assert_allclose(twins.texture.density(dirs), [[0.64, 0.64, 0.64 * 0.8]], rtol=1e-9)
        assert twins.stats["polygons"] == 4


def test_rewound_geometry_is_a_whole_recomputation():
    """The bake recomputes only the rewound faces' geometry after the closed bodies: the same
    bits as ``face_geometry()`` of the rewound mesh."""
    from core.bake import _rewound_geometry
    from core.samples import make_tree

    mesh = make_tree(seed=2, polygons=2_000)
    rewound = np.random.default_rng(0).random(mesh.n_faces) < 0.3
    after = Mesh(mesh.vertices, np.where(rewound[:, None], mesh.faces[:, ::-1], mesh.faces),
                 mesh.material, None, mesh.materials)
    got, want = _rewound_geometry(after, mesh.face_geometry(), rewound), after.face_geometry()
    for name in ("normal", "double_area", "perimeter", "good"):
        assert np.array_equal(getattr(got, name), getattr(want, name)), name
    assert not np.array_equal(got.normal, mesh.face_geometry().normal)
    same = mesh.face_geometry()
    assert _rewound_geometry(mesh, same, None) is same


def test_the_sheets_thread_reports_its_error_and_is_joined_on_cancel(monkeypatch):
    """core.bake._SideJob: an error while finding the sheets on their own thread reaches the
    bake's caller; a bake cancelled during the clip waits for that thread (no work left
    running after the job is closed)."""
    import threading
    import time

    import core.bake as B
    import core.jobs
    from core.errors import Cancelled
    from core.jobs import run

    monkeypatch.setattr(core.jobs, "THREADS", 2)  # (the thread whatever the machine)
    mesh = make_flakes(500, orientation="random", seed=2)
    grid = Grid.from_bounds(*mesh.bounds(), 4)

    class SheetsFailed(RuntimeError):
        pass

    def failing(*args):
        raise SheetsFailed("sheets")

    real, finished = B._sheet_data, []
    monkeypatch.setattr(B, "_sheet_data", failing)
    with pytest.raises(SheetsFailed):
        bake(mesh, grid)

    def slow(*args):
        time.sleep(0.3)
        finished.append(threading.current_thread() is not threading.main_thread())
        return real(*args)

    monkeypatch.setattr(B, "_sheet_data", slow)
    before = threading.active_count()
    with pytest.raises(Cancelled):  # cancelled at the clip's first step
        run(B.iter_bake(mesh, grid, BakeSettings()), should_cancel=lambda: True)
    assert finished == [True] and threading.active_count() == before


def _leaves_with_thin_shells(seed=3):
    """A small tree whose leaves are thin shells: every face again, reversed and 0.1 mm
    behind (the search beside the clip finds them)."""
    tree = make_tree(seed=seed, polygons=1500)
    v, f = tree.vertices, tree.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    back = v[f[:, ::-1]] - 1e-4 * n[:, None, :]  # (F, 3, 3)
    verts = np.concatenate([v, back.reshape(-1, 3)])
    faces = np.concatenate([f, len(v) + np.arange(3 * len(f)).reshape(-1, 3)])
    material = np.concatenate([tree.material, tree.material])
    return Mesh(verts, faces, material=material, materials=tree.materials)


def test_search_and_correlation_beside_the_clip_give_the_same_bake_as_one_thread(monkeypatch):
    """core.bake runs the thin-shell search beside the clip and the correlation sums beside
    registration on threads of their own; with one thread they run in turn. The texture,
    its correlation data and the shells' statistics are the same bits either way."""
    import core.jobs

    mesh = _leaves_with_thin_shells()
    grid = Grid.from_bounds(*mesh.bounds(), 12)
    got = {}
    for threads in (1, 2):
        monkeypatch.setattr(core.jobs, "THREADS", threads)
        got[threads] = bake(mesh, grid)
    a, b = got[1], got[2]
    assert a.stats["double_layer_faces"] > 0  # (the search found the shells)
    assert a.stats["double_layer_faces"] == b.stats["double_layer_faces"]
    assert a.stats["double_layer_area"] == b.stats["double_layer_area"]
    for name in ("voxels", "offsets", "normal", "S", "rS"):
        np.testing.assert_array_equal(getattr(a.texture, name), getattr(b.texture, name), err_msg=name)
    for name in ("omega", "phi", "size", "main", "share", "side"):
        np.testing.assert_array_equal(getattr(a.texture.correlation, name),
                                      getattr(b.texture.correlation, name), err_msg=name)


def test_the_search_thread_stops_the_clip_on_error_and_is_cancelled_with_the_bake(monkeypatch):
    """The thin-shell search's error (its work bound's refusal) stops the bake at the clip's
    next batch, before registration; a bake cancelled during the clip sets the search's
    cancel event and waits for its thread."""
    import threading
    import time

    import core.bake as B
    import core.jobs
    from core.errors import Cancelled
    from core.jobs import run

    monkeypatch.setattr(core.jobs, "THREADS", 2)
    mesh = make_flakes(3000, orientation="random", seed=2)
    grid = Grid.from_bounds(*mesh.bounds(), 8)
    registered = []
    real_register = ImprovedTexture.register.__func__

    def register(cls, *args, **kw):
        registered.append(True)
        return real_register(cls, *args, **kw)

    monkeypatch.setattr(ImprovedTexture, "register", classmethod(register))

    def refusing(*args):
        raise InputError("the thin-shell search would compare too many face pairs")

    monkeypatch.setattr(B, "find_shells", refusing)
    with pytest.raises(InputError, match="thin-shell"):
        bake(mesh, grid)
    assert registered == []

    seen = []

    def waiting(mesh, geometry, h, two_sided, cancel):
        seen.append(cancel.wait(10.0))  # set by the cancelled bake, not by the timeout
        return B.find_shells.__wrapped__(mesh, geometry, h, two_sided, cancel)

    from core.shells import find_shells
    waiting.__wrapped__ = find_shells
    monkeypatch.setattr(B, "find_shells", waiting)
    before = threading.active_count()
    t0 = time.perf_counter()
    with pytest.raises(Cancelled):
        run(B.iter_bake(mesh, grid, BakeSettings()), should_cancel=lambda: True)
    assert seen == [True] and time.perf_counter() - t0 < 8.0
    assert threading.active_count() == before and registered == []


def test_with_one_thread_the_search_refuses_before_the_clip(monkeypatch):
    """With one thread nothing runs beside the clip: the thin-shell search then runs before
    it (as before it ran beside), so that its refusal still comes before the clip's work, not
    after the whole clip and texture lookup; its seconds stay within ``total``."""
    import core.bake as B
    import core.jobs

    monkeypatch.setattr(core.jobs, "THREADS", 1)
    mesh = make_flakes(3000, orientation="random", seed=2)
    grid = Grid.from_bounds(*mesh.bounds(), 8)
    clipped = []
    real_clip = B.iter_clip

    def clip(*args, **kw):
        clipped.append(True)
        return (yield from real_clip(*args, **kw))

    monkeypatch.setattr(B, "iter_clip", clip)

    def refusing(*args):
        raise InputError("the thin-shell search would compare too many face pairs")

    real_search = B.find_shells
    monkeypatch.setattr(B, "find_shells", refusing)
    with pytest.raises(InputError, match="thin-shell"):
        bake(mesh, grid)
    assert clipped == []

    monkeypatch.setattr(B, "find_shells", real_search)
    s = bake(mesh, grid).stats["seconds"]
    assert clipped == [True]
    assert s["total"] >= s["shells"] + s["clip"] + s["register"] - 1e-9
