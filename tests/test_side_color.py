"""core.side_color: the per-voxel fit of the colour seen from a direction (the Directional
material's side grids)."""
import dataclasses

import numpy as np
import pytest

from core import side_color
from core.bake import bake
from core.directions import fibonacci_sphere
from core.grid import Grid
from core.samples import make_flakes, make_tree


def _brute_force(tex, n_dirs=6000):
    """(V, 3, 3) per-channel k_c: the rho-weighted least squares of C_c(v) / mean_c - 1 by
    k_c . v over a dense direction set, C(v) the projected-area mean of the sides facing v."""
    v = fibonacci_sphere(n_dirs)
    c = tex.normal @ v.T  # (P, Q)
    two = tex.two_sided[:, None]
    w = tex.S[:, None] * np.where(two, np.abs(c), np.maximum(c, 0.0))
    front = c > 0
    V = tex.n_voxels
    own = tex.owner
    mean = tex.mean_color()
    out = np.zeros((V, 3, 3))
    for vox in range(V):  # a test-sized reference, voxel by voxel
        p = own == vox
        rho = w[p].sum(axis=0) + tex.rS[vox] / 4.0
        A = (v * rho[:, None]).T @ v
        for ch in range(3):
            col = np.where(front[p], tex.kd[p, ch][:, None], tex.kd_back[p, ch][:, None])
            num = (w[p] * col).sum(axis=0) + tex.rS[vox] / 4.0 * tex.r_kd[vox, ch]
            target = num / np.maximum(rho, 1e-300) / mean[vox, ch] - 1.0
            out[vox, ch] = np.linalg.solve(A, (v * (rho * target)[:, None]).sum(axis=0))
    return out


def _two_coloured_leaf():
    """One horizontal two-sided flake, front (0.6, 0.3, 0.1) and back (0.2, 0.3, 0.5)."""
    mesh = make_flakes(1, "horizontal", seed=0, edge=0.2)
    mesh.materials = [dataclasses.replace(m, kd=(0.6, 0.3, 0.1), kd_back=(0.2, 0.3, 0.5))
                      for m in mesh.materials]
    return mesh


def test_one_two_sided_leaf_sees_its_own_side():
    mesh = _two_coloured_leaf()
    lo, hi = mesh.bounds()
    tex = bake(mesh, Grid.from_bounds(lo - 0.01, hi + 0.01, 2), kind="improved", points=24).texture
    k, g = side_color.side_terms(tex)
    f, b = np.array([0.6, 0.3, 0.1]), np.array([0.2, 0.3, 0.5])
    kc = g[:, :, None] * k[:, None, :]  # (V, channel, xyz)
    want = (4.0 / 3.0) * (f - b) / (f + b)  # along the normal +z
    assert np.allclose(kc[:, :, 2], want, atol=1e-9)
    assert np.allclose(kc[:, :, :2], 0.0, atol=1e-9)


def test_side_terms_are_the_least_squares_fit():
    mesh = make_tree(seed=4, polygons=1500)  # pale leaf backs, one-sided bark
    lo, hi = mesh.bounds()
    tex = bake(mesh, Grid.from_bounds(lo, hi, 8), kind="improved", points=6).texture
    assert (tex.rS > 0).any() and not tex.two_sided.all()
    k, g = side_color.side_terms(tex)
    ref = _brute_force(tex)
    # the luminance's k is the fit of the luminance ratio (channels weighted by mean_c Y_c)
    mean = tex.mean_color()
    wy = mean * side_color.LUMA / (mean @ side_color.LUMA)[:, None]
    ref_y = np.einsum("vc,vck->vk", wy, ref)
    scale = np.abs(ref_y).max()
    assert np.abs(k - ref_y).max() < 0.01 * scale, np.abs(k - ref_y).max() / scale
    # g: each channel's share of k (the projection of k_c on k)
    want_g = np.einsum("vck,vk->vc", ref, ref_y) / np.maximum((ref_y ** 2).sum(axis=1), 1e-300)[:, None]
    big = np.linalg.norm(ref_y, axis=1) > 0.2 * scale
    assert big.sum() > 5
    assert np.allclose(g[big], want_g[big], atol=0.02 * np.abs(want_g[big]).max())


def test_one_colour_voxels_have_no_side_term():
    mesh = make_flakes(300, "random", seed=1)  # one material, kd_back = kd
    lo, hi = mesh.bounds()
    tex = bake(mesh, Grid.from_bounds(lo, hi, 4), kind="improved", points=24).texture
    k, g = side_color.side_terms(tex)
    assert np.abs(k).max() < 1e-12 and np.abs(g).max() < 1e-9


@pytest.mark.parametrize("kind", ["isotropic", "basic"])
def test_other_kinds_have_no_side_term(kind):
    mesh = make_flakes(300, "random", seed=2)
    lo, hi = mesh.bounds()
    tex = bake(mesh, Grid.from_bounds(lo, hi, 4), kind=kind, points=24).texture
    grids = side_color.side_grids(tex)
    assert set(grids) == set(side_color.GRIDS)
    assert all(np.all(a == 0) and a.dtype == np.float32 for a in grids.values())


def test_a_voxel_whose_areas_are_all_zero_has_no_side_term():
    """The sidecar quantises a point's relative area: one of ~1e-10 reads back as 0
    (decorativePlant at 50^3), and a voxel holding only such points has no side to fit; its
    grids must stay finite (core.vdb refuses NaN), its neighbours' terms unchanged."""
    mesh = _two_coloured_leaf()
    lo, hi = mesh.bounds()
    tex = bake(mesh, Grid.from_bounds(lo - 0.01, hi + 0.01, 2), kind="improved", points=24).texture
    k0, g0 = side_color.side_terms(tex)
    zero = tex.owner == 0
    assert zero.any() and (~zero).any() and tex.rS[0] == 0
    tex.S = np.where(zero, 0.0, tex.S)
    k, g = side_color.side_terms(tex)
    assert np.all(np.isfinite(k)) and np.all(np.isfinite(g))
    assert np.all(k[0] == 0) and np.all(g[0] == 0)
    assert np.allclose(k[1:], k0[1:]) and np.allclose(g[1:], g0[1:])
    assert all(np.all(np.isfinite(a)) for a in side_color.side_grids(tex).values())
