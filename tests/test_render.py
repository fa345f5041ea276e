"""The volume ray marcher: radiometry pinned against core.shading, traversal, lights, edge cases."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from core.bake import bake
from core.errors import InputError
from core.grid import Grid
from core.images import load_exr, save_image
from core.mesh import Material, Mesh
from core.render import _march, _Walk, light_transmittance, render
from core.samples import make_flakes
from core.scene import load_scene

E_SUN = 3.0


def square(side, z, centre=(0.5, 0.5), kd=(1.0, 1.0, 1.0), two_sided=False):
    a = side / 2
    cx, cy = centre
    v = np.array([[cx - a, cy - a, z], [cx + a, cy - a, z], [cx + a, cy + a, z], [cx - a, cy + a, z]])
    return Mesh(v, np.array([[0, 1, 2], [0, 2, 3]]), None, None,
                [Material("white", kd=kd, two_sided=two_sided)])


def top_down(centre_xy, scale, res=32, z=10.0, lights=None, world=(0, 0, 0)):
    return {"camera": {"type": "orthographic", "location": [*centre_xy, z],
                       "look_at": [*centre_xy, 0.0], "up": [0, 1, 0], "ortho_scale": scale,
                       "resolution": [res, res]},
            "lights": lights if lights is not None else
            [{"type": "sun", "direction": [0, 0, 1], "strength": E_SUN}],
            "world": list(world)}


def test_single_facet_thin_limit():
    """One one-sided white facet of relative area S in one voxel, lit and seen along its normal:
    the footprint-averaged radiance is coverage x Kd E / pi and alpha the projected area."""
    side = 0.1
    S = side * side
    tex = bake(square(side, 0.5), Grid((0, 0, 0), 1.0, (1, 1, 1)), kind="improved", points=None, model="plain").texture
    img = render(tex, top_down((0.5, 0.5), 1.0))  # the image is exactly the voxel's footprint
    rgb, alpha = img[..., :3].mean(axis=(0, 1)), float(img[..., 3].mean())
    thin = S * E_SUN / math.pi
    assert rgb == pytest.approx([thin] * 3, rel=0.025)
    assert alpha == pytest.approx(S, rel=0.01)
    # exactly the exp model: light through half the voxel, L = j/rho (1 - e^-rho) over l = 1
    exact = E_SUN / math.pi * math.exp(-S / 2) * (1 - math.exp(-S))
    assert rgb == pytest.approx([exact] * 3, rel=1e-4)
    assert alpha == pytest.approx(1 - math.exp(-S), rel=1e-4)
    # seen from behind a one-sided facet is invisible; two-sided shows the same from either side
    below = top_down((0.5, 0.5), 1.0, z=-10.0)
    assert render(tex, below)[..., 3].max() == 0.0


def flake_layer(nx=4, nz=10, per_voxel=30, e_rel=0.1, h=0.1, seed=1):
    box = (nx * h, nx * h, nz * h)
    mesh = make_flakes(nx * nx * nz * per_voxel, orientation="horizontal", seed=seed,
                       box=box, edge=e_rel * h)
    grid = Grid((-box[0] / 2, -box[1] / 2, -box[2] / 2), h, (nx, nx, nz))
    return bake(mesh, grid, kind="improved", points=24, model="plain").texture


@pytest.fixture(scope="module")
def layer():
    return flake_layer()


def test_thick_layer_matches_exp_model(layer):
    """Horizontal random flakes lit and seen from above: with extinction sigma per voxel both
    ways, L = int_0^D sigma (Kd E/pi) e^{-2 sigma t} dt = Kd E/(2 pi) (1 - e^{-2 sigma D})."""
    tex = layer
    nx, _, nz = tex.grid.dims
    img = render(tex, top_down((0.0, 0.0), nx * tex.grid.h, res=8 * nx))
    L = float(img[..., 0].mean())
    ijk = tex.grid.unravel(tex.voxels)
    sigma = np.zeros(tex.grid.dims)
    sigma[tuple(ijk.T)] = tex.density_at(np.tile([0.0, 0.0, 1.0], (tex.n_voxels, 1)))
    s_mean = float(sigma.mean())
    assert 0.2 < s_mean < 0.4  # the set-up: ~0.3 per voxel, 2 sigma D ~ 6
    kd = 0.8
    analytic = kd * E_SUN / (2 * math.pi) * (1 - math.exp(-2 * s_mean * nz))
    assert L == pytest.approx(analytic, rel=0.05)
    # and exactly the voxel-discretised sum, column by column (pins the marcher's formula)
    above = np.cumsum(sigma[:, :, ::-1], axis=2)[:, :, ::-1] - sigma  # depth above each voxel
    t_light = np.exp(-(above + sigma / 2))
    t_eye = np.exp(-above)
    col = (t_eye * kd * E_SUN / math.pi * t_light * (1 - np.exp(-sigma))).sum(axis=2)
    assert L == pytest.approx(float(col.mean()), rel=2e-4)
    alpha = 1 - np.exp(-sigma.sum(axis=2))
    assert float(img[..., 3].mean()) == pytest.approx(float(alpha.mean()), rel=2e-4)


def test_light_transmittance_shadows_lower_voxels(layer):
    tex = layer
    sun = load_scene(top_down((0, 0), 1.0)).lights[0]
    T = light_transmittance(tex, sun)
    k = tex.grid.unravel(tex.voxels)[:, 2]
    per_layer = np.array([T[k == z].mean() for z in range(tex.grid.dims[2])])
    assert np.all(np.diff(per_layer) > 0)  # higher layers get more light
    assert per_layer[0] < 0.1 * per_layer[-1]
    assert per_layer[-1] < 1.0
    # lit from below instead: the order flips
    below = load_scene(top_down((0, 0), 1.0, lights=[{"type": "sun", "direction": [0, 0, -1],
                                                       "strength": 1.0}])).lights[0]
    Tb = light_transmittance(tex, below)
    assert Tb[k == 0].mean() > Tb[k == tex.grid.dims[2] - 1].mean()


def test_point_light_far_matches_sun(layer):
    d = 200.0
    power = E_SUN * 4 * math.pi * d * d  # Cycles: E = P / (4 pi d^2)
    sun_img = render(layer, top_down((0, 0), 0.4, res=16))
    pt = top_down((0, 0), 0.4, res=16, lights=[{"type": "point", "location": [0, 0, d], "power": power}])
    pt_img = render(layer, pt)
    assert pt_img[..., :3].mean() == pytest.approx(sun_img[..., :3].mean(), rel=0.01)


def test_dda_optical_depth_exact():
    """Random rays through a random dense grid: the DDA's sum of sigma * segment equals the
    line integral (fine midpoint quadrature)."""
    rng = np.random.default_rng(3)
    dims = np.array([5, 4, 6])
    sig = rng.uniform(0.0, 0.5, dims)
    pad = dims + 2
    table = np.zeros((int(np.prod(pad)), 4), np.float32)
    lin = ((np.indices(dims).reshape(3, -1).T + 1) * np.array([pad[1] * pad[2], pad[2], 1])).sum(1)
    table[lin, 0] = sig.ravel()
    n = 64
    p = rng.uniform(0, 1, (n, 3)) * dims
    d = rng.normal(size=(n, 3))
    d[:8, 1:] = 0.0  # axis-aligned rays too
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    with np.errstate(divide="ignore"):
        tb = np.where(d > 0, (dims - p) / d, np.where(d < 0, -p / d, np.inf)).min(axis=1)
    _, T = _march(table, p, d, tb, dims)
    m = 20000
    ts = (np.arange(m) + 0.5) / m
    for r in range(n):
        pts = p[r] + d[r] * (ts * tb[r])[:, None]
        idx = np.clip(np.floor(pts).astype(int), 0, dims - 1)
        tau = sig[tuple(idx.T)].sum() * tb[r] / m
        assert -math.log(T[r]) == pytest.approx(tau, rel=2e-3, abs=1e-4)


@pytest.fixture(scope="module")
def random_flakes():
    mesh = make_flakes(3000, orientation="random", seed=2)
    return mesh, Grid.from_bounds(*mesh.bounds(), 8)


def persp(location, look_at, res=24, world=(0, 0, 0)):
    return {"camera": {"type": "perspective", "location": list(location), "look_at": list(look_at),
                       "up": [0, 0, 1], "fov_y_deg": 50.0, "resolution": [res, res]},
            "lights": [{"type": "sun", "direction": [0.3, -0.4, 0.8], "strength": 3.0},
                       {"type": "point", "location": [1, -1, 2], "power": 300.0}],
            "world": list(world)}


@pytest.mark.parametrize("kind", ["isotropic", "basic", "improved"])
def test_all_types_render(random_flakes, kind):
    mesh, grid = random_flakes
    tex = bake(mesh, grid, kind=kind, points=24, model="plain").texture
    img = render(tex, persp([0, -2.5, 0.5], [0, 0, 0]))
    assert img.shape == (24, 24, 4) and img.dtype == np.float32
    assert np.all(np.isfinite(img))
    assert 0.0 < img[..., 3].max() <= 1.0 and img[..., 3].min() >= 0.0
    assert img[..., :3].max() > 0.0
    assert np.all(img[..., :3] >= 0)


def test_camera_inside_and_looking_away(random_flakes):
    mesh, grid = random_flakes
    tex = bake(mesh, grid, kind="improved", points=24, model="plain").texture
    inside = render(tex, persp([0.05, 0.02, 0.01], [0, 1, 0]))
    assert np.all(np.isfinite(inside)) and inside[..., 3].max() > 0
    world = (0.1, 0.2, 0.3)
    away = render(tex, persp([0, -3, 0], [0, -4, 0], world=world))
    assert away[..., 3].max() == 0.0
    assert np.allclose(away[..., :3], world)
    # the background shows through partial coverage (world x T), and the world also lights
    # the flakes (ambient), so rgb >= L_black + world (1 - alpha); alpha does not change
    front = render(tex, persp([0, -2.5, 0.5], [0, 0, 0], world=world))
    black = render(tex, persp([0, -2.5, 0.5], [0, 0, 0]))
    assert np.array_equal(front[..., 3], black[..., 3])
    through = black[..., :3] + np.asarray(world) * (1 - black[..., 3:])
    assert np.all(front[..., :3] >= through - 1e-6)
    assert front[..., :3].max() > through.max()


def test_samples_jitter_deterministic(random_flakes):
    mesh, grid = random_flakes
    tex = bake(mesh, grid, kind="isotropic", model="plain").texture
    a = render(tex, persp([0, -2.5, 0.5], [0, 0, 0], res=16), samples=4)
    b = render(tex, persp([0, -2.5, 0.5], [0, 0, 0], res=16), samples=4)
    one = render(tex, persp([0, -2.5, 0.5], [0, 0, 0], res=16))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, one)
    assert a[..., 3].mean() == pytest.approx(one[..., 3].mean(), rel=0.1)
    with pytest.raises(InputError, match="samples"):
        render(tex, persp([0, -2.5, 0.5], [0, 0, 0]), samples=0)
    with pytest.raises(InputError, match="lights\\[0\\].type"):
        bad = persp([0, -2.5, 0.5], [0, 0, 0])
        bad["lights"][0]["type"] = "spot"
        render(tex, bad)


def test_gamma_scales_extinction():
    tex = bake(square(0.1, 0.5), Grid((0, 0, 0), 1.0, (1, 1, 1)), kind="improved", model="plain").texture
    a2 = render(tex, top_down((0.5, 0.5), 1.0), gamma=2.0)[..., 3].mean()
    assert a2 == pytest.approx(1 - math.exp(-0.02), rel=1e-4)
    assert render(tex, top_down((0.5, 0.5), 1.0), gamma=0.0)[..., 3].max() == 0.0


def test_walk_visits_voxels_in_order():
    w = _Walk(np.array([[0.5, 0.5, 0.5]]), np.array([[1.0, 0.0, 0.0]]), np.array([2.5]), (3, 1, 1))
    seen = []
    while not w.done()[0]:
        lin, seg = w.step()
        seen.append((int(lin[0]), float(seg[0])))
    strides = (3 * 3, 3, 1)
    assert [s for _, s in seen] == [0.5, 1.0, 1.0]
    assert [l for l, _ in seen] == [((i + 1) * strides[0] + strides[1] + strides[2]) for i in range(3)]


def test_save_image_formats(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.random((5, 7, 4)).astype(np.float32)
    img[..., :3] *= img[..., 3:]
    save_image(tmp_path / "a.npy", img)
    assert np.array_equal(np.load(tmp_path / "a.npy"), img)
    save_image(tmp_path / "a.exr", img)
    assert np.array_equal(load_exr(tmp_path / "a.exr"), img)
    save_image(tmp_path / "a.png", img)
    from PIL import Image

    png = np.asarray(Image.open(tmp_path / "a.png"))
    assert png.shape == (5, 7, 4) and png.dtype == np.uint8
    assert np.abs(png[..., 3] / 255.0 - img[..., 3]).max() <= 0.5 / 255 + 1e-6
    with pytest.raises(InputError, match="unknown image type"):
        save_image(tmp_path / "a.jpg", img)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.exr", "a.npy", "a.png"]  # no temp files


def test_cli_render(tmp_path, capsys, random_flakes):
    from core import cli
    from core.store import save

    mesh, grid = random_flakes
    save(str(tmp_path / "fl"), bake(mesh, grid, kind="improved", model="plain").texture)
    (tmp_path / "scene.json").write_text(json.dumps(persp([0, -2.5, 0.5], [0, 0, 0], res=16)))
    out = tmp_path / "img.npy"
    rc = cli.main(["render", str(tmp_path / "fl"), "--scene", str(tmp_path / "scene.json"),
                   "--out", str(out), "--samples", "2", "--json"])
    assert rc == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["rays"] == 16 * 16 * 2 and stats["samples"] == 2 and stats["seconds"] > 0
    assert np.load(out).shape == (16, 16, 4)
    bad = persp([0, -2.5, 0.5], [0, 0, 0])
    bad["camera"]["resolution"] = [0, 16]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    rc = cli.main(["render", str(tmp_path / "fl"), "--scene", str(tmp_path / "bad.json"), "--out", str(out)])
    assert rc == 2
    assert "camera.resolution[0]" in capsys.readouterr().err


# -- the hot-spot (eye/shadow correlation) correction ----------------------------------------

def test_hotspot_at_the_opposition_is_the_unshadowed_surface(layer):
    """Light from behind the eye (theta = 0): eye and shadow paths coincide, so a point that is
    seen is lit. With the correction each column shows Kd E / pi times its coverage exactly
    (the telescoping sum of t_eye (1 - e^-sigma)); without it, about half (exp model)."""
    tex = layer
    nx = tex.grid.dims[0]
    scene = top_down((0.0, 0.0), nx * tex.grid.h, res=8 * nx)
    img = render(tex, scene, hotspot=0.01)
    alpha = img[..., 3]
    np.testing.assert_allclose(img[..., 0], 0.8 * E_SUN / math.pi * alpha, rtol=2e-4, atol=1e-6)
    plain = render(tex, scene)
    assert float(plain[..., 0].mean()) < 0.6 * float(img[..., 0].mean())
    np.testing.assert_array_equal(plain[..., 3], alpha)  # coverage is untouched


def test_hotspot_vanishes_for_small_facets_and_is_bounded(layer):
    """Away from the opposition the shared depth scales with the facet size: tiny facets give
    the plain render; large ones brighten it, never beyond the shadows-off image."""
    tex = layer
    nx = tex.grid.dims[0]
    sun = [{"type": "sun", "direction": [0.6, 0.0, 0.8], "strength": E_SUN}]
    scene = top_down((0.0, 0.0), nx * tex.grid.h, res=4 * nx, lights=sun)
    plain = render(tex, scene)
    tiny = render(tex, scene, hotspot=1e-6)
    np.testing.assert_allclose(tiny, plain, rtol=1e-4, atol=1e-7)
    big = render(tex, scene, hotspot=0.05)
    huge = render(tex, scene, hotspot=1e6)
    import core.render as cr

    orig = cr.light_transmittance
    try:
        cr.light_transmittance = lambda texture, *a, **k: np.ones(texture.n_voxels)
        unshadowed = render(tex, scene)
    finally:
        cr.light_transmittance = orig
    means = [float(x[..., :3].mean()) for x in (plain, big, huge, unshadowed)]
    assert means[0] < means[1] < means[2] <= means[3] * (1 + 1e-5), means


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_hotspot_rejects_bad_sizes(layer, bad):
    with pytest.raises(InputError, match="hotspot"):
        render(layer, top_down((0.0, 0.0), 0.4, res=4), hotspot=bad)


def test_cli_render_hotspot(tmp_path, capsys, random_flakes):
    from core import cli
    from core.store import save

    mesh, grid = random_flakes
    save(str(tmp_path / "fl"), bake(mesh, grid, kind="improved", model="plain").texture)
    (tmp_path / "scene.json").write_text(json.dumps(persp([0, -2.5, 0.5], [0, 0, 0], res=12)))
    args = ["render", str(tmp_path / "fl"), "--scene", str(tmp_path / "scene.json"),
            "--out", str(tmp_path / "img.npy")]
    assert cli.main(args + ["--hotspot", "0.02"]) == 0
    assert cli.main(args + ["--hotspot", "big"]) == 2
    assert "--hotspot must be a size" in capsys.readouterr().err


def test_facet_size_of_a_leaf_quad():
    """Mesh.facet_size: sqrt(2 A) area-weighted, i.e. sqrt(area) for a quad of two triangles."""
    m = square(0.1, 0.5)
    assert m.facet_size() == pytest.approx(0.1)


def test_light_walk_through_exact_corners():
    """Suns along exact diagonals make rays leave through voxel corners (three-way ties): they
    used to step one voxel past the padded border and index past the array (IndexError at 33^3).
    Now they read the zero border, and T is continuous in the direction."""
    from core.directions import direction_set
    from core.scene import Light

    mesh = make_flakes(3000, "random", seed=33)
    tex = bake(mesh, Grid.from_bounds(*mesh.bounds(), 33), model="plain").texture
    for d in direction_set(14)[6:]:  # the eight diagonals
        T = light_transmittance(tex, Light("sun", direction=tuple(d), strength=1.0))
        d2 = d + 1e-5
        T2 = light_transmittance(tex, Light("sun", direction=tuple(d2 / np.linalg.norm(d2)),
                                            strength=1.0))
        assert np.all((T > 0) & (T <= 1))
        assert np.max(np.abs(T - T2)) < 1e-3


def test_world_occlusion_open_space_and_under_a_roof():
    """A lone wall baked with sheets sees the whole sky (occlusion factor 1, its own sheet not
    counted); the same wall under an opaque stack of flakes loses the upper hemisphere."""
    from core.render import _Frame, world_occlusion
    from core.directions import direction_set

    wall = square(1.0, 0.5, two_sided=True)
    grid = Grid((0.0, 0.0, 0.0), 1.0, (1, 1, 1))
    up = np.array([[0.0, 0.0, 1.0]])
    alone = bake(wall, grid, kind="improved", sheets=True, model="plain").texture
    f = world_occlusion(alone, up, direction_set(14))
    assert f == pytest.approx([1.0], abs=1e-12)
    plain = bake(wall, grid, kind="improved", model="plain").texture
    assert world_occlusion(plain, up, direction_set(14))[0] < 0.8  # shadowed by itself
    # a roof: ten opaque layers, 9 voxels wide, above a wall in the middle voxel
    from core.mesh import Mesh

    floor = square(1.0, 0.5, centre=(4.5, 4.5), two_sided=True)
    layers = [square(9.0, 1.5 + z, centre=(4.5, 4.5), two_sided=True) for z in range(10)]
    parts = [floor] + layers
    v = np.concatenate([m.vertices for m in parts])
    faces = np.concatenate([m.faces + 4 * i for i, m in enumerate(parts)])
    roofed = Mesh(v, faces, None, None, wall.materials)
    tex = bake(roofed, Grid((0.0, 0.0, 0.0), 1.0, (9, 9, 11)), kind="improved", sheets=True, model="plain").texture
    view = np.tile(up, (tex.n_voxels, 1))
    occ = world_occlusion(tex, view, direction_set(14))
    ijk = tex.grid.unravel(tex.voxels)
    under = np.flatnonzero((ijk[:, 2] == 0))[0]
    top = np.flatnonzero((ijk[:, 2] == 10) & (ijk[:, 0] == 4) & (ijk[:, 1] == 4))[0]
    assert occ[under] < 0.1 and occ[top] > 0.9


@pytest.mark.parametrize("bad", [3, -1, 5000, 2.5, True])
def test_world_occlusion_rejects_bad_counts(bad):
    tex = bake(square(0.5, 0.5), Grid((0, 0, 0), 1.0, (1, 1, 1)), kind="improved", model="plain").texture
    with pytest.raises(InputError, match="occlusion"):
        render(tex, top_down((0.5, 0.5), 1.0, world=(0.1, 0.1, 0.1)), occlusion=bad)


@pytest.mark.parametrize("bad", [None, float("nan"), float("inf"), "3"])
def test_render_counts_reject_non_numbers(bad):
    tex = bake(square(0.5, 0.5), Grid((0, 0, 0), 1.0, (1, 1, 1)), kind="improved", model="plain").texture
    scene = top_down((0.5, 0.5), 1.0, world=(0.1, 0.1, 0.1))
    for kw in ("occlusion", "samples", "chunk"):
        with pytest.raises(InputError, match=kw):
            render(tex, scene, **{kw: bad})


def test_world_occlusion_weighs_diffuse_light_only():
    """The factor scales the diffuse world term, so a shiny facet's factor must not follow its
    specular lobe (a review found 0.995 / 0.037 from the two sides with ks = 1, n = 200)."""
    from core.directions import direction_set
    from core.mesh import Mesh
    from core.render import world_occlusion

    def floor_and_wall(ks, n):
        floor = square(1.0, 0.5, centre=(1.5, 0.5))
        wall_v = np.array([[1.0, 0, 0], [1.0, 1, 0], [1.0, 1, 3], [1.0, 0, 3]], float)
        v = np.concatenate([floor.vertices, wall_v, wall_v + [0.01, 0, 0]])
        f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [8, 10, 9], [8, 11, 10]])
        mats = [Material("m", kd=(1, 1, 1), ks=ks, n=n, two_sided=False)]
        return Mesh(v, f, None, None, mats)

    grid = Grid((0.0, 0.0, 0.0), 1.0, (3, 1, 3))
    factors = []
    for ks, n in ((0.0, 1.0), (1.0, 200.0)):
        tex = bake(floor_and_wall(ks, n), grid, kind="improved", model="plain").texture
        k = np.flatnonzero(tex.voxels == tex.grid.ravel(np.array([[1, 0, 0]])))[0]
        for view in ([0.6, 0.0, 0.8], [-0.6, 0.0, 0.8]):
            v = np.tile(np.asarray(view) / np.linalg.norm(view), (tex.n_voxels, 1))
            factors.append(world_occlusion(tex, v, direction_set(26))[k])
    np.testing.assert_allclose(factors, factors[0], rtol=1e-9)
    assert factors[0] < 0.95  # the wall does shadow part of the sky


def test_transmittance_cache_skips_the_light_walks(monkeypatch):
    """A cache kept between renders of one texture: the same image, and the second render from
    a new viewpoint walks no light (light and world directions are view-independent)."""
    import core.render as R

    mesh = make_flakes(2000, "random", seed=5)
    tex = bake(mesh, Grid.from_bounds(*mesh.bounds(), 12), model="plain").texture
    scene = persp([0.3, -3, 0.5], [0, 0, 0], world=(0.2, 0.2, 0.2))
    other = persp([-2, -2, 1], [0, 0, 0], world=(0.2, 0.2, 0.2))
    cache = {}
    plain = render(tex, scene, occlusion=14)
    first = render(tex, scene, occlusion=14, cache=cache)
    np.testing.assert_array_equal(first, plain)
    assert len(cache) == 16  # the sun, the point light and 14 world directions
    walks = []
    real = R.light_transmittance
    monkeypatch.setattr(R, "light_transmittance", lambda *a, **k: walks.append(1) or real(*a, **k))
    again = render(tex, other, occlusion=14, cache=cache)
    assert walks == []
    np.testing.assert_array_equal(again, render(tex, other, occlusion=14))
    # another gamma is another entry per light
    walks.clear()
    render(tex, other, gamma=2.0, cache=cache)
    assert len(walks) == 2 and len(cache) == 18


# -- the default model: core.correlation --------------------------------------------------------

def _cross(h=1.0):
    """Two two-sided unit squares in one unit voxel: z = 0.5 and, crossing it, x = 0.5 (two
    sheets: they share no edge)."""
    a = square(1.0, 0.5, two_sided=True)
    v = np.array([[0.5, 0, 0], [0.5, 1, 0], [0.5, 1, 1], [0.5, 0, 1]], float)
    return Mesh(np.vstack([a.vertices, v]), np.vstack([a.faces, a.faces + 4]), None, None,
                a.materials)


def test_correlation_of_sheets_is_their_boolean_coverage():
    """omega = -ln T / nbar per direction pair, T the product over sheets of (1 - coverage):
    a voxel-filling wall seen along its normal lets T_SHEET_MIN through (omega = -ln of it,
    where exp(-1) would let 37 % through), edge-on it is empty (omega 1); two crossing walls
    along a diagonal: each covers |N.d| / A of the cube's projected area A = sqrt(3)."""
    from core.correlation import T_SHEET_MIN, pair_directions

    grid = Grid((0, 0, 0), 1.0, (1, 1, 1))
    wall = bake(square(1.0, 0.5, two_sided=True), grid).texture.correlation
    assert wall.omega[0, 2] == pytest.approx(-np.log(T_SHEET_MIN), rel=0.01)  # along z
    assert wall.omega[0, 0] == pytest.approx(1.0) and wall.omega[0, 1] == pytest.approx(1.0)
    assert wall.phi[0] == pytest.approx(1.0) and wall.size[0] == pytest.approx(1.0)
    cross = bake(_cross(), grid).texture.correlation
    d = pair_directions()[3]  # (1, 1, 1) / sqrt(3)
    A = np.abs(d).sum()
    u = abs(d[2]) / A  # each wall: projected area |N.d| over the cube's A
    nbar = 2 * u
    assert cross.omega[0, 3] == pytest.approx(-2 * np.log1p(-u) / nbar, rel=0.02)
    assert cross.phi[0] == pytest.approx(0.5)


