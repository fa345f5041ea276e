"""Fidelity against Cycles (the ground truth of docs/method.md#58-the-ground-truth): conventions, flake clouds.

Cycles renders the polygons (bench.cycles_reference: Diffuse BSDF, direct light only, black
world, transparent film, 1-px box filter) and the ray marcher (core.render) renders the
baked textures from the same scene. Sizes are small so the file runs in about a minute.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.cycles_reference import render_polygons
from core.mesh import Material, Mesh


def _plane(size=2.0, z=0.0, kd=(1.0, 1.0, 1.0)):
    s = size / 2
    v = np.array([[-s, -s, z], [s, -s, z], [s, s, z], [-s, s, z]], float)
    return Mesh(v, np.array([[0, 1, 2], [0, 2, 3]]), None, None, [Material("white", kd=kd)])


def _ortho_top(extent, res, height=5.0):
    return {"type": "orthographic", "location": [0, 0, height], "look_at": [0, 0, 0],
            "up": [0, 1, 0], "ortho_scale": float(extent), "resolution": [res, res]}


# -- (a), (b): Cycles' radiometric conventions ---------------------------------------------

@pytest.mark.parametrize("direction,cos", [((0, 0, 1), 1.0), ((0, 0.6, 0.8), 0.8)])
def test_cycles_sun_on_white_plane_is_E_over_pi(direction, cos):
    E = 3.0
    scene = {"camera": _ortho_top(1.0, 16),
             "lights": [{"type": "sun", "direction": list(direction), "strength": E,
                         "color": [1, 1, 1]}]}
    img = render_polygons(_plane(), scene, spp=4)
    assert np.allclose(img[..., 3], 1.0)
    np.testing.assert_allclose(img[..., :3], E * cos / np.pi, rtol=2e-3)


def test_cycles_point_light_radiance_is_P_over_4pi2_r2_cos():
    """A point light of power P at height d over a white Lambertian plane: Cycles' radiance at
    a plane point at distance r, incidence cosine d/r, is P cos / (4 pi^2 r^2), i.e.
    irradiance P cos / (4 pi r^2) (an isotropic emitter of intensity P / (4 pi) W/sr) times
    the Lambertian 1/pi. No other factor."""
    P, d, extent, res = 1000.0, 2.0, 4.0, 32
    scene = {"camera": _ortho_top(extent, res),
             "lights": [{"type": "point", "location": [0, 0, d], "power": P}]}
    img = render_polygons(_plane(size=6.0), scene, spp=64)
    # pixel-centre positions; average the analytic value over each pixel (4x4 sub-samples)
    px = extent / res
    sub = (np.arange(4) + 0.5) / 4
    c = (-extent / 2 + (np.arange(res)[:, None] + sub[None, :]) * px).ravel()
    x, y = np.meshgrid(c, -c)  # top row first: +y at the top
    r2 = x * x + y * y + d * d
    L = P * (d / np.sqrt(r2)) / (4 * np.pi ** 2 * r2)
    L = L.reshape(res, 4, res, 4).mean(axis=(1, 3))
    got = img[..., 0]
    centre = got[res // 2 - 2: res // 2 + 2, res // 2 - 2: res // 2 + 2].mean()
    assert centre == pytest.approx(L[res // 2 - 2: res // 2 + 2, res // 2 - 2: res // 2 + 2].mean(),
                                   rel=5e-3)
    np.testing.assert_allclose(got, L, rtol=0.02)


# -- Poisson flake clouds: the case exp(-rho) is exact for ---------------------------------

from bench.compare import bake_type, metrics, render_texture  # noqa: E402
from bench.cycles_reference import diffuse_only  # noqa: E402
from core.samples import make_flakes  # noqa: E402

FLAKE_RES = 20  # voxels along the cloud's bounds (~1 m): 5 cm voxels
#: Random flakes of 5 mm (1/10 voxel). The luminance bias of the exp model against Cycles
#: grows linearly with flake size at fixed area (measured, improved:all, same scene: edge 2 cm
#: -4.3% / -3.7%, 1 cm -1.7% / -2.3%, 5 mm -0.5% / +0.3% top / side): a finite flake blocks
#: the eye ray and the shadow ray of the point it shades together (the hot-spot correlation),
#: so Cycles is brighter than independent exp(-rho) attenuations predict.
RANDOM_EDGE, RANDOM_N = 0.005, 40000
IMAGE = 96
SPP = 64
SUN = {"type": "sun", "direction": [0.3, -0.5, 0.8], "strength": 3.0, "color": [1, 1, 1]}
DIRECTIONAL = ("basic:26", "basic:42", "improved:24", "improved:all")


def _ortho(view, scale, res=IMAGE):
    v = np.asarray(view, float)
    v /= np.linalg.norm(v)
    up = [0, 1, 0] if abs(v[2]) > 0.99 else [0, 0, 1]
    return {"type": "orthographic", "location": (3.0 * v).tolist(), "look_at": [0, 0, 0],
            "up": up, "ortho_scale": scale, "resolution": [res, res]}


VIEWS = {"top": ((0, 0, 1), 1.1), "side": ((0, -1, 0), 1.1),
         "oblique": ((0, -np.cos(np.radians(30)), np.sin(np.radians(30))), 1.45)}


@pytest.fixture(scope="module")
def cloud_runs():
    """Cycles + every type for the random cloud (top, side) and the horizontal one."""
    clouds = {"random": diffuse_only(make_flakes(RANDOM_N, "random", seed=1, edge=RANDOM_EDGE)),
              "horizontal": diffuse_only(make_flakes(10000, "horizontal", seed=2, edge=0.01))}
    types = ("isotropic",) + DIRECTIONAL + ("improved:24+sheets",)
    # the basic rows measure its shading sphere, on the method's plain model (with the default
    # correlated one basic:42 is +2.3 % from above and the side: its +1.6 % plus the model's
    # +0.7 %, docs/fidelity.md#the-default-model-correlated-against-cycles)
    baked = {(c, t): bake_type(m, *_split(t), FLAKE_RES, sheets=t.endswith("+sheets"),
                               model="plain" if t.startswith("basic") else "correlated").texture
             for c, m in clouds.items() for t in types}
    runs = {}
    for cloud, views in (("random", ("top", "side")), ("horizontal", ("top", "oblique"))):
        for view in views:
            scene = {"camera": _ortho(*VIEWS[view]), "lights": [SUN], "world": [0, 0, 0]}
            ref = render_polygons(clouds[cloud], scene, spp=SPP, seed=3)
            runs[cloud, view] = {"cycles": ref, **{t: metrics(ref, render_texture(baked[cloud, t], scene))
                                                   for t in types}}
    return runs


def _split(t):
    from bench.compare import parse_type

    return parse_type(t.removesuffix("+sheets"))


@pytest.mark.parametrize("view,kind", [
    (view, kind) for view in ("top", "side")
    for kind in ("improved:24", "improved:all", "basic:42",
                 # separate flakes: the sheet correction only drops each flake's own share
                 # (~1/100 of the voxel's density)
                 "improved:24+sheets")] + [
    ("side", "basic:26"),
    pytest.param("top", "basic:26", marks=pytest.mark.xfail(strict=True, reason=(
        "basic:26 spreads each normal over lattice neighbours 45 degrees apart for shading: "
        "+3.8% from above (+1.7% from the side, -3.4% / -5.0% when it snapped each normal "
        "to the nearest direction); basic:42 +1.6% / +1.6% (docs/fidelity.md#flake-clouds)")))])
def test_random_cloud_mean_luminance_and_coverage_within_2pct(cloud_runs, view, kind):
    m = cloud_runs["random", view][kind]["full"]
    assert abs(m["alpha_bias_pct"]) < 2.0, m
    assert abs(m["luminance_bias_pct"]) < 2.0, m


@pytest.mark.parametrize("view", ["top", "side"])
@pytest.mark.parametrize("kind", ["basic:26", "basic:42"])
def test_random_cloud_basic_coverage_within_2pct(cloud_runs, view, kind):
    """The basic type's density sphere is accurate; only its shading is quantised."""
    m = cloud_runs["random", view][kind]["full"]
    assert abs(m["alpha_bias_pct"]) < 2.0, m


