"""The correlated model's occupied box per voxel (core.subvoxel; docs/method.md section 6.0,
item 6; baked with ``extent=True``): exact synthetic cases of the bake's box, its storage, the
renderer's box and chord."""
from __future__ import annotations

import numpy as np
import pytest

from core import subvoxel
from core.bake import bake as _bake
from core.grid import Grid
from core.mesh import Material, Mesh
from core.render import render

WHITE = [Material("white", kd=(0.8,) * 3, two_sided=True)]


def bake(mesh, grid):
    return _bake(mesh, grid, extent=True)


def test_the_default_bake_stores_no_boxes():
    """Off by default (docs/fidelity.md: the sample tree's far view): no box, no moments."""
    tex = _bake(_rects([(0.2, 0.6, 0.1, 0.9)], 0.3), Grid((0, 0, 0), 1.0, (1, 1, 1))).texture
    assert tex.correlation is not None and tex.correlation.extent is None


def _rects(rects, z):
    """Horizontal rectangles (x0, x1, y0, y1) at height z, two triangles each."""
    v, f = [], []
    for k, (x0, x1, y0, y1) in enumerate(rects):
        v += [[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]]
        f += [[4 * k, 4 * k + 1, 4 * k + 2], [4 * k, 4 * k + 2, 4 * k + 3]]
    return Mesh(np.array(v, float), np.array(f), None, None, WHITE)


def test_one_rectangle_occupies_exactly_its_own_box():
    """A uniform rectangle's moments box is the rectangle: per axis mean +- sqrt(3 var), var =
    w^2 / 12, and its plane (zero width) along its normal."""
    tex = bake(_rects([(0.2, 0.6, 0.1, 0.9)], 0.3), Grid((0, 0, 0), 1.0, (1, 1, 1))).texture
    np.testing.assert_allclose(tex.correlation.extent[0], [[0.2, 0.6], [0.1, 0.9], [0.3, 0.3]],
                               atol=1e-9)


def test_two_sheets_scatter_is_bessel_corrected():
    """Two equal squares (two sheets) of side a centred at x = 0.3 and 0.7: the sheets' own
    variance a^2 / 12 plus their scatter 0.04 times n / (n - 1) = 2 (the effective number of
    sheets, (sum S)^2 / sum S^2 = 2): half-width sqrt(3 (a^2 / 12 + 0.08))."""
    a = 0.1
    mesh = _rects([(0.3 - a / 2, 0.3 + a / 2, 0.45, 0.55), (0.7 - a / 2, 0.7 + a / 2, 0.45, 0.55)],
                  0.5)
    ext = bake(mesh, Grid((0, 0, 0), 1.0, (1, 1, 1))).texture.correlation.extent[0]
    half = np.sqrt(3.0 * (a * a / 12 + 0.08))
    np.testing.assert_allclose(ext[0], [0.5 - half, 0.5 + half], atol=1e-9)
    # along y both lie at the same place: their own extent only
    np.testing.assert_allclose(ext[1], [0.45, 0.55], atol=1e-9)


def test_the_box_reaches_a_face_whose_neighbour_is_active():
    """Two rectangles (two sheets) in two voxels side by side, x in [0.2, 0.9] and [1.3, 1.8]:
    where the pieces end at an empty neighbour or the grid's edge the box ends with them,
    across the shared face (an active neighbour) it reaches the face. One rectangle across
    both voxels is one main sheet going on into the neighbour: its run places it (the
    renderer's continuity), and its voxels' boxes are the whole voxels."""
    grid = Grid((0, 0, 0), 1.0, (2, 1, 1))
    ext = bake(_rects([(0.2, 0.9, 0.1, 0.9), (1.3, 1.8, 0.1, 0.9)], 0.3), grid).texture \
        .correlation.extent
    np.testing.assert_allclose(ext[:, 0], [[0.2, 1.0], [0.0, 0.8]], atol=1e-9)
    np.testing.assert_allclose(ext[:, 1], [[0.1, 0.9]] * 2, atol=1e-9)
    ext = bake(_rects([(0.2, 1.5, 0.1, 0.9)], 0.3), grid).texture.correlation.extent
    np.testing.assert_array_equal(ext, [[[0.0, 1.0]] * 3] * 2)