def test_correlated_wall_is_opaque_and_lit_by_itself_unshadowed():
    """A white wall filling its voxel, seen and lit along its normal: the plain model gives
    alpha 1 - e^-1 and light e^-1/2; the default model covers it (1 - T_SHEET_MIN along the
    exact pair direction, 0.99 as interpolated) and lights it by its front-most share (~1:
    its own sheet does not shadow it); seen from the light's side (the opposition) the light
    path is the eye path, so the shared depth (core.render.shared_light_depth) undoes that
    share: every facet seen is lit, radiance alpha E / pi."""
    grid = Grid((0, 0, 0), 1.0, (1, 1, 1))
    scene = top_down((0.5, 0.5), 1.0)
    plain = render(bake(square(1.0, 0.5), grid, model="plain").texture, scene)
    tex = bake(square(1.0, 0.5), grid).texture
    corr = render(tex, scene)
    a_p, a_c = float(plain[..., 3].mean()), float(corr[..., 3].mean())
    assert a_p == pytest.approx(1 - math.exp(-1), rel=1e-3)
    # omega toward the view is interpolated over the pairs (4.6 here, 5.5 exactly along z)
    omega = float(tex.correlation.interpolate(np.array([[0.0, 0.0, 1.0]]))[0])
    assert a_c == pytest.approx(1 - math.exp(-omega), abs=1e-3) and a_c > 0.985
    assert float(plain[..., 0].mean()) == pytest.approx(a_p * E_SUN / math.pi * math.exp(-0.5), rel=1e-3)
    # lit by the front-most share (1 - e^-omega) / nbar, nbar = 1: the same 1 - e^-omega ...
    from core.render import light_transmittance

    T = light_transmittance(tex, load_scene(scene).lights[0])
    assert T[0] == pytest.approx(a_c, rel=1e-3) and T[0] < 0.995
    # ... which the eye path shares whole at the opposition
    assert float(corr[..., 0].mean()) == pytest.approx(a_c * E_SUN / math.pi, rel=1e-3)