@pytest.mark.parametrize("view", ["top", "side"])
@pytest.mark.parametrize("kind", DIRECTIONAL)
def test_random_cloud_alpha_rmse_at_the_randomness_floor(cloud_runs, view, kind):
    """Per-pixel alpha RMSE is dominated by where the flakes happen to be (the texture is
    smooth at voxel scale): the isotropic type, exact in density for random orientations,
    measures that floor; the directional types must stay within 10% of it."""
    floor = cloud_runs["random", view]["isotropic"]["full"]["alpha_rmse"]
    got = cloud_runs["random", view][kind]["full"]["alpha_rmse"]
    assert 0.03 < floor < 0.3
    assert got <= 1.10 * floor, (got, floor)


def _ratio(runs, key):
    return runs["horizontal", "oblique"][key] / runs["horizontal", "top"][key]


def _ratios(runs):
    ref = (runs["horizontal", "oblique"]["cycles"][..., 3].mean()
           / runs["horizontal", "top"]["cycles"][..., 3].mean())
    got = {t: (runs["horizontal", "oblique"][t]["mean_alpha"] / runs["horizontal", "top"][t]["mean_alpha"])
           for t in ("isotropic",) + DIRECTIONAL}
    return ref, got


@pytest.mark.parametrize("kind", ["improved:24", "improved:all", "basic:42", pytest.param("basic:26", marks=pytest.mark.xfail(
    strict=True, reason="measured +11.7% (0.407 vs Cycles 0.365; N=42: +2.2%): interpolating "
                        "the density sphere (m=12) between 26 lattice directions, 45 degrees "
                        "apart, overestimates the horizontal flakes' |cos| lobe at 30 "
                        "degrees elevation; see docs/fidelity.md#flake-clouds"))])
