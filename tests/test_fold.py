"""The correlated bake folds the pieces beyond a voxel's K points into their nearest kept
point (core.textures.improved.fold_rest); the plain model keeps the method's remainder."""
from __future__ import annotations

import numpy as np
import pytest

from core.bake import bake
from core.grid import Grid
from core.mesh import Material, Mesh


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def triangle(normal, area, centre):
    """A triangle of ``area`` at ``centre`` whose winding gives ``normal``."""
    n = unit(normal)
    a = unit(np.cross(n, [0.3, 0.5, 0.8]))
    b = np.cross(n, a)
    r = np.sqrt(4 * area / (3 * np.sqrt(3)))  # an equilateral triangle's circumradius
    ang = np.radians([90, 210, 330])
    return np.asarray(centre) + r * (np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b)


def one_voxel_mesh(faces, materials):
    """``faces``: (normal, area, material); every triangle inside the unit voxel [0, 1]^3."""
    v = np.concatenate([triangle(n, A, (0.5, 0.5, 0.5)) for n, A, _ in faces])
    f = np.arange(len(v)).reshape(-1, 3)
    return Mesh(v, f, material=np.array([m for _, _, m in faces], np.int32), materials=materials)


GRID = Grid((0.0, 0.0, 0.0), 1.0, (1, 1, 1))
UP, SIDE = unit([0, 0, 1]), unit([1, 0, 0])
TILT = unit([np.sin(np.radians(10)), 0, np.cos(np.radians(10))])  # 10 deg from UP


def test_a_piece_beyond_K_joins_its_nearest_point_with_its_area_and_normal():
    mats = [Material("leaf", kd=(0.5, 0.5, 0.5), two_sided=True)]
    # three normals, K = 2: the smallest (TILT, 0.05) is nearest UP; facing down (-TILT) it
    # joins UP too, turned to UP's side (two-sided)
    for rest in (TILT, -TILT):
        mesh = one_voxel_mesh([(UP, 0.2, 0), (SIDE, 0.1, 0), (rest, 0.05, 0)], mats)
        plain = bake(mesh, GRID, points=2, model="plain", shells=False).texture
        fold = bake(mesh, GRID, points=2, model="correlated", shells=False).texture
        # the method's remainder: the piece's area, two-sided counting twice
        assert plain.rS[0] == pytest.approx(2 * 0.05, rel=1e-9)
        assert fold.rS[0] == 0.0
        order = np.argsort(-fold.S)
        np.testing.assert_allclose(fold.S[order], [0.25, 0.1], rtol=1e-9)
        want = unit(0.2 * UP + 0.05 * TILT)
        np.testing.assert_allclose(fold.normal[order[0]], want, atol=1e-4)  # 16-bit octahedral
        np.testing.assert_allclose(np.abs(fold.normal[order[1]] @ SIDE), 1.0, atol=1e-6)
        # the area is kept: the mean density over all directions, S / 2 each side
        assert fold.total_area()[0] == pytest.approx(plain.total_area()[0], rel=1e-9)


def test_a_piece_of_another_material_or_facing_away_stays_the_remainder():
    mats = [Material("a", kd=(0.5, 0.5, 0.5), two_sided=True),
            Material("b", kd=(0.2, 0.2, 0.2), two_sided=True),
            Material("shell", kd=(0.3, 0.3, 0.3), two_sided=False)]
    # material 1's only piece is beyond K: no kept point of its material, so it stays the
    # remainder; a one-sided piece facing away from its material's kept point stays too
    mesh = one_voxel_mesh([(UP, 0.3, 0), (SIDE, 0.2, 0), (UP, 0.01, 1),
                           (UP, 0.25, 2), (-TILT, 0.02, 2)], mats)
    fold = bake(mesh, GRID, points=3, model="correlated", shells=False).texture
    assert fold.rS[0] == pytest.approx(2 * 0.01 + 0.02, rel=1e-9)
    np.testing.assert_allclose(np.sort(fold.S), [0.2, 0.25, 0.3], rtol=1e-9)