def test_own_light_depth_is_the_poisson_mean_and_zero_for_one_sheet():
    """omega 1: the mean over a slab of depth nbar of exp(-depth), (1 - e^-nbar) / nbar; one
    sheet (T = 1 - nbar, omega = -ln(1 - nbar) / nbar): 0."""
    from core.render import own_light_depth

    L = np.array([[0.0, 0.0, 1.0]] * 3)
    rho = np.array([0.2, 1.0, 3.0])
    got = own_light_depth(rho, np.ones(3), L)
    np.testing.assert_allclose(np.exp(-got), -np.expm1(-rho) / rho, rtol=1e-12)
    u = np.array([0.1, 0.5, 0.9])
    np.testing.assert_allclose(own_light_depth(u, -np.log1p(-u) / u, L), 0.0, atol=1e-12)


def test_poisson_flakes_keep_the_exp_model():
    """Tiny random flakes are the exp model's independent scatterers: omega ~ 1 in every
    direction (the Boolean product of many small coverages is exp(-sum)), and the default
    render differs from the plain one by under 1 % (16 jittered samples a pixel: with the
    occupied boxes, core.subvoxel, the grid's outer voxels end sharply, which pixel centres
    alias by 2 %)."""
    mesh = make_flakes(20000, "random", seed=4, edge=0.004)
    grid = Grid.from_bounds(*mesh.bounds(), 12)
    scene = {"camera": {"type": "orthographic", "location": [0, 0, 3], "look_at": [0, 0, 0],
                        "up": [0, 1, 0], "ortho_scale": 1.2, "resolution": [32, 32]},
             "lights": [{"type": "sun", "direction": [0.3, -0.5, 0.8], "strength": 3.0}],
             "world": [0, 0, 0]}
    b = render(bake(mesh, grid, model="plain").texture, scene, samples=16)
    for extent in (False, True):  # the default bake, and with the boxes
        corr = bake(mesh, grid, extent=extent).texture
        assert np.median(corr.correlation.omega) == pytest.approx(1.0, abs=0.01)
        a = render(corr, scene, samples=16)
        assert a[..., :3].mean() == pytest.approx(b[..., :3].mean(), rel=0.01), extent
        assert a[..., 3].mean() == pytest.approx(b[..., 3].mean(), rel=0.01), extent