def test_horizontal_flakes_coverage_ratio_oblique_over_top(cloud_runs, kind):
    """Horizontal flakes seen at 30 degrees elevation against from above: the directional
    types reproduce Cycles' coverage ratio within 10%."""
    ref, got = _ratios(cloud_runs)
    assert got[kind] == pytest.approx(ref, rel=0.10), (kind, got, ref)


def test_horizontal_flakes_isotropic_misses_the_coverage_ratio(cloud_runs):
    ref, got = _ratios(cloud_runs)
    assert abs(got["isotropic"] / ref - 1) > 0.10, (got, ref)


def test_cycles_keeps_per_face_materials():
    """Two planes side by side with different materials render in their own colours."""
    a, b = _plane(size=1.0), _plane(size=1.0)
    v = np.concatenate([a.vertices - [0.5, 0, 0], b.vertices + [0.5, 0, 0]])
    f = np.concatenate([a.faces, b.faces + 4])
    mesh = Mesh(v, f, np.array([0, 0, 1, 1]), None,
                [Material("red", kd=(1.0, 0.0, 0.0)), Material("blue", kd=(0.0, 0.0, 1.0))])
    scene = {"camera": {**_ortho_top(1.0, 16), "ortho_scale": 1.0, "resolution": [32, 16]},
             "lights": [{"type": "sun", "direction": [0, 0, 1], "strength": np.pi}]}
    img = render_polygons(mesh, scene, spp=4)
    np.testing.assert_allclose(img[:, :16, :3].mean((0, 1)), [1, 0, 0], atol=1e-3)
    np.testing.assert_allclose(img[:, 16:, :3].mean((0, 1)), [0, 0, 1], atol=1e-3)