def test_face_neighbours_equal_a_loop_over_the_neighbours():
    rng = np.random.default_rng(2)
    dims = (4, 5, 3)
    voxels = np.flatnonzero(rng.random(int(np.prod(dims))) < 0.4)
    got = subvoxel.face_neighbours(voxels, dims)
    main = rng.integers(0, 3, len(voxels))
    cont = subvoxel.main_continues(voxels, dims, main)
    row_of = {int(v): i for i, v in enumerate(voxels)}
    for row, lin in enumerate(voxels):
        ijk = np.unravel_index(lin, dims)
        same = False
        for k in range(3):
            for side, step in ((0, -1), (1, 1)):
                nb = list(ijk)
                nb[k] += step
                inside = 0 <= nb[k] < dims[k]
                want = row_of.get(int(np.ravel_multi_index(nb, dims)), -1) if inside else -1
                assert got[row, k, side] == want, (lin, k, side)
                same |= want >= 0 and main[want] == main[row]
        assert cont[row] == same
    np.testing.assert_array_equal(subvoxel.bounded_faces(voxels, dims), got < 0)


def test_extent_codes_round_to_nearest_and_are_checked():
    rng = np.random.default_rng(3)
    lo = rng.random((50, 3))
    ext = np.stack([lo, lo + (1 - lo) * rng.random((50, 3))], -1)
    back = subvoxel.decode(subvoxel.encode(ext))
    assert np.abs(back - ext).max() <= 0.5 / subvoxel.EXTENT_CODES + 1e-12
    assert np.all(back[..., 1] >= back[..., 0])
    assert subvoxel.encode(np.array([[[0.0, 1.0]] * 3]))[0].tolist() == [0xF0] * 3
    with pytest.raises(ValueError, match="corr_extent"):
        subvoxel.decode(np.array([[0x0F, 0xF0, 0xF0]], np.uint8))


def test_view_boxes_keep_the_voxels_transmittance():
    """Toward an axis every ray crossing the box has the same chord, so the voxel's mean
    transmittance is exact: (1 - A_box) + A_box exp(-c w) = exp(-sigma / A); the whole voxel
    gives back sigma; a box too small for the coverage grows until its shadow holds it."""
    view = np.array([[0.0, 0.0, 1.0]] * 3)
    ext = np.array([[[0.1, 0.6], [0.2, 0.9], [0.3, 0.5]], [[0, 1]] * 3,
                    [[0.45, 0.55], [0.45, 0.55], [0.4, 0.6]]], float)
    sigma = np.array([0.2, 0.7, 2.0])
    lo, hi, c = subvoxel.view_boxes(ext, view, sigma)
    area = (hi - lo)[:, 0] * (hi - lo)[:, 1]
    mean_t = 1.0 - area + area * np.exp(-c * (hi - lo)[:, 2])
    np.testing.assert_allclose(mean_t, np.exp(-sigma), rtol=1e-9)
    np.testing.assert_allclose(c[1], sigma[1], rtol=1e-12)
    np.testing.assert_allclose(lo[0], ext[0, :, 0], atol=1e-12)
    # the third box (0.01 of the cross-section) could not hold coverage 0.86: it grew
    assert area[2] >= -np.expm1(-sigma[2]) / (1.0 - subvoxel.T_BOX_MIN) - 1e-4
    assert area[2] < 0.9