def test_correlation_arrays_round_trip_and_are_checked(tmp_path):
    """The default bake stores 10 bytes a voxel (omega codes, phi, size); load gives them back
    within their quantisation; a plain bake stores none; a misshapen array is a FormatError."""
    from core import sidecar, store
    from core.errors import FormatError

    mesh = make_flakes(500, "random", seed=1, edge=0.1)
    grid = Grid.from_bounds(*mesh.bounds(), 8)
    tex = bake(mesh, grid).texture
    assert tex.params["model"] == "correlated"
    store.save(str(tmp_path / "c"), tex)
    back = store.load(str(tmp_path / "c")).correlation
    # (core.correlation.CODE_STEPS: omega every 4th code of 2^(6/255), size on 4 mantissa
    # bits, phi every 4th unorm8 code)
    np.testing.assert_allclose(back.omega, tex.correlation.omega, rtol=2 ** (12 / 255) - 1)
    np.testing.assert_allclose(back.phi, tex.correlation.phi, atol=2.01 / 255)
    np.testing.assert_allclose(back.size, tex.correlation.size, rtol=2 ** -5 + 2 ** -11)
    plain = bake(mesh, grid, model="plain").texture
    assert plain.correlation is None
    store.save(str(tmp_path / "p"), plain)
    assert store.load(str(tmp_path / "p")).correlation is None
    header, arrays = sidecar.read_sidecar(str(tmp_path / "c.a3t"))
    arrays["corr_omega"] = arrays["corr_omega"][:, :6]
    with pytest.raises(FormatError, match="corr_omega"):
        from core.correlation import VoxelCorrelation
        try:
            VoxelCorrelation.from_arrays(arrays, tex.n_voxels)
        except ValueError as e:
            raise FormatError(str(e)) from None
    with pytest.raises(InputError, match="unknown model"):
        bake(mesh, grid, model="exact")