def test_cycles_back_to_back_twin_faces_are_not_self_shadowed():
    """Real assets (littlePlant.obj) model two-sided surfaces as reversed copies sharing the
    vertices. Cycles skips only the hit primitive on the shadow ray, so the twin at distance ~0
    shadowed every point (0.1% of E cos/pi); the reference merges twins and renders a textured
    quad with its reversed twin like the single quad, image orientation included."""
    img = np.ones((8, 8, 4), np.float32)
    img[:4, :4, :3] = (1, 0, 0)  # image top-left (v = 1, u = 0): red
    img[:4, 4:, :3] = (0, 1, 0)
    img[4:, :4, :3] = (0, 0, 1)
    s = 0.5
    v = np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
    twins = Mesh(v, np.concatenate([f, f[:, ::-1]]), np.zeros(4, int),
                 np.concatenate([uv, uv[:, ::-1]]), [Material("tex", kd=(1, 1, 1), image=img)])
    scene = {"camera": _ortho_top(1.0, 16),
             "lights": [{"type": "sun", "direction": [0, 0.6, 0.8], "strength": np.pi}]}
    stats = {}
    out = render_polygons(twins, scene, spp=4, stats=stats)
    np.testing.assert_allclose(out[..., 3], 1.0)
    quads = [out[1:7, 1:7, :3], out[1:7, 9:15, :3], out[9:15, 1:7, :3], out[9:15, 9:15, :3]]
    for q, rgb in zip(quads, [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)]):
        np.testing.assert_allclose(q.mean((0, 1)), 0.8 * np.array(rgb), atol=2e-3)
    assert stats["twin_faces_dropped"] == 2


# -- world light ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def world_lit_cloud():
    """The random cloud lit by a uniform grey world only: Cycles and improved:24 with the world
    light unshadowed (0) and shadowed through 14 directions; foreground luminance (our
    background term W * T taken out: Cycles' film is transparent)."""
    cloud = diffuse_only(make_flakes(RANDOM_N, "random", seed=1, edge=RANDOM_EDGE))
    W = 0.5
    scene = {"camera": _ortho(*VIEWS["top"]), "lights": [], "world": [W, W, W]}
    ref = render_polygons(cloud, scene, spp=SPP, seed=3)
    tex = bake_type(cloud, "improved", 24, FLAKE_RES).texture
    from bench.compare import LUMA

    out = {"cycles": float((ref[..., :3] @ LUMA).mean())}
    for k in (0, 14):
        img = render_texture(tex, scene, occlusion=k)
        out[k] = float(((img[..., :3] - W * (1.0 - img[..., 3:4])) @ LUMA).mean())
    return out


def test_world_light_shadowed_through_14_directions_matches_cycles(world_lit_cloud):
    """Measured -0.3 % (42 directions: 0.0 %; 6: -2.0 %)."""
    r = world_lit_cloud
    assert abs(r[14] / r["cycles"] - 1.0) < 0.02, r


def test_unshadowed_world_light_is_too_bright(world_lit_cloud):
    """Every voxel lit by the whole sky: +23 % on this cloud (+144 % inside the sample tree)."""
    r = world_lit_cloud
    assert r[0] / r["cycles"] - 1.0 > 0.15, r


# -- a solid surface: the sheet correction ------------------------------------------------------

def _tube(r=0.3, h=0.6, seg=48, rings=12):
    """An open one-sided tube (outward normals): one opaque wall per eye ray."""
    from core.mesh import Material, Mesh

    t = np.linspace(0, 2 * np.pi, seg, endpoint=False)
    z = np.linspace(-h / 2, h / 2, rings + 1)
    v = np.array([[r * np.cos(a), r * np.sin(a), zz] for zz in z for a in t])
    f = [(i * seg + j, i * seg + (j + 1) % seg, (i + 1) * seg + (j + 1) % seg) for i in range(rings)
         for j in range(seg)]
    f += [(i * seg + j, (i + 1) * seg + (j + 1) % seg, (i + 1) * seg + j) for i in range(rings)
          for j in range(seg)]
    return Mesh(v, np.array(f), None, None, [Material("white", kd=(0.8, 0.8, 0.8), two_sided=False)])