def test_the_remainder_colour_is_kept_by_the_points_it_joins():
    # one textured material: the left half of the image white, the right half 0.25 grey
    img = np.ones((8, 64, 4), np.float32)
    img[:, 32:, :3] = 0.25
    mats = [Material("tex", kd=(1.0, 1.0, 1.0), two_sided=True, image=img)]
    v = np.concatenate([triangle(UP, 0.2, (0.5, 0.5, 0.5)), triangle(SIDE, 0.3, (0.5, 0.5, 0.5)),
                        triangle(TILT, 0.1, (0.5, 0.5, 0.5))])
    f = np.arange(9).reshape(3, 3)
    left = [[0.1, 0.4], [0.2, 0.4], [0.15, 0.6]]
    right = [[0.8, 0.4], [0.9, 0.4], [0.85, 0.6]]
    mesh = Mesh(v, f, material=np.zeros(3, np.int32), materials=mats,
                uvs=np.array([left, left, right]))
    fold = bake(mesh, GRID, points=2, model="correlated", shells=False).texture
    i = int(np.argmax(np.abs(fold.normal @ UP)))  # the point the tilted piece joined
    assert fold.S[i] == pytest.approx(0.3, rel=1e-9)
    assert fold.rS[0] == 0.0
    # the S-weighted tint of the white UP face and the grey tilted one
    np.testing.assert_allclose(fold.tint[i], (0.2 * 1.0 + 0.1 * 0.25) / 0.3, rtol=1e-6)


def test_the_fold_does_not_depend_on_its_block_size(monkeypatch):
    import core.textures.improved as improved
    from core.samples import make_tree

    mesh = make_tree(polygons=3000)
    grid = Grid.from_bounds(*mesh.bounds(), 12)
    whole = bake(mesh, grid, points=3).texture
    monkeypatch.setattr(improved, "FOLD_BLOCK", 7)
    blocks = bake(mesh, grid, points=3).texture
    assert whole.S.size == blocks.S.size and np.count_nonzero(whole.rS) < whole.n_voxels
    np.testing.assert_array_equal(whole.S, blocks.S)
    np.testing.assert_array_equal(whole.normal, blocks.normal)
    np.testing.assert_array_equal(whole.rS, blocks.rS)


def test_a_piece_whose_sides_differ_in_colour_is_not_turned_to_a_point():
    """A two-sided piece joins a point facing away from it only when its two sides have one
    colour: turned, its front would show where its back faces (the sample tree's leaves,
    kd_back paler than kd), so such a piece joins a point facing its way or stays the
    remainder (whose colour is the mean of both sides)."""
    mats = [Material("leaf", kd=(0.1, 0.3, 0.05), kd_back=(0.3, 0.5, 0.2), two_sided=True)]
    away = one_voxel_mesh([(UP, 0.2, 0), (SIDE, 0.1, 0), (-TILT, 0.05, 0)], mats)
    fold = bake(away, GRID, points=2, model="correlated", shells=False).texture
    assert fold.rS[0] == pytest.approx(2 * 0.05, rel=1e-9)
    np.testing.assert_allclose(np.sort(fold.S), [0.1, 0.2], rtol=1e-9)
    # facing the point's way, it joins it as before
    toward = one_voxel_mesh([(UP, 0.2, 0), (SIDE, 0.1, 0), (TILT, 0.05, 0)], mats)
    fold = bake(toward, GRID, points=2, model="correlated", shells=False).texture
    assert fold.rS[0] == 0.0
    np.testing.assert_allclose(np.sort(fold.S), [0.1, 0.25], rtol=1e-9)


def test_the_folds_table_covers_only_the_voxels_that_fold():
    """fold_rest's padded (voxel, K) table of kept normals holds only the voxels with groups
    beyond K: a chunk of many one-group voxels and a single crowded one must not cost
    ~580 bytes per voxel at K = 24 (core.budget charges registration per piece and voxel,
    not per voxel and point)."""
    import tracemalloc

    from core.textures.improved import fold_rest

    V, K = 200_000, 24
    rng = np.random.default_rng(1)
    # voxels 0 .. V-2 hold one group each; the last one K kept groups and 10 beyond K
    counts = np.ones(V, np.int64)
    counts[-1] = K + 10
    owner = np.repeat(np.arange(V), counts)
    G = len(owner)
    normal = rng.normal(size=(G, 3))
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    gS = rng.uniform(0.5, 1.0, G)
    g_mat = np.zeros(G, np.int64)
    rest = np.arange(G - 10, G)
    sel = np.arange(G - 10)
    area = gS.sum()
    tracemalloc.start()
    try:
        left = fold_rest(rest, sel, owner, V, gS, normal, g_mat, None, np.array([True]))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(left) < len(rest)  # some groups folded
    assert gS[sel].sum() + gS[left].sum() == pytest.approx(area, rel=1e-12)
    assert peak < 80 * G, peak  # the per-group sums; the (V, K) table was ~580 bytes a voxel