# -- the default model: a sheet continuing across voxels (core.render._sheet_run) --------------

def _tilted_wall(deg=35.0, n=8):
    """A two-sided 0.8 x 0.8 wall through the unit box's centre, tilted by ``deg`` about x, of
    n x n quads (one sheet): seen from above it crosses several voxels along each eye ray."""
    t = np.radians(deg)
    g = np.linspace(-0.4, 0.4, n + 1)
    X, Y = np.meshgrid(g, g)
    v = np.stack([X.ravel(), Y.ravel() * np.cos(t), Y.ravel() * np.sin(t)], 1) + 0.5
    a = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    f = np.concatenate([np.stack([a, a + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + n + 1], 1)])
    return Mesh(v, f, None, None, [Material("white", kd=(0.8,) * 3, two_sided=True)])


def _tube2(r=0.3, h=0.8, seg=48, rings=8):
    """An open two-sided tube about the unit box's vertical axis (one sheet)."""
    t = np.linspace(0, 2 * np.pi, seg, endpoint=False)
    z = np.linspace(-h / 2, h / 2, rings + 1)
    v = np.array([[r * np.cos(a) + 0.5, r * np.sin(a) + 0.5, zz + 0.5] for zz in z for a in t])
    i, j = np.meshgrid(np.arange(rings), np.arange(seg), indexing="ij")
    i, j = i.ravel(), j.ravel()
    f = np.concatenate([np.stack([i * seg + j, i * seg + (j + 1) % seg, (i + 1) * seg + (j + 1) % seg], 1),
                        np.stack([i * seg + j, (i + 1) * seg + (j + 1) % seg, (i + 1) * seg + j], 1)])
    return Mesh(v, f, None, None, [Material("white", kd=(0.8,) * 3, two_sided=True)])


def _ortho(location, up, res=64):
    return {"camera": {"type": "orthographic", "location": location, "look_at": [0.5, 0.5, 0.5],
                       "up": up, "ortho_scale": 1.0, "resolution": [res, res]},
            "lights": [{"type": "sun", "direction": [0.2, -0.3, 0.9], "strength": 3.0}],
            "world": [0, 0, 0]}


def _without_continuity(fn):
    import core.render as R

    saved = R.CORRELATION_TERMS
    R.CORRELATION_TERMS = tuple(t for t in saved if t != "continuity")
    try:
        return fn()
    finally:
        R.CORRELATION_TERMS = saved


def test_a_wall_across_voxels_covers_each_ray_once():
    """An opaque wall tilted 35 deg spans about two voxels along each eye ray (12^3): voxel by
    voxel its pieces cover disjoint parts of the rays, so the chances add along the run of one
    main sheet (measured alpha 0.97 inside its outline); independent voxels multiply their
    transmittances (0.86), the plain model 1 - e^-1 per crossing (0.63). (The wall goes on
    into its voxels' neighbours: their occupied boxes, core.subvoxel, are the whole voxels.)
    """
    grid = Grid((0, 0, 0), 1 / 12, (12, 12, 12))
    scene = _ortho([0.5, 0.5, 5.0], [0, 1, 0])
    tex = bake(_tilted_wall(), grid).texture
    px = (np.arange(64) + 0.5) / 64
    inside = (np.abs(px[None, :] - 0.5) < 0.35) & (np.abs(px[:, None] - 0.5) < 0.4 * np.cos(np.radians(35)) - 0.05)
    run = float(render(tex, scene, samples=4)[..., 3][inside].mean())
    independent = float(_without_continuity(lambda: render(tex, scene, samples=4))[..., 3][inside].mean())
    plain = float(render(bake(_tilted_wall(), grid, model="plain").texture, scene, samples=4)[..., 3][inside].mean())
    assert np.all(bake(_tilted_wall(), grid, extent=True).texture.correlation.extent == (0.0, 1.0))
    assert run > 0.95
    assert independent < run - 0.05 and plain < independent