@pytest.fixture(scope="module")
def tube_runs():
    from bench.compare import LUMA

    tube = _tube()
    scene = {"camera": {"type": "orthographic", "location": [0, -3, 0], "look_at": [0, 0, 0],
                        "up": [0, 0, 1], "ortho_scale": 0.8, "resolution": [IMAGE, IMAGE]},
             "lights": [{"type": "sun", "direction": [0.5, -0.6, 0.62], "strength": 3.0}],
             "world": [0, 0, 0]}
    ref = render_polygons(tube, scene, spp=32, seed=1)
    covered = ref[..., 3] > 0.999
    out = {}
    for name, kw in (("plain", {"model": "plain"}), ("sheets", {"model": "plain", "sheets": True}),
                     ("correlated", {})):
        img = render_texture(bake_type(tube, "improved", 24, FLAKE_RES, **kw).texture, scene)
        lum = (img[..., :3] @ LUMA)[covered].mean() / (ref[..., :3] @ LUMA)[covered].mean()
        out[name] = {"lum": float(lum), "alpha": float(img[..., 3][covered].mean())}
    return out


def test_solid_wall_is_not_self_shadowed_with_sheets(tube_runs):
    """On the pixels where Cycles sees the tube, luminance per coverage: with sheets the wall is
    lit like Cycles' (measured 1.00); the exp model alone shadows it by its own smeared density
    (0.57). Coverage is the exp model's 1 - e^-1 for one wall crossing either way (the eye-side
    limit docs/method.md#62-sheet-correction describes)."""
    with_sheets, plain = tube_runs["sheets"], tube_runs["plain"]
    assert with_sheets["lum"] / with_sheets["alpha"] == pytest.approx(1.0, abs=0.05)
    assert plain["lum"] / plain["alpha"] < 0.65
    assert with_sheets["alpha"] == pytest.approx(1 - np.exp(-1.0), abs=0.02)
    assert plain["alpha"] == pytest.approx(1 - np.exp(-1.0), abs=0.02)


def test_solid_wall_default_model_covers_once_and_is_lit(tube_runs):
    """The default (correlated) model: the wall is lit like Cycles' per unit coverage (measured
    0.97) and covers far more than the exp model's 1 - e^-1 (measured 0.90 on the pixels Cycles
    covers fully): each voxel's wall piece blocks its own share of the cross-section once."""
    r = tube_runs["correlated"]
    assert r["lum"] / r["alpha"] == pytest.approx(1.0, abs=0.05)
    assert r["alpha"] > 0.85


# -- the default (correlated) model on real foliage: the far view at CI size -----------------

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


FAR_ASSETS = ("bush", "decorativePlant", "littlePlant", "spider_plant", "tree")


@pytest.fixture(scope="module")
def real_far_runs():
    """bench/fidelity_real.py's far view (50^3, 96^2, the ray marcher at its 16 jittered
    samples a pixel) at 32 spp: Cycles, the plain model and the default model, improved:24,
    for four shared real assets and the sample tree."""
    from bench.fidelity_real import VIEWS, framed_scene
    from core.cli import read_mesh

    far = VIEWS["far"]
    out = {}
    for name in FAR_ASSETS:
        path = "sample:tree" if name == "tree" else str(REAL / name / f"{name}.obj")
        mesh = diffuse_only(read_mesh(path, scale=1.0 if name == "tree" else 0.01,
                                      y_up=name != "tree"))
        scene = framed_scene(mesh, far["size"], far["distance"])
        ref = render_polygons(mesh, scene, spp=32, seed=3)
        out[name] = {model: metrics(ref, render_texture(
            bake_type(mesh, "improved", 24, far["resolution"], model=model).texture, scene,
            samples=far["samples"]))["full"] for model in ("plain", "correlated")}
    return out


