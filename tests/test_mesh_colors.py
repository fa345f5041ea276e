"""Per-corner colours on the core Mesh (``Mesh.colors``, Blender's colour attributes): they
follow every face operation, are validated, and the bake reads them at each piece's area
centroid (exact for the piece's mean, the colour being linear over the face)."""
from __future__ import annotations

import numpy as np
import pytest

from core.bake import bake
from core.errors import InputError
from core.grid import Grid
from core.mesh import Mesh


def _strip(n=4):
    """n unit quads along x, two triangles each; corner colour red = x / n (a ramp)."""
    xs = np.arange(n + 1, dtype=float)
    v = np.array([[x, y, 0.0] for x in xs for y in (0.0, 1.0)])
    f = []
    for i in range(n):
        a, b, c, d = 2 * i, 2 * i + 2, 2 * i + 3, 2 * i + 1
        f += [[a, b, c], [a, c, d]]
    f = np.array(f)
    colors = np.zeros((len(f), 3, 3))
    colors[..., 0] = v[f][..., 0] / n
    colors[..., 1] = 1.0
    return Mesh(v, f, colors=colors)


def test_colours_follow_face_operations():
    m = _strip()
    idx = np.array([3, 0, 5])
    np.testing.assert_array_equal(m.take_faces(idx).colors, m.colors[idx])
    plain = Mesh(m.vertices, m.faces[:2])
    joined = Mesh.concatenate([plain, m])
    np.testing.assert_array_equal(joined.colors[:2], 1.0)  # no colours: white
    np.testing.assert_array_equal(joined.colors[2:], m.colors)
    assert Mesh.concatenate([plain, plain]).colors is None
    twin = Mesh(m.vertices, np.concatenate([m.faces, m.faces[:1]]),
                colors=np.concatenate([m.colors, m.colors[:1]]))
    merged, dropped = twin.merge_twin_faces()
    assert dropped == 1 and merged.colors.shape == (len(m.faces), 3, 3)


def test_bad_colour_shape_is_one_error():
    m = _strip()
    m.colors = m.colors[:-1]
    with pytest.raises(InputError, match="colors must be"):
        m.validate()


def test_bake_reads_the_colour_ramp_per_voxel():
    m = _strip(4)
    grid = Grid.from_bounds(*m.bounds(), 8)
    tex = bake(m, grid, kind="isotropic").texture
    kd = tex.kd.reshape(-1, 3)
    # voxel centres along x; the ramp's mean over each voxel's pieces is the red at its centre
    ijk = np.column_stack(np.unravel_index(tex.voxels, grid.dims))
    x = grid.origin[0] + grid.h * (ijk[:, 0] + 0.5)
    np.testing.assert_allclose(kd[:, 0], 0.8 * x / 4, atol=1e-9)  # kd 0.8 x the colour
    np.testing.assert_allclose(kd[:, 1], 0.8, atol=1e-12)
    np.testing.assert_array_equal(kd[:, 2], 0.0)


def test_memory_estimate_charges_the_colours():
    """A coloured bake peaks well above the plain one (bench/memory.py's coloured tree): the
    estimate must grow with the colours, or a budget passes a bake that then exceeds it."""
    from core.bake import BakeSettings
    from core.budget import estimate_memory

    mesh = _strip(40)
    grid = Grid.from_bounds(*mesh.bounds(), 32)
    plain = Mesh(mesh.vertices, mesh.faces)
    _, coloured = estimate_memory(mesh, grid, BakeSettings().check())
    _, base = estimate_memory(plain, grid, BakeSettings().check())
    assert coloured > base