def test_a_wall_wound_both_ways_renders_as_the_wall_wound_one_way():
    """The tilted wall with a random half of its triangles rewound is the same surface: its
    sheet's faces are oriented by their flip parity (core.sheets.face_sheets), so the
    correlation data, and the render, equal the consistently wound wall's exactly (before
    the parity: the sides along a ray and the area vectors cancelled, alpha 0.40 for 0.51)."""
    grid = Grid((0, 0, 0), 1 / 12, (12, 12, 12))
    scene = _ortho([0.5, 0.5, 5.0], [0, 1, 0])
    wall = _tilted_wall()
    f = wall.faces.copy()
    rewound = np.random.default_rng(1).random(len(f)) < 0.5
    f[rewound] = f[rewound][:, ::-1]
    mixed = Mesh(wall.vertices, f, None, None, wall.materials)
    a, b = bake(wall, grid).texture, bake(mixed, grid).texture
    for name in ("omega", "phi", "share"):
        np.testing.assert_allclose(getattr(b.correlation, name), getattr(a.correlation, name),
                                   rtol=1e-12)
    # (the sheet is oriented as its first face: the whole sheet's side turns with it)
    np.testing.assert_allclose(b.correlation.side * (-1.0 if rewound[0] else 1.0),
                               a.correlation.side, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(render(a, scene, samples=4), render(b, scene, samples=4))


def test_a_closed_body_across_voxels_covers_its_silhouette_once():
    """A two-sided tube seen from the side: its near and far walls lie in different voxels of
    one main sheet facing opposite ways along the ray, so the run covers max(C+, C-), not their
    sum. Mean alpha over the tube's silhouette (2 r x h): measured 0.99; with the sides dropped
    (every voxel's side 0: the chances of both walls add) 1.16; without the run 1.08."""
    grid = Grid((0, 0, 0), 1 / 12, (12, 12, 12))
    scene = _ortho([0.5, -5.0, 0.5], [0, 0, 1])
    tex = bake(_tube2(), grid).texture
    silhouette = 0.6 * 0.8
    signed = float(render(tex, scene, samples=4)[..., 3].mean()) / silhouette
    independent = float(_without_continuity(lambda: render(tex, scene, samples=4))[..., 3].mean()) / silhouette
    tex.correlation.side = np.zeros_like(tex.correlation.side)
    summed = float(render(tex, scene, samples=4)[..., 3].mean()) / silhouette
    assert signed == pytest.approx(1.0, abs=0.03)
    assert summed > signed + 0.1 and independent > signed + 0.05


def test_main_sheet_share_and_side_equal_a_brute_force_count():
    """Per voxel: the main sheet (largest area, lowest id on ties) as its main_code, its share
    of the voxel's area and its normalised area vector (0 where it closes within the voxel:
    |sum S N| <= sum S / 2), against a per-voxel loop over the surfels (sample tree, 16^3)."""
    from core.bake import BakeSettings, iter_bake
    from core.correlation import main_code
    from core.jobs import run
    from core.samples import make_tree
    from core.sheets import face_sheets
    from core.clip import clip_mesh
    from core.surfels import surfels_from

    mesh = make_tree(seed=2, polygons=3000)
    grid = Grid.from_bounds(*mesh.bounds(), 16)
    tex = run(iter_bake(mesh, grid, BakeSettings(shells=False))).texture
    corr = tex.correlation
    m2, _ = mesh.merge_twin_faces()
    from core.textures.improved import DEFAULT_MERGE_DEG, merge_order

    order, _ = merge_order(m2.face_geometry().normal, m2.material, DEFAULT_MERGE_DEG)
    m2 = m2.take_faces(order)
    sheet, flip = face_sheets(m2, with_flip=True)
    sf = surfels_from(clip_mesh(m2, grid, with_vertices=False), m2)
    oriented = np.where(flip[:, None], -sf.face_normals, sf.face_normals)
    rows = np.searchsorted(tex.voxels, sf.voxel)
    for v in np.random.default_rng(0).choice(tex.n_voxels, 60, replace=False):
        sel = rows == v
        s, S, n = sheet[sf.face[sel]], sf.S[sel], oriented[sf.face[sel]]
        ids = np.unique(s)
        tot = np.array([S[s == i].sum() for i in ids])
        best = ids[np.flatnonzero(tot == tot.max())[0]]
        vec = (S[s == best, None] * n[s == best]).sum(0)
        assert corr.main[v] == main_code(np.array([best]))[0]
        assert corr.share[v] == pytest.approx(tot.max() / S.sum(), rel=1e-9)
        norm = np.linalg.norm(vec)
        want = vec / norm if norm > 0.5 * tot.max() else np.zeros(3)
        np.testing.assert_allclose(corr.side[v], want, atol=1e-9)


def test_main_sheet_arrays_round_trip_and_come_with_the_correlation(tmp_path):
    """The default bake also stores the main sheet (6 bytes a voxel: its code, share,
    side); load gives them back within their quantisation; they are refused without the
    correlation arrays, and a texture loaded without them renders with independent voxels."""
    from core import sidecar, store
    from core.correlation import MAIN_MOD, VoxelCorrelation

    mesh = _tube2()
    grid = Grid((0, 0, 0), 1 / 8, (8, 8, 8))
    tex = bake(mesh, grid).texture
    store.save(str(tmp_path / "c"), tex)
    back = store.load(str(tmp_path / "c")).correlation
    np.testing.assert_array_equal(back.main, tex.correlation.main % MAIN_MOD)
    # (core.correlation.CODE_STEPS: the share every 4th unorm8 code, the side every 16th of
    # x * 127 + 128: only its sign toward a ray is read)
    np.testing.assert_allclose(back.share, tex.correlation.share, atol=2 / 255 + 1e-9)
    some = ~(tex.correlation.side == 0).all(axis=1)
    from core.quantize import angular_error_deg
    assert angular_error_deg(back.side[some], tex.correlation.side[some]).max() < 8.0
    assert np.array_equal((back.side == 0).all(axis=1), (tex.correlation.side == 0).all(axis=1))
    views = np.random.default_rng(0).normal(size=(64, 3))
    exact, stored = tex.correlation.side @ views.T, back.side @ views.T
    clear = np.abs(exact) > 0.13 * np.linalg.norm(views, axis=1)  # (beyond 7.5 deg of grazing)
    assert np.array_equal(np.sign(stored[clear]), np.sign(exact[clear]))
    _, arrays = sidecar.read_sidecar(str(tmp_path / "c.a3t"))
    for name in ("corr_omega", "corr_phi", "corr_size"):
        del arrays[name]
    with pytest.raises(ValueError, match="need the correlation arrays"):
        VoxelCorrelation.from_arrays(arrays, tex.n_voxels)


def test_a_thin_shell_correlates_like_one_two_sided_leaf():
    """A leaf built as two layers 0.002 voxel apart (core.shells weighs each by 1/2) covers the
    voxel once, like one two-sided leaf: each layer stands for the shell's whole footprint
    with half its transmittance, so along the leaf's normal the pair lets T_SHEET_MIN through
    (two independent half-weight sheets: (1 - 1/2)^2 = 1/4, omega ln 4), and the main sheet's
    share is the whole voxel's."""
    from core.correlation import T_SHEET_MIN

    grid = Grid((0, 0, 0), 1.0, (1, 1, 1))
    front = square(1.0, 0.5, two_sided=True)
    back = Mesh(front.vertices + [0.0, 0.0, 0.002], front.faces[:, ::-1], None, None, front.materials)
    slab = Mesh(np.vstack([front.vertices, back.vertices]), np.vstack([front.faces, back.faces + 4]),
                None, None, front.materials)
    baked = bake(slab, grid)
    assert baked.stats["double_layer_faces"] == 4
    corr, one = baked.texture.correlation, bake(front, grid).texture.correlation
    assert corr.omega[0, 2] == pytest.approx(-np.log(T_SHEET_MIN), rel=0.01)
    np.testing.assert_allclose(corr.omega, one.omega, rtol=0.01)
    assert corr.share[0] == pytest.approx(1.0) and one.share[0] == pytest.approx(1.0)


def test_a_cut_out_cards_sheet_size_is_its_opaque_part():
    """The hot-spot term's sheet size 4 A / P takes the opaque area (the pieces' alpha): a
    2 x 2 card drawn at alpha 1/4 on a grid of edge 1/2 measures 4 voxels fully opaque and 1
    voxel at alpha 1/4 (its leaves are smaller than the card)."""
    v = np.array([[0, 0, 0.5], [2, 0, 0.5], [2, 2, 0.5], [0, 2, 0.5]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
    grid = Grid((0, 0, 0), 0.5, (4, 4, 2))
    sizes = {}
    for alpha in (1.0, 0.25):
        img = np.ones((8, 8, 4), np.float32)
        img[..., 3] = alpha
        card = Mesh(v, f, None, uv, [Material("card", kd=(1, 1, 1), two_sided=True, image=img)])
        sizes[alpha] = bake(card, grid, shells=False).texture.correlation.size
    np.testing.assert_allclose(sizes[1.0], 4.0, rtol=1e-3)
    np.testing.assert_allclose(sizes[0.25], 1.0, rtol=1e-3)


def test_render_estimate_counts_the_default_models_box_columns():
    """core.budget.estimate_render charges what the default model's render allocates per cell
    of the active voxels' padded box: the march table's hot-spot columns (j, H and the light
    depth gradient g: BOOSTED_COLUMNS float32) for every light, as the correlated model boosts
    every light without ``hotspot``, and the
    continuity arrays (main sheet int32, share float32, side int8: 9 bytes). Two specks at
    opposite corners make the box, not the voxels, the cost."""
    from core import budget
    from core.scene import load_scene

    v = np.array([[0, 0, 0], [.01, 0, 0], [0, .01, 0], [1, 1, 1], [.99, 1, 1], [1, .99, 1]], float)
    mesh = Mesh(v, np.array([[0, 1, 2], [3, 4, 5]]), None, None,
                [Material("w", kd=(0.8,) * 3, two_sided=True)])
    tex = bake(mesh, Grid.from_bounds(v.min(0), v.max(0), 48), extent=True).texture
    assert tex.correlation is not None and tex.correlation.main is not None
    ijk = tex.grid.unravel(tex.voxels)
    box = float(np.prod(ijk.max(axis=0) - ijk.min(axis=0) + 3))
    assert box > 1000 * tex.n_voxels

    def estimate(lights, texture=tex):
        return budget.estimate_render(texture, load_scene(
            {"camera": {"type": "orthographic", "location": [0.5, -5, 0.5], "look_at": [0.5] * 3,
                        "ortho_scale": 1.2, "resolution": [8, 8]},
             "lights": [{"type": "sun", "direction": [0.3, -0.5, 0.8], "strength": 1}] * lights}))

    from core.render import BOOSTED_COLUMNS

    assert estimate(8) - estimate(1) >= 7 * 4 * BOOSTED_COLUMNS * box
    with_boxes = estimate(1)
    tex.correlation.extent = None  # a file without the occupied boxes (core.subvoxel)
    assert with_boxes - estimate(1) >= 4 * box
    with_runs = estimate(1)
    tex.correlation.main = tex.correlation.share = tex.correlation.side = None  # an older file
    assert with_runs - estimate(1) >= 9 * box


def test_a_file_with_main_sheets_but_no_correlation_is_refused_by_the_schema(tmp_path):
    """The "continuity" group needs the "correlation" group beside it: a file holding only the
    former is refused on load with a FormatError naming the file and both groups (a bare
    ValueError from core.correlation would reach the CLI as a traceback)."""
    from core import sidecar, store
    from core.errors import FormatError

    tex = bake(_tube2(), Grid((0, 0, 0), 1 / 8, (8, 8, 8))).texture
    store.save(str(tmp_path / "c"), tex)
    header, arrays = sidecar.read_sidecar(str(tmp_path / "c.a3t"))
    for name in ("corr_omega", "corr_phi", "corr_size"):
        del arrays[name]
    sidecar.write_sidecar(str(tmp_path / "c.a3t"), header, arrays)
    with pytest.raises(FormatError, match=r"c\.a3t.*'continuity'.*'correlation'"):
        store.load(str(tmp_path / "c"))


def test_a_run_voxel_that_adds_no_coverage_adds_no_light():
    """Continuity can bring a voxel's optical depth to 0 where its density is not small (the
    far wall of a closed body behind its near one: max(C+, C-) does not grow). Such a voxel
    lets every ray through, so its emission must not count either: the march's small-depth
    series must use the run's depth, not the segment's length (it gave j * seg, the light of
    a voxel of depth 2, to the rays that had missed the near wall)."""
    dims = np.array([1, 1, 2])
    pad = dims + 2
    lin = ((np.array([[0, 0, 0], [0, 0, 1]]) + 1) * np.array([pad[1] * pad[2], pad[2], 1])).sum(1)
    table = np.zeros((int(np.prod(pad)), 4), np.float32)
    table[lin, 0] = 2.0
    table[lin[1], 1:4] = 1.0  # only the far wall shines
    main = np.full(len(table), -1, np.int32)
    main[lin] = 7
    share = np.zeros(len(table), np.float32)
    share[lin] = 1.0
    side = np.zeros(len(table), np.int8)
    side[lin] = [1, -1]  # near wall faces the ray, the far wall away from it
    p, d = np.array([[0.5, 0.5, 0.0]]), np.array([[0.0, 0.0, 1.0]])
    L, T = _march(table, p, d, np.array([2.0]), dims, (main, share, side))
    assert T[0] == pytest.approx(np.exp(-2.0), rel=1e-4)  # one crossing, as the near wall alone
    assert float(L[0].max()) < 1e-4, L


def test_main_sheet_codes_do_not_collide_for_regularly_spaced_ids():
    """A sheet's id is its lowest face index, so a procedural mesh of leaves of 2^k faces has
    ids every 2^k: kept as id modulo 2^16, the leaves 2^(16-k) apart would all share a code
    and continue each other's runs. core.correlation.main_code hashes first: ids 65,536 apart
    (and every 256th id up to 2^20) get distinct codes, in 0 .. 2^16 - 1."""
    from core.correlation import MAIN_MOD, main_code

    ids = np.arange(4096, dtype=np.int64) * 256
    codes = main_code(ids)
    assert codes.min() >= 0 and codes.max() < MAIN_MOD
    assert len(np.unique(codes)) == len(ids)
    base = np.arange(1000, dtype=np.int64) * 7919
    assert not np.any(main_code(base) == main_code(base + MAIN_MOD))


def test_shared_light_depth_counts_the_obstacles_that_block_both_paths():
    """core.render.shared_light_depth on a small leaf 3 voxels under a larger one, the sun
    straight above: seen from the sun (the opposition) the paths coincide and every obstacle
    is shared (H = the light path's depth); seen 60 degrees away the paths are 2 * 3 *
    sin(30 deg) = 3 voxels apart at the upper leaf, beyond its size (0.8), so it is not
    shared; in between H falls with the angle and never exceeds the light path's depth."""
    from core.render import shared_light_depth
    from core.scene import Light

    low, high = square(0.5, 0.5, two_sided=True), square(0.8, 3.5, two_sided=True)
    mesh = Mesh(np.vstack([low.vertices, high.vertices]),
                np.vstack([low.faces, high.faces + 4]), None, None, low.materials)
    tex = bake(mesh, Grid((0, 0, 0), 1.0, (1, 1, 6))).texture
    sun = Light("sun", direction=(0.0, 0.0, 1.0), strength=1.0)
    assert tex.correlation.size.max() == pytest.approx(0.8, rel=1e-3)
    below = int(np.argmin(tex.grid.centers(tex.voxels)[:, 2]))
    got = []
    for deg in (0.0, 3.0, 8.0, 60.0):
        a = np.radians(deg)
        view = np.broadcast_to([np.sin(a), 0.0, np.cos(a)], (tex.n_voxels, 3))
        sigma = tex.density_at(view) * tex.correlation.interpolate(view)
        T, H = shared_light_depth(tex, sun, view, sigma)
        tau = -np.log(T)
        assert np.all(H <= tau + 1e-6)
        got.append(H[below])
    assert tau[below] > 0.9  # the upper leaf covers 0.64 of the column: -ln 0.36 = 1.02
    assert got[0] == pytest.approx(tau[below], rel=1e-5)
    # (60 degrees: what is left is the lower leaf's own voxel, its interpolated omega's
    # small own depth)
    assert got[0] > got[1] > got[2] > got[3] and got[3] < 0.01 * tau[below]


def test_shared_light_depth_averages_a_point_lights_last_cell_up_to_the_light():
    """A point light inside a voxel ends the walk there: that cell's obstacles lie between the
    voxel's entry and the light, so their share c-bar is averaged over that segment (here
    [0.5, 1.4] voxels from the shaded centre), not over a segment of the same length shifted
    to the voxel's far face ([0.6, 1.5]: 0.168 where the right mean is 0.224). Both leaves
    lie flat (weight 1, normal Z) and are seen 30 degrees off the light, so the in-plane
    shift is s tan 30 deg; sigma_eye = sigma_light makes the square-root factor 1."""
    from core.render import mean_plane, shared_light_depth
    from core.scene import Light

    low, high = square(0.5, 0.5, two_sided=True), square(0.8, 1.5, two_sided=True)
    mesh = Mesh(np.vstack([low.vertices, high.vertices]),
                np.vstack([low.faces, high.faces + 4]), None, None, low.materials)
    tex = bake(mesh, Grid((0, 0, 0), 1.0, (1, 1, 2))).texture
    below = int(np.argmin(tex.grid.centers(tex.voxels)[:, 2]))
    above = 1 - below
    normal, flat = mean_plane(tex)
    assert np.allclose(np.abs(normal[:, 2]), 1.0) and np.allclose(flat, 1.0)
    a = np.radians(30.0)
    view = np.broadcast_to([np.sin(a), 0.0, np.cos(a)], (tex.n_voxels, 3))
    up = np.broadcast_to([0.0, 0.0, 1.0], (tex.n_voxels, 3))
    sigma = tex.density_at(up) * tex.correlation.interpolate(up)
    got = {}
    for z in (1.0 + 1e-4, 1.9):  # just past the shaded voxel's face; inside the upper voxel
        T, H = shared_light_depth(tex, Light("point", location=(0.5, 0.5, z), power=1.0),
                                  view, sigma)
        got[z] = (-np.log(T[below]), H[below])
    d_tau = got[1.9][0] - got[1.0 + 1e-4][0]
    d_h = got[1.9][1] - got[1.0 + 1e-4][1]
    assert d_tau > 0.5
    x = np.linspace(0.5, 1.4, 20001) * np.tan(a) / tex.correlation.size[above]
    xc = np.minimum(x, 1.0)
    cbar = float(np.mean((2 / np.pi) * (np.arccos(xc) - xc * np.sqrt(1 - xc * xc))))
    assert d_h / d_tau == pytest.approx(cbar, rel=2e-3)


def test_a_repeated_render_from_the_same_camera_walks_no_light(monkeypatch):
    """The default model's shared hot-spot depth depends on the camera only through each
    voxel's view direction: a second render of one texture from the same camera (other
    samples, other resolution) finds every light's (T, H) in the cache and walks no light,
    with the same image; a moved camera walks each light once again."""
    import core.render as render_mod
    from core.samples import make_tree

    mesh = make_tree(polygons=2000)
    lo, hi = mesh.bounds()
    tex = bake(mesh, Grid.from_bounds(lo, hi, 12)).texture
    c = ((lo + hi) / 2).tolist()
    lights = [{"type": "sun", "direction": [0.3, -0.5, 0.8], "strength": 3},
              {"type": "point", "location": [c[0] + 2, c[1], c[2] + 2], "power": 500}]

    def scene(x, res):
        return {"camera": {"type": "perspective", "location": [x, c[1] - 6, c[2]],
                           "look_at": c, "fov_y_deg": 40, "resolution": [res, res]},
                "lights": lights, "world": [0, 0, 0]}

    cache = {}
    first = render(tex, scene(c[0], 16), cache=cache)
    walks = []
    real = render_mod.light_transmittance
    monkeypatch.setattr(render_mod, "light_transmittance",
                        lambda *a, **k: walks.append(1) or real(*a, **k))
    again = render(tex, scene(c[0], 16), cache=cache)
    assert walks == []
    np.testing.assert_array_equal(again, first)
    render(tex, scene(c[0], 24), samples=2, cache=cache)
    assert walks == []
    render(tex, scene(c[0] + 0.5, 16), cache=cache)
    assert walks == [1, 1]


def test_pair_projections_are_the_pair_directions():
    """core.correlation's |v . d_k| without a matrix product: the same (to rounding) as
    against pair_directions() for any vectors."""
    from core.correlation import _pair_abs, pair_directions

    v = np.vstack([np.random.default_rng(2).normal(size=(500, 3)), np.eye(3), -np.eye(3)])
    np.testing.assert_allclose(_pair_abs(*v.T), np.abs(pair_directions() @ v.T),
                               rtol=1e-14, atol=1e-15)


# -- the correlated model's "position" term: a voxel's light across it ----------------------

def _chords(d, n=160):
    """Parallel chords along ``d`` through the unit voxel [0, 1]^3 on an n x n grid of its
    projection: (start offsets from the centre (R, 3), directions (R, 3), lengths (R,))."""
    from core.render import _box_entry

    d = np.asarray(d, float) / np.linalg.norm(d)
    a = np.cross(d, [0.3, 0.5, 0.8])
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    u, v = np.meshgrid((np.arange(n) + 0.5) / n * 2 - 1, (np.arange(n) + 0.5) / n * 2 - 1)
    p = 0.5 + u.ravel()[:, None] * a + v.ravel()[:, None] * b - 3.0 * d
    D = np.broadcast_to(d, p.shape).copy()
    t0, t1 = _box_entry(p, D, (1, 1, 1))
    hit = t1 > t0
    return (p[hit] + D[hit] * t0[hit, None] - 0.5), D[hit], (t1 - t0)[hit]


def test_position_factor_keeps_the_voxels_mean_light_and_lights_the_front_most_facets():
    """A voxel whose light varies linearly across it, T(q) = T_c (1 - g . q): over every
    chord of a transparent voxel (each point weighed alike) the factor's length-weighted mean
    is 1 -- the voxel's mean light stays the walk's; an opaque voxel shows its entry points,
    lit as there, 1 - g . e0; g = 0 changes nothing."""
    from core.render import _position_factor, _seen_offset

    g1 = np.array([0.8, -0.5, 0.3], np.float32)
    for d in ([0.0, 0.0, 1.0], [0.3, -0.5, 0.8], [-0.7, 0.2, 0.1]):
        e0, D, seg = _chords(d)
        g = np.broadcast_to(g1, e0.shape).astype(np.float32)
        # the chords as rays from a voxel at (3, 4, 5) of a box, ending after seg
        start = e0 + np.array([3.5, 4.5, 5.5])

        def factor(x, grad=g):
            q = _seen_offset(start, D, seg.astype(np.float32), seg.astype(np.float32),
                             np.full(len(seg), x, np.float32))
            return _position_factor(grad, q)

        assert abs(np.sum(factor(1e-7) * seg) / np.sum(seg) - 1.0) < 1e-3
        np.testing.assert_allclose(factor(1e4), 1.0 - e0 @ g1, atol=1e-3)
        np.testing.assert_allclose(factor(0.7, np.zeros_like(g)), 1.0, rtol=1e-6)
        # the front-most facets of a voxel lit from the eye's side (g . d > 0) are lit more
        toward = np.sign(D[0] @ g1)
        assert toward * (np.sum(factor(3.0) * seg) / np.sum(seg) - 1.0) > 0.0


def test_light_depth_gradient_of_a_linear_field():
    """Central differences recover a linear light depth's gradient inside a block of voxels,
    one-sided differences at its faces; a lone voxel has none."""
    from core.render import _Frame, light_depth_gradient

    class Block:
        def __init__(self, grid, voxels):
            self.grid, self.voxels = grid, voxels

    grid = Grid(origin=(0.0, 0.0, 0.0), h=0.5, dims=(4, 4, 4))
    frame = _Frame(Block(grid, np.arange(64)))
    slope = np.array([0.7, -1.2, 0.25])
    tau = 5.0 + frame.local @ slope
    np.testing.assert_allclose(light_depth_gradient(frame, tau),
                               np.broadcast_to(slope, (64, 3)), atol=1e-5)
    lone = _Frame(Block(grid, np.array([21])))
    assert np.all(light_depth_gradient(lone, np.array([3.0])) == 0.0)


def test_own_shared_share_is_whole_at_the_opposition_and_falls_with_the_angle():
    """The share of a voxel's own light depth its eye path shares: all of it with the light
    behind the eye (the position term then moves nothing: every seen facet is lit), less at
    90 degrees, never above 1."""
    from core.render import own_shared_share

    mesh = make_flakes(3000, "random", seed=2, edge=0.05)
    tex = bake(mesh, Grid.from_bounds(*mesh.bounds(), 8)).texture
    V = tex.n_voxels
    view = np.broadcast_to([0.0, 0.0, 1.0], (V, 3))
    side = np.broadcast_to([1.0, 0.0, 0.0], (V, 3))
    sig = tex.density_at(view) * tex.correlation.interpolate(view)
    same = own_shared_share(tex, view, view, sig)
    np.testing.assert_allclose(same, 1.0, atol=1e-6)
    apart = own_shared_share(tex, side, view, sig)
    assert np.all(apart <= 1.0) and apart.mean() < 0.9 * same.mean()


def test_position_term_halves_a_coarse_grids_shading_error():
    """A dense cloud of 30,000 random 1.5 cm flakes in 1 m: baked at 4^3 (voxels 25 cm, light
    depth ~2 per voxel), every facet of a voxel lit at its centre leaves the lit side's seen
    facets (those toward the eye, the sun from the eye's side) too dark: luminance per unit
    coverage -13 % against the 16^3 bake; lit where they lie (the "position" term), -7 %.
    Measured: 0.2517 and 0.2705 against 0.2899."""
    import core.render as R
    from bench.cycles_reference import diffuse_only

    mesh = diffuse_only(make_flakes(30000, "random", seed=4, edge=0.015))
    v = np.array([0.0, -0.8, 0.6])
    scene = {"camera": {"type": "orthographic", "location": (3 * v).tolist(),
                        "look_at": [0, 0, 0], "up": [0, 0, 1], "ortho_scale": 1.6,
                        "resolution": [32, 32]},
             "lights": [{"type": "sun", "direction": [0.0, -0.6, 0.8], "strength": 3.0}],
             "world": [0, 0, 0]}

    def shade(tex, terms=None):
        saved = R.CORRELATION_TERMS
        R.CORRELATION_TERMS = saved if terms is None else terms
        try:
            img = render(tex, scene, samples=4)
        finally:
            R.CORRELATION_TERMS = saved
        return float((img[..., :3] @ [0.2126, 0.7152, 0.0722]).mean() / img[..., 3].mean())

    def texture(res):
        return bake(mesh, Grid.from_bounds(*mesh.bounds(), res), kind="improved",
                    points=24).texture

    fine, coarse = shade(texture(16)), texture(4)
    with_it = shade(coarse)
    without = shade(coarse, tuple(t for t in R.CORRELATION_TERMS if t != "position"))
    assert without < with_it < fine
    assert abs(with_it - fine) < 0.6 * abs(without - fine), (without, with_it, fine)