@pytest.mark.parametrize("name", FAR_ASSETS)
def test_default_model_is_closer_to_cycles_than_the_plain_one(real_far_runs, name):
    """Luminance: the plain model's -35..-50 % (opaque sheets shadowing themselves, finite leaves'
    correlated shadows) shrinks to under half of it."""
    r = real_far_runs[name]
    plain, corr = r["plain"]["luminance_bias_pct"], r["correlated"]["luminance_bias_pct"]
    assert abs(corr) < 0.5 * abs(plain), r


@pytest.mark.parametrize("name", FAR_ASSETS)
def test_default_model_holds_the_targets(real_far_runs, name):
    """Measured (this fixture, 32 spp), luminance / coverage %: bush +4.9 / +1.1, the sample
    tree -4.1 / +2.7 (plain -25 / +1.6; -7.3 % before session 6's position term, which lights
    a voxel's seen facets where they lie across it: its 6 cm leaves in 20 cm voxels);
    decorativePlant since its closed leaves count once (core.sheets.closed_bodies; +6.8 %
    coverage before)."""
    m = real_far_runs[name]["correlated"]
    assert abs(m["luminance_bias_pct"]) <= 5.0 and abs(m["alpha_bias_pct"]) <= 3.0, m


@pytest.mark.parametrize("name", ["decorativePlant", "littlePlant", "tree"])
def test_default_model_coverage_within_3pct(real_far_runs, name):
    """Coverage alone, the part the eye side owns: within the 3 % target on both shared real
    assets and the sample tree (littlePlant's miss above is its luminance)."""
    assert abs(real_far_runs[name]["correlated"]["alpha_bias_pct"]) <= 3.0, real_far_runs[name]


# -- the palm: a voxel's pieces beyond its K points ---------------------------------------------

@pytest.fixture(scope="module")
def palm_far_runs():
    """The palm's far view (as real_far_runs, 32 spp): the default bake (the pieces beyond a
    voxel's 24 points folded into their nearest point), the same bake with the method's
    isotropic remainder instead (core.textures.improved.fold_rest folding nothing), and
    improved:all (no remainder)."""
    import core.textures.improved as improved
    from bench.fidelity_real import VIEWS, framed_scene
    from core.cli import read_mesh

    far = VIEWS["far"]
    mesh = diffuse_only(read_mesh(str(REAL / "palm" / "palm.obj"), scale=0.01, y_up=True))
    scene = framed_scene(mesh, far["size"], far["distance"])
    ref = render_polygons(mesh, scene, spp=32, seed=3)

    def run(points):
        tex = bake_type(mesh, "improved", points, far["resolution"]).texture
        return metrics(ref, render_texture(tex, scene, samples=far["samples"]))["full"]

    out = {"fold": run(24), "all": run(None)}
    fold = improved.fold_rest
    improved.fold_rest = lambda rest, *a: rest
    try:
        out["remainder"] = run(24)
    finally:
        improved.fold_rest = fold
    return out


def test_palm_pieces_beyond_K_fold_into_their_nearest_points(palm_far_runs):
    """The palm's fronds at 50^3: 27 % of their area lies beyond the voxels' 24 points, and
    the method's isotropic remainder shades it 10 % brighter than its facets
    (bench/visibility_study.py). Folded into the nearest points, the 24 points render as all
    the points do (this fixture, 32 spp, luminance / coverage %: +21.9 / +5.9; improved:all
    +22.0 / +5.9; the remainder +28.2 / +7.7)."""
    r = palm_far_runs
    fold, rem, every = (r[k]["luminance_bias_pct"] for k in ("fold", "remainder", "all"))
    assert fold < rem - 4.0, r
    assert abs(fold - every) < 1.5, r
    assert r["fold"]["alpha_bias_pct"] < r["remainder"]["alpha_bias_pct"], r


