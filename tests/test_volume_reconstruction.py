"""What Cycles' stochastic trilinear lookups make of the Directional Volume's grids, against
exact predictions (tiny Cycles CPU renders, 64^2, 16 spp): a layer of isolated dense voxels
covers what the trilinear tent of each voxel predicts (far more than the voxel's own box, the
ray marcher's), the derived file's supersampling (core.directional_vdb.reconstruct) brings it
to its own, smaller prediction, and the colour's dilation removes the darkening of
independent picks beside empty space."""
import importlib

import numpy as np
import pytest

from core import directional_vdb as D, sggx, side_color, vdb as V
from core.grid import Grid

bpy = pytest.importorskip("bpy")

#: The layer: 8 x 8 voxels of edge H, three voxels apart (their tents never meet), one thick.
H, STEP, N = 0.1, 3, 8
#: Flakes' projected density per voxel length seen from above (sigma = RHO |w_z|).
RHO = 3.0
ALBEDO = (0.8, 0.2, 0.1)


@pytest.fixture
def volume(extension):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield importlib.import_module(extension.__name__ + ".aniso3dtex_addon.volume")
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _layer(path, k=None):
    """Write the layer as it is (k None) or through ``reconstruct`` with supersampling k."""
    g = Grid((-N * STEP * H / 2, -N * STEP * H / 2, -H / 2), H, (N * STEP, N * STEP, 1))
    ij = np.stack(np.meshgrid(np.arange(N) * STEP + 1, np.arange(N) * STEP + 1, indexing="ij"),
                  axis=-1).reshape(-1, 2)
    vox = np.sort(g.ravel(np.concatenate([ij, np.zeros((len(ij), 1), int)], axis=1)))
    n = len(vox)
    s = np.zeros((n, 6))
    s[:, 2] = RHO ** 2
    extra = {**{name: s[:, j] for j, name in enumerate(sggx.GRIDS)},
             **{name: np.zeros(n) for name in side_color.GRIDS}}
    args = (g, vox, np.full(n, RHO), np.tile(ALBEDO, (n, 1)), extra)
    if k is None:
        V.write_vdb(path, *args[:2], density=args[2], color=args[3], metadata={}, pair_id="layer",
                    extra=extra)
    else:
        fg, fv, d, c, idx, ex = D.reconstruct(*args, k)
        V.write_vdb(path, fg, fv, density=d, color=c, index=idx, metadata={}, pair_id="layer",
                    extra=ex)


def _profile(x, k):
    """Cycles' expected weight of one voxel (edge 1, centred at 0) at x, for a voxel held as k
    sub-voxels: the piecewise-linear interpolant of its k sub-voxel centres (1) and the
    centres beside them (0)."""
    c = -0.5 + (np.arange(k) + 0.5) / k
    return np.interp(x, np.r_[c[0] - 1 / k, c, c[-1] + 1 / k], np.r_[0, np.ones(k), 0])


def _predict(k, dilated):
    """(covered area, scattered radiance over albedo x phase x E) of one voxel in voxel units^2,
    seen and lit straight from above (direct light only): extinction RHO t(x) t(y) t(z); the
    scattering RHO t t t times the colour's chance of reading the voxel, 1 when dilated and
    t t t when the colour is picked independently beside empty space."""
    x = np.linspace(-1.2, 1.2, 241)
    dx = x[1] - x[0]
    t = _profile(x, k)
    txy = np.outer(t, t)[..., None]
    sig = RHO * txy * t[None, None, :]  # (x, y, z), z upward
    scat = sig if dilated else sig * txy * t[None, None, :]
    tau_above = np.cumsum(sig[..., ::-1], axis=2)[..., ::-1] * dx  # depth from z to the top
    cover = (1 - np.exp(-sig.sum(axis=2) * dx)).sum() * dx * dx
    radiance = (scat * np.exp(-2 * tau_above)).sum() * dx ** 3
    return cover, radiance