def test_box_chord_equals_a_brute_force_sampling():
    rng = np.random.default_rng(5)
    R = 400
    e0 = rng.random((R, 3))
    d = rng.normal(size=(R, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:20, 1] = 0.0  # rays along a face plane
    d[:20] /= np.linalg.norm(d[:20], axis=1, keepdims=True)
    seg = rng.random(R) * 1.5
    lo = rng.random((R, 3)) * 0.5
    hi = lo + rng.random((R, 3)) * 0.5
    a, length = subvoxel.box_chord(e0, d, seg, lo, hi)
    s = (np.arange(4000) + 0.5) / 4000
    pts = e0[:, None] + d[:, None] * (s[None, :, None] * seg[:, None, None])
    inside = np.all((pts >= lo[:, None]) & (pts <= hi[:, None]), axis=2)
    np.testing.assert_allclose(length, inside.mean(axis=1) * seg, atol=2e-3)
    first = np.where(inside.any(axis=1), inside.argmax(axis=1), 0)
    hit = length > 1e-2
    np.testing.assert_allclose(a[hit], (s[first[hit]] * seg[hit]), atol=2e-3)


def test_a_sheet_over_half_a_voxel_covers_that_half():
    """A horizontal sheet over x < 0.5 of a single voxel, seen from above: its voxel's coverage
    (0.49: its clumping index's stored code) lies where the sheet is (alpha 0.98 there, 0
    beside it), not smeared over the voxel (0.49 everywhere, as without the box): the same
    mean."""
    import core.render as R

    tex = bake(_rects([(0.0, 0.5, 0.0, 1.0)], 0.5), Grid((0, 0, 0), 1.0, (1, 1, 1))).texture
    scene = {"camera": {"type": "orthographic", "location": [0.5, 0.5, 3.0],
                        "look_at": [0.5, 0.5, 0.5], "up": [0, 1, 0], "ortho_scale": 1.0,
                        "resolution": [8, 8]},
             "lights": [{"type": "sun", "direction": [0.0, 0.0, 1.0], "strength": 1.0}],
             "world": [0, 0, 0]}
    alpha = render(tex, scene)[..., 3]
    assert alpha[:, :4].min() > 0.95 and alpha[:, 4:].max() < 1e-6
    saved = R.CORRELATION_TERMS
    R.CORRELATION_TERMS = tuple(t for t in saved if t != "extent")
    try:
        smeared = render(tex, scene)[..., 3]
    finally:
        R.CORRELATION_TERMS = saved
    np.testing.assert_allclose(smeared, 0.5, atol=0.02)
    assert alpha.mean() == pytest.approx(smeared.mean(), rel=1e-5)


def test_extent_survives_save_and_load(tmp_path):
    from core import store

    tex = bake(_rects([(0.2, 0.9, 0.1, 0.9), (1.3, 1.8, 0.1, 0.9)], 0.3),
               Grid((0, 0, 0), 1.0, (2, 1, 1))).texture
    store.save(str(tmp_path / "t"), tex)
    back = store.load(str(tmp_path / "t"))
    np.testing.assert_allclose(back.correlation.extent, tex.correlation.extent,
                               atol=0.5 / subvoxel.EXTENT_CODES)


def test_a_file_with_a_bad_box_code_is_refused_as_a_format_error(tmp_path, monkeypatch):
    """A corr_extent code whose upper bound is below its lower: the file's one-line
    FormatError (what the CLI and the add-on print), from load and from info alike."""
    from core import store
    from core.errors import FormatError

    tex = bake(_rects([(0.2, 0.9, 0.1, 0.9), (1.3, 1.8, 0.1, 0.9)], 0.3),
               Grid((0, 0, 0), 1.0, (2, 1, 1))).texture
    monkeypatch.setattr(subvoxel, "encode", lambda e: np.full((len(e), 3), 0x0F, np.uint8))
    store.save(str(tmp_path / "t"), tex)
    monkeypatch.undo()
    for read in (store.load, store.info):
        with pytest.raises(FormatError, match="corr_extent"):
            read(str(tmp_path / "t"))


def test_the_bake_estimate_counts_the_pieces_moments_the_boxes_keep():
    """With extent=True the clip keeps every piece's centroid and second moments (core.bake:
    the boxes read them), untextured meshes too: core.budget charges them as it does for a
    textured mesh's lookup."""
    from core import budget
    from core.bake import BakeSettings
    from core.samples import make_tree

    mesh = make_tree(seed=0, polygons=2000)
    grid = Grid.from_bounds(*mesh.bounds(), 16)
    assert not mesh.textured and mesh.colors is None
    pieces, plain = budget.bake_phases(mesh, grid, BakeSettings())
    _, boxed = budget.bake_phases(mesh, grid, BakeSettings(extent=True))
    assert boxed["clip"] - plain["clip"] >= pieces * budget.CLIP_MOMENT_BYTES * 0.999