@pytest.mark.xfail(strict=True, reason=(
    "not reached: +22.5 % luminance, +6.0 % coverage (bench/fidelity_real.py, 64 spp): the "
    "fronds' voxels are too opaque where their leaflets crowd part of the voxel's "
    "cross-section (docs/fidelity.md, the palm in session 6)"))
def test_palm_far_holds_the_targets(palm_far_runs):
    m = palm_far_runs["fold"]
    assert abs(m["luminance_bias_pct"]) <= 5.0 and abs(m["alpha_bias_pct"]) <= 3.0, m


# -- closed thin bodies: a leaf built as a closed slab counts once -----------------------------

def _slabs(n, edge, thick, seed):
    """``n`` closed slabs (thin boxes, edge x edge x thick, 12 triangles each, two-sided
    material) on core.samples.make_flakes' random squares, half their triangles rewound at
    random: a leaf modelled with a thickness, as decorativePlant's."""
    flakes = make_flakes(n, "random", seed=seed, edge=edge)
    quad = flakes.vertices.reshape(n, 4, 3)  # corners counter-clockwise about the normal
    nrm = np.cross(quad[:, 1] - quad[:, 0], quad[:, 2] - quad[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    v = np.concatenate([quad + nrm[:, None] * thick / 2, quad - nrm[:, None] * thick / 2], 1)
    box = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6], [0, 4, 5], [0, 5, 1],
                    [1, 5, 6], [1, 6, 2], [2, 6, 7], [2, 7, 3], [3, 7, 4], [3, 4, 0]])
    f = (box[None] + 8 * np.arange(n)[:, None, None]).reshape(-1, 3)
    rewound = np.random.default_rng(seed).random(len(f)) < 0.5
    f[rewound] = f[rewound][:, ::-1]
    return Mesh(v.reshape(-1, 3), f, None, None, [Material("leaf", kd=(0.8, 0.8, 0.8))])


@pytest.fixture(scope="module")
def slab_runs():
    mesh = _slabs(1500, 0.04, 0.004, seed=1)
    out = {}
    for view in ("top", "side"):
        scene = {"camera": _ortho(*VIEWS[view]), "lights": [SUN], "world": [0, 0, 0]}
        ref = render_polygons(mesh, scene, spp=32, seed=3)
        out[view] = {model: metrics(ref, render_texture(
            bake_type(mesh, "improved", 24, FLAKE_RES, model=model).texture, scene,
            samples=4))["full"] for model in ("plain", "correlated")}
    return out


@pytest.mark.parametrize("view", ["top", "side"])
def test_closed_slabs_count_once(slab_runs, view):
    """1,500 closed slabs 4 cm x 4 mm in 5 cm voxels (20^3), wound at random: each slab is a
    closed body, one-sided facing out (core.sheets.closed_bodies), so its two walls count once
    on the eye and the light side. Measured: +2.1 % / -0.2 % (top), +0.4 % / +0.3 % (side);
    with the slabs' faces left two-sided +5.5 % / +17.4 % and -0.4 % / +17.8 %, the plain
    model -17 % / +15 %."""
    m = slab_runs[view]["correlated"]
    assert abs(m["alpha_bias_pct"]) <= 2.0 and abs(m["luminance_bias_pct"]) <= 5.0, m
    assert slab_runs[view]["plain"]["alpha_bias_pct"] > 10.0  # the test can tell


# -- the default model on flake clouds of two flake/voxel ratios -------------------------------