def _render(tmp_path, name):
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.cycles.samples = 16
    sc.cycles.use_adaptive_sampling = False
    sc.cycles.use_denoising = False
    sc.cycles.max_bounces = 0
    sc.render.resolution_x = sc.render.resolution_y = 64
    sc.render.resolution_percentage = 100
    sc.render.film_transparent = True
    sc.render.image_settings.file_format = "OPEN_EXR"
    if sc.camera is None:
        cam = bpy.data.cameras.new("cam")
        cam.type, cam.ortho_scale = "ORTHO", 3.0
        co = bpy.data.objects.new("cam", cam)
        sc.collection.objects.link(co)
        co.location = (0, 0, 4)  # looking straight down
        sc.camera = co
        sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
        sun.data.energy, sun.data.angle = 1.0, 0.0  # shining straight down
        sc.collection.objects.link(sun)
    sc.render.filepath = str(tmp_path / f"{name}.exr")
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(sc.render.filepath)
    px = np.empty(64 * 64 * 4, np.float32)
    img.pixels.foreach_get(px)
    px = px.reshape(64, 64, 4)
    area = (3.0 / 64) ** 2 / (H * H) / (N * N)  # one pixel in voxel units^2, per voxel
    return px[..., 3].sum() * area, px[..., 0].sum() * area


def _show(volume, tmp_path, name, k):
    _layer(str(tmp_path / f"{name}.vdb"), k)
    obj = volume.volume_from_vdb(str(tmp_path / f"{name}.vdb"), name=name, material="DIRECTIONAL")
    return obj


def test_trilinear_lookups_spread_isolated_voxels_and_supersampling_narrows_them(volume, tmp_path):
    box = 1 - np.exp(-RHO)  # the ray marcher's covered area per voxel (its box)
    obj = _show(volume, tmp_path, "plain", None)
    plain, _ = _render(tmp_path, "plain")
    # Cycles spreads each voxel: 1.63x the box at RHO = 3 (measured 1.55 against 0.95); the
    # full trilinear tent predicts 1.75 (its thinnest tails are not all rendered)
    assert plain > 1.5 * box, (plain, box)
    assert plain == pytest.approx(_predict(1, dilated=False)[0], rel=0.15)
    obj.hide_render = True
    _show(volume, tmp_path, "k2", 2)
    k2, _ = _render(tmp_path, "k2")
    # held as 2^3 voxels of half the edge, the blend spans a quarter voxel: as predicted
    # (measured 1.30 against 1.36), the excess over the box more than halved
    assert k2 == pytest.approx(_predict(2, dilated=True)[0], rel=0.06), k2
    assert k2 - box < 0.6 * (plain - box), (k2, plain, box)


def test_the_colours_dilation_removes_the_darkening_of_independent_picks(volume, tmp_path):
    rows = {}
    for name, k in (("plain", None), ("dilated", 1), ("k2", 2)):
        obj = _show(volume, tmp_path, name, k)
        rows[name] = _render(tmp_path, name)  # (covered area, red)
        obj.hide_render = True
    (c_plain, r_plain), (c_dil, r_dil), (c_k2, r_k2) = rows["plain"], rows["dilated"], rows["k2"]
    assert c_dil == pytest.approx(c_plain, rel=0.06)  # the dilation leaves the extinction alone
    # the colour read empty beside empty space made most of the layer an absorber: dilated,
    # 3.6x the light (measured; the independent-pick model predicts 4.8x)
    assert r_dil > 3.0 * r_plain, (r_dil, r_plain)
    # dilated, the light per covered area follows the exact model from one supersampling to
    # the next (measured 1.107 against 1.12)
    p1, p2 = _predict(1, dilated=True), _predict(2, dilated=True)
    expected = (p1[1] / p1[0]) / (p2[1] / p2[0])
    assert (r_dil / c_dil) / (r_k2 / c_k2) == pytest.approx(expected, rel=0.05), rows
