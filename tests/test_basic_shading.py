"""The basic type's density and emission describe the same micro-surfaces, for any normal
(core.textures.basic): single flakes along the axes, horizontal flakes seen from the side."""
import numpy as np
import pytest

from bench.compare import LUMA, bake_type, render_texture
from core.bake import bake
from core.grid import Grid
from core.mesh import Material, Mesh
from core.samples import make_flakes
from core.shading import INV_PI

AXES = np.vstack([np.eye(3), -np.eye(3)])
KD = (0.6, 0.5, 0.4)


def _flake(normal, two_sided=False):
    """A small square at the centre of a unit voxel facing ``normal``."""
    n = np.asarray(normal, float)
    u = np.cross(n, [0.3, 0.5, 0.7])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    c = np.full(3, 0.5)
    V = np.array([c + 0.1 * (x * u + y * v) for x, y in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    return Mesh(V, [[0, 1, 2], [0, 2, 3]], None, None, [Material(kd=KD, two_sided=two_sided)])


def _dirs(n=400, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return np.vstack([AXES, d / np.linalg.norm(d, axis=1, keepdims=True)])


GRID = Grid((0.0, 0.0, 0.0), 1.0, (1, 1, 1))


@pytest.mark.parametrize("axis", range(6))
def test_axis_flake_with_the_axes_set_is_exact(axis):
    """basic:6 holds the axes: a flake along one is registered whole on it, so emission is
    exactly density x the flake's own radiance, toward every view that sees it."""
    N = AXES[axis]
    tex = bake(_flake(N), GRID, kind="basic", points=6).texture
    V = _dirs()
    L = np.broadcast_to(N, V.shape)  # lit head-on
    E = np.ones((len(V), 3))
    rad = tex.radiance(V, L, E)
    rho = tex.density_at(V)
    want = rho[:, None] * np.array(KD) * INV_PI
    np.testing.assert_allclose(rad, want, rtol=1e-12, atol=1e-15)
    # seen from behind (one-sided), nothing
    assert np.all(rho[V @ N <= 0] == 0) and np.all(rad[V @ N <= 0] == 0)


@pytest.mark.parametrize("axis", range(6))
@pytest.mark.parametrize("n_dirs", [24, 26, 42])
def test_axis_flake_is_never_black_where_it_has_density(axis, n_dirs):
    """With any direction set (24: none on an axis) a flake lit head-on emits toward every
    view where its interpolated density is not zero and nowhere else, never more than its
    own radiance, and close to it where the flake faces the view (the snapped sphere left
    the density of +-Z flakes without any facet seen and lit at once).

    Measured emission / (density x the flake's radiance), density-weighted over 406 views:
    0.91-0.95 (24), 0.98 (26), 0.99 (42); its minimum within 60 degrees of the normal 0.89,
    0.98, 0.99. Grazing views see the spread facets that lean farthest from the light."""
    N = AXES[axis]
    tex = bake(_flake(N), GRID, kind="basic", points=n_dirs).texture
    V = _dirs()
    E = np.ones((len(V), 3))
    rho = tex.density_at(V)
    rad = tex.radiance(V, np.broadcast_to(N, V.shape), E)
    has = rho > 0
    assert has.sum() > 150
    assert np.all(rad[has] @ LUMA > 0) and np.all(rad[~has] == 0)
    ratio = rad[has] @ LUMA / (rho[has] * (np.array(KD) @ LUMA) * INV_PI)
    assert ratio.max() <= 1.0 + 1e-12  # none is lit more than head-on
    assert (ratio * rho[has]).sum() / rho[has].sum() > 0.9
    assert ratio[V[has] @ N > 0.5].min() > 0.85


def test_two_sided_horizontal_flake_lit_from_above_seen_from_the_side():
    """The issue's case: a horizontal two-sided flake, sun overhead, eye nearly level all
    around (basic:24): emission per density against the flake's radiance. Measured min /
    mean: 0.22 / 0.58 at 5 degrees up, 0.54 / 0.72 at 10, 0.77 / 0.88 at 20, 0.90 / 0.92
    at 30 (the snapped sphere: 0 at all four)."""
    tex = bake(_flake([0, 0, 1.0], two_sided=True), GRID, kind="basic", points=24).texture
    az = np.radians(np.arange(0, 360, 15))
    for el, least, mean in ((5, 0.2, 0.5), (10, 0.5, 0.7), (20, 0.75, 0.85), (30, 0.85, 0.9)):
        e = np.radians(el)
        V = np.column_stack([np.cos(az) * np.cos(e), np.sin(az) * np.cos(e), np.full(len(az), np.sin(e))])
        rho = tex.density_at(V)
        rad = tex.radiance(V, np.broadcast_to([0, 0, 1.0], V.shape), np.ones((len(V), 3)))
        ratio = rad @ LUMA / (rho * (np.array(KD) @ LUMA) * INV_PI)
        assert ratio.min() > least and ratio.mean() > mean, (el, ratio.min(), ratio.mean())
        assert ratio.max() <= 1.0 + 1e-12


@pytest.fixture(scope="module")
def horizontal_cloud():
    return make_flakes(10000, "horizontal", seed=2, edge=0.01)


def _ortho(elevation_deg, res=64):
    e = np.radians(elevation_deg)
    v = np.array([0.0, -np.cos(e), np.sin(e)])
    up = [0, 1, 0] if abs(v[2]) > 0.99 else [0, 0, 1]
    return {"camera": {"type": "orthographic", "location": (3.0 * v).tolist(), "look_at": [0, 0, 0],
                       "up": up, "ortho_scale": 1.45, "resolution": [res, res]},
            "lights": [{"type": "sun", "direction": [0.3, -0.5, 0.8], "strength": 3.0}],
            "world": [0, 0, 0]}


@pytest.mark.parametrize("elevation,tol", [(30, 0.08), (10, 0.35)])
def test_horizontal_flakes_from_the_side_against_improved(horizontal_cloud, elevation, tol):
    """A cloud of horizontal flakes rendered at 30 and 10 degrees elevation: basic:24's mean
    luminance within the stated share of improved:24's (whose normals are exact; it is within
    1 % of Cycles here, tests/test_fidelity.py's conventions). Measured: -5 % at 30 degrees
    and -26 % at 10 degrees (the snapped sphere: -57 % and -100 %): the spread facets of the
    underside lean into view at grazing angles, unlit."""
    scene = _ortho(elevation)
    lum = {}
    for t in ("basic:24", "improved:24"):
        kind, _, pts = t.partition(":")
        img = render_texture(bake_type(horizontal_cloud, kind, int(pts), 20).texture, scene)
        lum[t] = float((img[..., :3] @ LUMA).mean())
    assert lum["basic:24"] == pytest.approx(lum["improved:24"], rel=tol), lum