@pytest.fixture(scope="module")
def ratio_cloud_runs():
    """bench/correlation.py's clouds (flake/voxel 0.1 and 0.33, random and horizontal; the
    random 0.1 cloud is the one above), top and side, at 96^2 and 32 spp; the ray marcher with
    4 jittered samples a pixel (one sample a pixel aliases these sparse clouds' voxel columns
    by a few %)."""
    from bench.correlation import CLOUDS, _cloud_scene

    runs = {}
    for cloud in ("random 0.33", "horizontal 0.1", "horizontal 0.33"):
        n, edge, res = CLOUDS[cloud]
        orientation = cloud.split()[0]
        mesh = diffuse_only(make_flakes(n, orientation, seed=1, edge=edge))
        tex = bake_type(mesh, "improved", 24, res).texture
        for view in ("top", "side"):
            scene = _cloud_scene(orientation, view, IMAGE)
            ref = render_polygons(mesh, scene, spp=32, seed=3)
            img = render_texture(tex, scene, samples=4)
            runs[cloud, view] = metrics(ref, img)["full"]
            if view == "top":  # the pixels inside the grid less its outermost voxel columns
                grid = tex.grid
                lo, hi = grid.lower, grid.lower + grid.h * np.asarray(grid.dims)
                inner = min(-lo[0], -lo[1], hi[0], hi[1]) - grid.h
                scale = scene["camera"]["ortho_scale"]
                x = (np.arange(IMAGE) + 0.5) / IMAGE * scale - scale / 2
                c = np.flatnonzero(np.abs(x) < inner)
                box = np.ix_(c, c)
                runs[cloud, "top inside"] = metrics(ref[box], img[box])["full"]
                if cloud == "horizontal 0.33":  # with each voxel's occupied box
                    boxed = bake_type(mesh, "improved", 24, res, extent=True).texture
                    runs[cloud, "top extent"] = metrics(
                        ref, render_texture(boxed, scene, samples=4))["full"]
    return runs


@pytest.mark.parametrize("cloud,view", [
    ("random 0.33", "top"), ("random 0.33", "side"), ("horizontal 0.1", "top"),
    ("horizontal 0.1", "side"), ("horizontal 0.33", "side"),
    pytest.param("horizontal 0.33", "top", marks=pytest.mark.xfail(strict=True, reason=(
        "measured +3.8 % luminance, +2.7 % coverage (plain: -4.5 %, +2.1 %), all of the "
        "coverage excess in the grid's outermost voxel columns: the flakes poke 1.4 cm (0.22 "
        "voxel) beyond their centres' box, and a saturated column (16 flakes deep) smeared "
        "over its boundary voxel covers more than its sparse fringe; inside, -0.0 % coverage "
        "(the next test); each voxel's occupied box (extent=True) brings it within, the test "
        "after; docs/fidelity.md")))])
def test_default_model_on_flake_clouds_within_2pct(ratio_cloud_runs, cloud, view):
    m = ratio_cloud_runs[cloud, view]
    assert abs(m["luminance_bias_pct"]) <= 2.0 and abs(m["alpha_bias_pct"]) <= 2.0, m


def test_occupied_boxes_bring_the_fringe_within_2pct(ratio_cloud_runs):
    """The horizontal 0.33 cloud from the top baked with each voxel's occupied box
    (core.subvoxel, ``extent=True``): its outer voxels' coverage lies where their pieces are,
    not over the fringe. Measured +1.4 % / +0.8 % (without: +3.8 / +2.7)."""
    m = ratio_cloud_runs["horizontal 0.33", "top extent"]
    assert abs(m["luminance_bias_pct"]) <= 2.0 and abs(m["alpha_bias_pct"]) <= 2.0, m


@pytest.mark.parametrize("cloud", ["random 0.33", "horizontal 0.1", "horizontal 0.33"])
def test_default_model_on_flake_clouds_inside_the_outer_voxels_within_2pct(ratio_cloud_runs,
                                                                           cloud):
    """The top view without the grid's outermost voxel columns, where a voxel holds part of
    the cloud's fringe (flakes poking beyond their centres' box) smeared over it: the flakes'
    own correlation, measured apart from the grid's boundary. Horizontal 0.33: +1.7 % / +0.0 %
    (the whole image: +3.8 % / +2.7 %)."""
    m = ratio_cloud_runs[cloud, "top inside"]
    assert abs(m["luminance_bias_pct"]) <= 2.0 and abs(m["alpha_bias_pct"]) <= 2.0, m
