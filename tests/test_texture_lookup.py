"""core.texture_lookup: a piece's texture mean from one prefiltered lookup, against an
exhaustive average of the image over the piece's UV footprint.

The reference (:func:`exhaustive_means`) clips with outlines, fans each piece into triangles,
cuts each into 16 x 16 equal sub-triangles and samples the image bilinearly (as Blender's
Image Texture node does, repeating) at their centroids, weighted by area: 256 samples per fan
triangle. Accuracy is judged as the issue asks: mean absolute error over pieces of alpha, and
of colour weighted by the piece's opaque share (a piece's colour enters the texture in
proportion to its alpha), <= ``TEXTURE_MEAN_ABS`` on real textures and
``TEXTURE_MEAN_ABS_EDGE`` where hard colour edges run through the pieces.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.clip import clip_mesh
from core.grid import Grid
from core.mesh import Material, Mesh
from core.surfels import sample_image as bilinear  # the exhaustive reference's sampler
from core.surfels import texture_means
from core.texture_lookup import MipPyramid
from core.tolerances import TEXTURE_MEAN_ABS, TEXTURE_MEAN_ABS_EDGE

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


def _subdiv_points(L):
    pts = [((i + 1 / 3) / L, (j + 1 / 3) / L) for i in range(L) for j in range(L - i)]
    pts += [((i + 2 / 3) / L, (j + 2 / 3) / L) for i in range(L) for j in range(L - 1 - i)]
    a = np.array(pts)
    return np.column_stack([1.0 - a.sum(axis=1), a[:, 0], a[:, 1]])


def exhaustive_means(sub, sel, uvs, image, L=16, extension="REPEAT"):
    """(premultiplied RGBA mean (P, 4)) of ``image`` over pieces ``sel`` of ``sub`` (clipped
    with vertices): L^2 bilinear samples per fan triangle of each piece, read outside the
    image as ``extension``."""
    off = sub.vertex_offsets
    start, ntri = off[sel], off[sel + 1] - off[sel] - 2
    piece = np.repeat(np.arange(len(sel)), ntri)
    local = np.arange(int(ntri.sum())) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    base = start[piece]
    bary = sub.vertex_bary[np.stack([base, base + local + 1, base + local + 2], axis=1)]
    d1, d2 = bary[:, 1] - bary[:, 0], bary[:, 2] - bary[:, 0]
    weight = np.abs(d1[:, 1] * d2[:, 2] - d1[:, 2] * d2[:, 1])
    tri_uv = np.einsum("tci,tij->tcj", bary, uvs[sub.face[sel]][piece])
    sp = _subdiv_points(L)
    acc = np.zeros((len(sel), 4))
    for b in range(0, len(tri_uv), 2000):
        t = slice(b, b + 2000)
        uv = np.einsum("qc,tcj->tqj", sp, tri_uv[t]).reshape(-1, 2)
        tex = bilinear(image, uv, extension).reshape(len(weight[t]), len(sp), -1)
        a = tex[..., 3] if tex.shape[2] == 4 else np.ones(tex.shape[:2])
        pre = np.concatenate([tex[..., :3] * a[..., None], a[..., None]], axis=-1).mean(axis=1)
        for c in range(4):
            acc[:, c] += np.bincount(piece[t], weights=pre[:, c] * weight[t], minlength=len(sel))
    return acc / np.bincount(piece, weights=weight, minlength=len(sel))[:, None]


def errors(mesh, grid, mi, limit=1500, seed=0, reference=None):
    """(alpha-weighted colour MAE, alpha MAE, pieces) of material ``mi``'s pieces (a random
    subset of ``limit``) against the exhaustive reference, both read with the material's
    extension (the reference's with ``reference`` if given)."""
    sub = clip_mesh(mesh, grid, with_vertices=True, with_centroids=True)
    sel = np.flatnonzero(mesh.material[sub.face] == mi)
    if len(sel) > limit:
        sel = np.sort(np.random.default_rng(seed).choice(sel, limit, replace=False))
    image, ext = mesh.materials[mi].image, mesh.materials[mi].extension
    ref = exhaustive_means(sub, sel, mesh.uvs, image, extension=reference or ext)
    rgb, alpha = texture_means(sub, sel, mesh, image, ext)
    a0 = ref[:, 3]
    rgb0 = ref[:, :3] / np.where(a0 > 0, a0, 1.0)[:, None]
    e_col = float((np.abs(rgb - rgb0).mean(axis=1) * a0).sum() / max(a0.sum(), 1e-300))
    e_alpha = 0.0 if alpha is None else float(np.abs(alpha - a0).mean())
    return e_col, e_alpha, len(sel)


# -- real assets ------------------------------------------------------------------------------

def _real(name):
    from core.meshio import load_mesh

    path = REAL / name / f"{name}.obj"
    if not path.is_file():
        pytest.skip(f"real asset {name} not available")
    return load_mesh(path, scale=0.01, y_up=True)


@pytest.mark.parametrize("name", ["bush", "palm", "littlePlant", "spider_plant"])
@pytest.mark.parametrize("res", [50, 128])
def test_real_textures_match_exhaustive_mean(name, res):
    """Every textured material of the asset (bush: leaf.png's alpha cut-outs; palm: the atlas
    three materials share)."""
    mesh = _real(name)
    grid = Grid.from_bounds(*mesh.bounds(), res)
    checked = 0
    for mi, mat in enumerate(mesh.materials):
        if mat.image is None or not np.any(mesh.material == mi):
            continue
        e_col, e_alpha, n = errors(mesh, grid, mi)
        assert e_col <= TEXTURE_MEAN_ABS, (mat.name, e_col, n)
        assert e_alpha <= TEXTURE_MEAN_ABS, (mat.name, e_alpha, n)
        checked += 1
    assert checked


# -- synthetic hard edges ---------------------------------------------------------------------

def stripes(w=64, h=64, period=8, axis=1):
    """Hard-edged stripes: red / transparent-blue bands of ``period`` texels."""
    img = np.zeros((h, w, 4), np.float32)
    band = (np.arange(w if axis == 1 else h) // (period // 2)) % 2 == 0
    band = band[None, :] if axis == 1 else band[:, None]
    img[..., 0] = band
    img[..., 2] = ~band
    img[..., 3] = np.where(band, 1.0, 0.3)
    return img


def cards(n=300, seed=1, uv_scale=1.0):
    """Random cards (quads of 2 triangles) in a unit cube, UVs over the whole image times
    ``uv_scale`` (> 1: repeating), random offsets."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.1, 0.9, (n, 3))
    a = rng.normal(size=(n, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(a, rng.normal(size=(n, 3)))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    s = rng.uniform(0.05, 0.15, (n, 1))
    v = np.stack([c - s * a - s * b, c + s * a - s * b, c + s * a + s * b, c - s * a + s * b], 1)
    faces = np.arange(4 * n).reshape(n, 4)
    faces = np.stack([faces[:, [0, 1, 2]], faces[:, [0, 2, 3]]], 1).reshape(-1, 3)
    quad_uv = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
    uvs = np.tile(quad_uv, (n, 1, 1)) * uv_scale + np.repeat(rng.uniform(-1, 1, (n, 1, 2)), 2, 0)
    return v.reshape(-1, 3), faces, uvs


@pytest.mark.parametrize("period,uv_scale,res", [(16, 1.0, 24), (32, 2.5, 20), (32, 1.0, 40), (64, 1.0, 16)])
def test_hard_edges_match_exhaustive_mean(period, uv_scale, res):
    """Stripes (hard colour and alpha edges every 8 to 32 texels) on cards cut into pieces of
    a few to tens of texels, wrapping UVs (uv_scale > 1 and random offsets). (Denser stripes,
    4-texel bands through 15-texel pieces, measure ~0.034: the moments' box stands for the
    piece's shape.)"""
    v, f, uvs = cards(uv_scale=uv_scale)
    for axis in (0, 1):
        mesh = Mesh(v, f, None, uvs, [Material("s", image=stripes(period=period, axis=axis))])
        grid = Grid.from_bounds(*mesh.bounds(), res)
        e_col, e_alpha, n = errors(mesh, grid, 0)
        assert n > 500
        assert e_col <= TEXTURE_MEAN_ABS_EDGE, (axis, e_col)
        assert e_alpha <= TEXTURE_MEAN_ABS_EDGE, (axis, e_alpha)


def border_image(w=64, h=48):
    """Hard-edged stripes with a colour ramp across and an alpha ramp down: what lies past
    each border differs between the extension modes."""
    img = stripes(w, h, period=32)
    img[..., 1] = np.linspace(0.0, 1.0, w, dtype=np.float32)[None, :]
    img[..., 3] = np.linspace(0.2, 1.0, h, dtype=np.float32)[:, None]
    return img


@pytest.mark.parametrize("mode", ["REPEAT", "EXTEND", "CLIP", "MIRROR"])
def test_extension_modes_match_exhaustive_mean(mode):
    """Cards whose UVs run 2.5 tiles across from random offsets in [-1, 1] (most pieces
    outside [0, 1]), each extension mode against the exhaustive mean read the same way
    (Blender's Image Texture extensions); and the lookup is not a Repeat one in disguise:
    against the Repeat reference the other modes are off by several times the limit."""
    v, f, uvs = cards(uv_scale=2.5)
    mesh = Mesh(v, f, None, uvs, [Material("b", image=border_image(), extension=mode)])
    grid = Grid.from_bounds(*mesh.bounds(), 20)
    e_col, e_alpha, n = errors(mesh, grid, 0)
    assert n > 500
    assert e_col <= TEXTURE_MEAN_ABS_EDGE, (mode, e_col)
    assert e_alpha <= TEXTURE_MEAN_ABS_EDGE, (mode, e_alpha)
    if mode != "REPEAT":
        e_col_r, e_alpha_r, _ = errors(mesh, grid, 0, reference="REPEAT")
        assert max(e_col_r, e_alpha_r) > 3 * TEXTURE_MEAN_ABS_EDGE, (mode, e_col_r, e_alpha_r)


@pytest.mark.parametrize("mode, want", [("REPEAT", None), ("EXTEND", (0, 0, 1)),
                                        ("CLIP", (0, 0, 0)), ("MIRROR", None)])
def test_bake_reads_the_material_extension(mode, want):
    """A quad whose UVs lie in [1.25, 1.75] x [0.25, 0.75] on a red | blue image: the bake's
    pieces (core.surfels.surfels_from) read the material's extension: Repeat and Mirror
    the image's middle (half red, half blue), Extend the blue right border, Clip black."""
    from core.surfels import surfels_from

    img = np.zeros((8, 16, 3), np.float32)
    img[:, :8, 0] = 1.0
    img[:, 8:, 2] = 1.0
    v = np.array([[0, 0, 0.5], [1, 0, 0.5], [1, 1, 0.5], [0, 1, 0.5]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uvs = 1.25 + 0.5 * v[f][..., :2] - [0.0, 1.0]
    mesh = Mesh(v, f, None, uvs, [Material("q", kd=(1, 1, 1), image=img, extension=mode)])
    sub = clip_mesh(mesh, Grid((0, 0, 0), 1.0, (1, 1, 1)), with_vertices=False, with_centroids=True)
    tint = surfels_from(sub, mesh).tint
    mean = (tint * sub.area[:, None]).sum(0) / sub.area.sum()
    np.testing.assert_allclose(mean, (0.5, 0, 0.5) if want is None else want, atol=0.02)


@pytest.mark.parametrize("mode", ["REPEAT", "EXTEND", "CLIP", "MIRROR"])
def test_huge_uv_footprints_read_the_coarsest_level(mode):
    """UVs ~1e8 image widths across a face (a broken unwrap; 512^2 texels: the footprint's
    float32 spread overflowed, its axis and taps were NaN): every piece reads the pyramid's
    coarsest level (the image's mean), finite."""
    rng = np.random.default_rng(5)
    img = rng.uniform(0, 1, (512, 512, 4)).astype(np.float32)
    pre = img.astype(np.float64)
    pre[..., :3] *= pre[..., 3:]
    mean = pre.reshape(-1, 4).mean(0)
    v = np.array([[0.1, 0.1, 0.5], [0.9, 0.2, 0.5], [0.4, 0.9, 0.5]])
    uvs = np.array([[[0.2, 0.3], [1e8, 0.4], [0.5, 1e8]]])
    mesh = Mesh(v, np.array([[0, 1, 2]]), None, uvs, [Material("h", image=img, extension=mode)])
    for grid in (Grid((0, 0, 0), 1.0, (1, 1, 1)), Grid((0, 0, 0), 0.25, (4, 4, 4))):
        sub = clip_mesh(mesh, grid, with_vertices=False)
        rgb, alpha = texture_means(sub, np.arange(len(sub)), mesh, img, mode)
        assert np.isfinite(rgb).all() and np.isfinite(alpha).all()
        if mode != "CLIP":  # (Clip: a centre outside the image reads 0)
            np.testing.assert_allclose(alpha, mean[3], atol=1e-4)
            np.testing.assert_allclose(rgb, np.broadcast_to(mean[:3] / mean[3], rgb.shape), atol=1e-4)


def test_piece_on_a_colour_edge_does_not_bleed():
    """A quad whose two voxels split the image at its red|blue edge: each voxel's pieces are
    one colour (taps stay inside the piece's face and voxel)."""
    img = np.zeros((8, 64, 4), np.float32)
    img[:, :32] = (1, 0, 0, 1)
    img[:, 32:] = (0, 0, 1, 1)
    v = np.array([[0, 0, 0.5], [2, 0, 0.5], [2, 1, 0.5], [0, 1, 0.5]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uvs = v[f][..., :2] / [2.0, 1.0]
    mesh = Mesh(v, f, None, uvs, [Material("t", image=img)])
    sub = clip_mesh(mesh, Grid((0, 0, 0), 1.0, (2, 1, 1)), with_vertices=False)
    rgb, _ = texture_means(sub, np.arange(len(sub)), mesh, img)
    want = np.where((sub.voxel == 0)[:, None], [1.0, 0, 0], [0, 0, 1.0])
    np.testing.assert_allclose(rgb, want, atol=TEXTURE_MEAN_ABS_EDGE)


# -- the pyramid and the moments ---------------------------------------------------------------

def test_pyramid_levels_are_box_means_and_wrap():
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 1, (12, 20, 4)).astype(np.float32)  # not powers of two
    p = MipPyramid(img)
    assert (p.height[-1], p.width[-1]) == (1, 1)
    pre = img.astype(np.float64)
    pre[..., :3] *= pre[..., 3:]
    top = p.level(p.n_levels - 1)
    np.testing.assert_allclose(top[0, 0], pre.reshape(-1, 4).mean(0), rtol=1e-5)
    # level 1 of an even-sized image: 2x2 means
    l1 = p.level(1)
    np.testing.assert_allclose(l1, pre.reshape(6, 2, 10, 2, 4).mean((1, 3)), rtol=1e-5)
    # every level stored with its wrapped extra row and column (a tap's four texels)
    for k in range(p.n_levels):
        h, w = int(p.height[k]), int(p.width[k])
        b = int(p.base[k])
        stored = p.planes[:, b:b + (h + 1) * (w + 1)].T.reshape(h + 1, w + 1, 4)
        np.testing.assert_array_equal(stored, np.pad(p.level(k), ((0, 1), (0, 1), (0, 0)), mode="wrap"))
    # a tiny footprint is the bilinear lookup, repeating across the border
    uv = np.array([[1.0 - 0.25 / 20, 0.5], [-0.25 / 20, 0.5]])
    centre = np.column_stack([uv[:, 0] * 20, (1 - uv[:, 1]) * 12])
    got = p.footprint_mean(centre, np.zeros((2, 3)))
    want = bilinear(pre.astype(np.float32), uv)
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_second_moments_match_the_outlines():
    from core.samples import make_tree

    mesh = make_tree(seed=0, polygons=1500)
    sub = clip_mesh(mesh, Grid.from_bounds(*mesh.bounds(), 20), with_vertices=True)
    off, vb = sub.vertex_offsets, sub.vertex_bary
    counts = np.diff(off)
    # the polygons' own fan sums about their first vertex (independent of the clipper's)
    worst = 0.0
    for k in np.unique(counts):
        idx = np.flatnonzero(counts == k)
        p = vb[off[idx][:, None] + np.arange(k)][:, :, 1:]
        q = p - p[:, :1]
        u, v = q[:, 1:-1], q[:, 2:]
        cr = u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
        c = (cr[..., None] * (u + v)).sum(1) / (3 * cr.sum(1))[:, None]
        s = u + v
        m2 = (cr[..., None, None] * (u[..., :, None] * u[..., None, :] + v[..., :, None] * v[..., None, :]
                                     + s[..., :, None] * s[..., None, :])).sum(1) / (12 * cr.sum(1))[:, None, None]
        cov = m2 - c[:, :, None] * c[:, None, :]
        want = np.column_stack([cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]])
        np.testing.assert_allclose(sub.centroid_bary[idx, 1:], c + p[:, 0], atol=1e-10)
        # differences of moments below planes: absolute rounding ~1e-12 of the face's scale
        np.testing.assert_allclose(sub.second_b12[idx], want, rtol=1e-6, atol=1e-10)
        worst = max(worst, float(np.abs(sub.second_b12[idx] - want).max()))
    assert worst > 0  # (compared something)


# -- the lookup's bookkeeping ------------------------------------------------------------------

def test_lookup_does_not_depend_on_its_blocks(monkeypatch):
    """Pieces are looked up in blocks (in threads); a piece's result depends on itself only:
    bit-identical with blocks of 257 pieces and with one block."""
    import core.surfels as surfels

    mesh = _real("bush")
    sub = clip_mesh(mesh, Grid.from_bounds(*mesh.bounds(), 40), with_vertices=False)
    for mi, mat in enumerate(mesh.materials):
        if mat.image is None:
            continue
        sel = np.flatnonzero(mesh.material[sub.face] == mi)
        monkeypatch.setattr(surfels, "TEXTURE_BLOCK", 257)
        rgb_a, alpha_a = texture_means(sub, sel, mesh, mat.image)
        monkeypatch.setattr(surfels, "TEXTURE_BLOCK", len(sel) + 1)
        rgb_b, alpha_b = texture_means(sub, sel, mesh, mat.image)
        assert len(sel) > 2000
        np.testing.assert_array_equal(rgb_a, rgb_b)
        np.testing.assert_array_equal(alpha_a, alpha_b)


def test_rgb_image_is_its_opaque_rgba():
    """An RGB image looks up as the same image with alpha 1; neither reports an alpha (an
    opaque image scales no piece's area)."""
    img = stripes(period=16)
    v, f, uvs = cards(n=60)
    rgba = img.copy()
    rgba[..., 3] = 1.0
    out = []
    for image in (img[..., :3], rgba):
        mesh = Mesh(v, f, None, uvs, [Material("s", image=image)])
        sub = clip_mesh(mesh, Grid.from_bounds(*mesh.bounds(), 16), with_vertices=False)
        out.append(texture_means(sub, np.arange(len(sub)), mesh, image))
    assert out[0][1] is None and out[1][1] is None
    np.testing.assert_allclose(out[0][0], out[1][0], atol=1e-6)
    assert out[0][0].std(axis=0).max() > 0.1  # (stripes: a real lookup, not a constant)


def test_degenerate_uvs_read_one_texel_position():
    """A face whose corners share one UV: every piece reads the bilinear image there (of the
    premultiplied image: colour is the alpha-weighted mean)."""
    rng = np.random.default_rng(3)
    img = rng.uniform(0, 1, (16, 24, 4)).astype(np.float32)
    v = np.array([[0.1, 0.1, 0.5], [0.9, 0.2, 0.5], [0.4, 0.9, 0.5]])
    uv = np.array([0.37, 0.61])
    mesh = Mesh(v, np.array([[0, 1, 2]]), None, np.tile(uv, (1, 3, 1)), [Material("d", image=img)])
    sub = clip_mesh(mesh, Grid((0, 0, 0), 0.25, (4, 4, 4)), with_vertices=False)
    assert len(sub) > 4
    rgb, alpha = texture_means(sub, np.arange(len(sub)), mesh, img)
    pre = img.astype(np.float64)
    pre[..., :3] *= pre[..., 3:]
    want = bilinear(pre, uv[None])[0]
    np.testing.assert_allclose(alpha, want[3], atol=1e-5)
    np.testing.assert_allclose(rgb, np.broadcast_to(want[:3] / want[3], rgb.shape), atol=1e-5)


@pytest.mark.parametrize("shape", [(1, 1), (37, 100), (64, 64)])
def test_uvs_whole_tiles_away_read_as_inside(shape):
    """A repeating image reads the same under UVs shifted by whole tiles: the face table keeps
    corner 0 as float32 texels, so it is taken to the first tile in float64 first (10^4 tiles
    away it was off by ~1 % of the colour range, 10^5 tiles by ~10 %)."""
    from core.texture_lookup import MipPyramid, face_table, piece_means

    rng = np.random.default_rng(4)
    pyr = MipPyramid(rng.random(shape + (4,)).astype(np.float32))
    F = 300
    uvs = rng.random((F, 1, 2)) + rng.normal(scale=0.02, size=(F, 3, 2))
    mom = np.tile([1 / 3, 1 / 3, 1 / 6, 1 / 12, 1 / 6], (F, 1))
    face = np.arange(F)
    want = piece_means(pyr, face_table(uvs, None, pyr.size), face, mom)
    for tiles in ((1e4, -3e3), (-2e5, 1e5)):
        got = piece_means(pyr, face_table(uvs + np.array(tiles), None, pyr.size), face, mom)
        np.testing.assert_allclose(got[0], want[0], atol=1e-4)
        np.testing.assert_allclose(got[1], want[1], atol=1e-4)
