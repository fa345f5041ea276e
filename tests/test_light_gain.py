"""core.light_gain: the Directional Volume's per-voxel light gain (the correlated model's light
over the independent scatterers' that a Cycles volume's shadow rays see)."""
import numpy as np
import pytest

from core import light_gain
from core.bake import bake
from core.grid import Grid
from core.mesh import Material, Mesh
from core.render import light_transmittance
from core.samples import make_flakes, make_tree
from core.scene import Light


def _wall(z=0.5):
    """A white two-sided square filling a unit voxel's cross-section at height z."""
    v = np.array([[0, 0, z], [1, 0, z], [1, 1, z], [0, 1, z]], dtype=float)
    return Mesh(v, np.array([[0, 1, 2], [0, 2, 3]]), None, None,
                [Material("white", kd=(1.0, 1.0, 1.0), two_sided=True)])


def test_a_wall_lit_along_its_normal_gets_back_its_self_shadow():
    """The plain model shadows a wall filling its voxel by its own half depth, e^-1/2; the
    correlated one lights it by its front-most share (~1: its own sheet does not shadow it).
    The gain is their ratio: times Cycles' independent light, the wall is lit whole."""
    tex = bake(_wall(), Grid((0, 0, 0), 1.0, (1, 1, 1))).texture
    g = light_gain.log_gains(tex)
    dirs = light_gain.directions()
    for k in (2, 5):  # +z, -z: the wall's two faces
        sun = Light("sun", direction=tuple(dirs[k]), strength=1.0)
        plain = light_transmittance(bake(_wall(), Grid((0, 0, 0), 1.0, (1, 1, 1)),
                                         model="plain").texture, sun)
        assert plain[0] == pytest.approx(np.exp(-0.5), rel=1e-3)
        lit = np.exp(g[0, k]) * plain[0]
        assert 0.97 < lit <= 1.0 + 1e-6, lit


def test_a_plain_bake_has_no_gain():
    mesh = make_flakes(300, "random", seed=1)
    lo, hi = mesh.bounds()
    tex = bake(mesh, Grid.from_bounds(lo, hi, 4), model="plain").texture
    grids = light_gain.light_grids(tex)
    assert set(grids) == set(light_gain.GRIDS)
    assert all(a.dtype == np.float32 and np.all(a == 0) for a in grids.values())


def test_gains_brighten_a_tree_from_above_and_interpolate_between_directions():
    """On the sample tree the correlated model lights the crown more than independent
    scatterers (docs/fidelity.md: +21 points of luminance from its light terms), so the gains
    toward the sky are mostly positive; interpolated toward a lattice direction the gain is
    dominated by that direction's own (its weight 1 against 0.037 for each neighbour)."""
    mesh = make_tree(seed=0)
    lo, hi = mesh.bounds()
    tex = bake(mesh, Grid.from_bounds(lo, hi, 24)).texture
    g = light_gain.log_gains(tex)
    assert g.shape == (tex.n_voxels, light_gain.N_DIRECTIONS)
    assert np.all(np.isfinite(g)) and np.abs(g).max() <= light_gain.MAX_LOG_GAIN
    up = g[:, 2]  # measured: median 0.045, 90th percentile 0.34, 67 % positive
    assert np.median(up) > 0.02 and np.percentile(up, 90) > 0.2 and (up > 0).mean() > 0.6
    got = light_gain.interpolate(g, (0.0, 0.0, 1.0))
    w = np.array([1.0] + [3.0 ** -3] * 4)
    want = (g[:, [2, 6, 8, 10, 12]] @ w) / w.sum()
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
