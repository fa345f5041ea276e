"""core.shells: thin two-layer shells count once, whatever their triangulation; crossing
cards and thick walls do not pair; the bake reports the double layers."""
import numpy as np
import pytest

from core.bake import bake
from core.grid import Grid
from core.mesh import Material, Mesh
from core.shells import clipped_area, find_shells
from core.tolerances import SHELL_GAP_VOXEL

H = 0.1  # voxel edge of the grids below


def _shells(mesh, h=H, two_sided=True):
    return find_shells(mesh, mesh.face_geometry(), h, np.array([two_sided] * len(mesh.materials)))


def _quad_layers(offset, back_split="other", n=1, size=1.0):
    """A square of ``n`` x ``n`` quads at z = 0 facing +Z, and a back layer at z = offset
    facing -Z whose quads are split along the other diagonal (or the same one)."""
    xs = np.linspace(0, size, n + 1)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    grid = np.stack([X.ravel(), Y.ravel()], 1)
    front = np.column_stack([grid, np.zeros(len(grid))])
    back = np.column_stack([grid, np.full(len(grid), offset)])
    V = np.vstack([front, back])
    nv = len(grid)
    faces = []
    for i in range(n):
        for j in range(n):
            a, b, c, d = i * (n + 1) + j, (i + 1) * (n + 1) + j, (i + 1) * (n + 1) + j + 1, i * (n + 1) + j + 1
            faces += [[a, b, c], [a, c, d]]  # front: diagonal a-c, normal +Z
            if back_split == "other":
                faces += [[nv + a, nv + d, nv + b], [nv + b, nv + d, nv + c]]  # diagonal b-d, -Z
            else:
                faces += [[nv + a, nv + c, nv + b], [nv + a, nv + d, nv + c]]
    return Mesh(V, np.array(faces))


def test_clipped_area_of_triangles():
    t = np.array([[[0, 0], [1, 0], [0, 1]]], float)
    assert clipped_area(t, t)[0] == pytest.approx(0.5)
    assert clipped_area(t + [0.5, 0.0], t)[0] == pytest.approx(0.125)  # a corner triangle
    assert clipped_area(t + [2.0, 0.0], t)[0] == 0.0
    big = np.array([[[-5, -5], [5, -5], [0, 5]]], float)
    assert clipped_area(big, t)[0] == pytest.approx(0.5)  # the clip triangle inside
    assert clipped_area(t[:, ::-1], t)[0] == pytest.approx(0.5)  # subject winding is free


def test_quad_split_along_the_other_diagonal_counts_once():
    """Front split along one diagonal, back along the other, the layers 0.01 voxel apart:
    each triangle overlaps two of the other layer by half of its area each."""
    m = _quad_layers(0.01 * H, "other", n=3, size=0.3)
    sh = _shells(m)
    np.testing.assert_allclose(sh.weight, 0.5, atol=1e-12)
    assert sh.faces == m.n_faces
    assert sh.area == pytest.approx(0.3 * 0.3, rel=1e-9)


def test_leaf_slab_of_002_voxel_bakes_like_one_two_sided_leaf():
    """A leaf slab 0.02 voxel thick (a top layer and a bottom layer, triangulated along
    different diagonals) registers the same density as one two-sided leaf halfway between."""
    t = 0.02 * H
    size = 0.35
    slab = _quad_layers(t, "other", n=4, size=size)
    xs = np.linspace(0, size, 5)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    V = np.column_stack([X.ravel(), Y.ravel(), np.full(25, t / 2)])
    f = []
    for i in range(4):
        for j in range(4):
            a, b, c, d = i * 5 + j, (i + 1) * 5 + j, (i + 1) * 5 + j + 1, i * 5 + j + 1
            f += [[a, b, c], [a, c, d]]
    single = Mesh(V, np.array(f))
    grid = Grid((-0.05, -0.05, -0.15), H, (6, 6, 3))  # the leaf inside a voxel layer
    dirs = np.array([[0, 0, 1.0], [0, 0, -1.0], [0.6, 0, 0.8], [0, -0.8, -0.6]])
    for kind in ("isotropic", "basic", "improved"):
        a = bake(slab, grid, kind=kind)
        b = bake(single, grid, kind=kind)
        assert a.stats["double_layer_faces"] == slab.n_faces
        np.testing.assert_array_equal(a.texture.voxels, b.texture.voxels)
        np.testing.assert_allclose(a.texture.density(dirs), b.texture.density(dirs), rtol=1e-6, atol=1e-9)
        # without the shell detection it is twice as dense
        c = bake(slab, grid, kind=kind, shells=False)
        np.testing.assert_allclose(c.texture.density(dirs), 2 * b.texture.density(dirs), rtol=1e-6, atol=1e-9)


def test_crossing_cards_are_not_merged():
    """Two cards crossing in an X (90 degrees) and two crossing at 10 degrees, both through
    one line: neither pair is a shell."""
    for angle in (90.0, 170.0):
        a = np.radians(angle)
        card = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], float) * 0.2
        rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        V = np.vstack([card, card @ rot.T])
        F = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
        sh = _shells(Mesh(V, F))
        assert sh.faces == 0 and np.all(sh.weight == 1.0), angle


def test_thick_wall_and_one_sided_layers_stay():
    thick = _quad_layers(2 * SHELL_GAP_VOXEL * H, n=2, size=0.2)
    assert _shells(thick).faces == 0
    thin = _quad_layers(0.01 * H, n=2, size=0.2)
    assert _shells(thin, two_sided=False).faces == 0  # one-sided layers already count once


def test_partial_overlap_is_measured():
    """The back layer shifted by half a quad sideways: only the overlapping half of each
    layer loses half its weight (area-weighted: the overlap counts once)."""
    front = _quad_layers(0.01 * H, n=1, size=0.2)
    V = front.vertices.copy()
    V[4:, 0] += 0.1  # back layer shifted by half its width
    m = Mesh(V, front.faces)
    sh = _shells(m)
    A = m.face_areas()
    assert sh.area == pytest.approx(0.1 * 0.2, rel=1e-9)
    assert (A * sh.weight).sum() == pytest.approx(A.sum() - 0.1 * 0.2, rel=1e-9)


def test_matches_brute_force_on_random_leaves():
    """Random small leaves, some with a back layer (its own triangulation, a random offset
    below the gap), some crossing: the candidate search finds every pair a brute-force
    all-pairs check finds."""
    rng = np.random.default_rng(3)
    meshes = []
    for k in range(60):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        u = np.cross(n, [0.3, 0.5, 0.8])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        c = rng.uniform(0, 0.5, 3)
        s = rng.uniform(0.01, 0.08)
        quad = np.array([c + s * (x * u + y * v) for x, y in ((0, 0), (1, 0), (1, 1), (0, 1))])
        F = [[0, 1, 2], [0, 2, 3]]
        if k % 2 == 0:
            back = quad + n * rng.uniform(-0.05, 0.05) * H + rng.uniform(-0.3, 0.3) * s * u
            quad = np.vstack([quad, back])
            F += [[4, 7, 5], [5, 7, 6]]
        meshes.append(Mesh(quad, np.array(F)))
    m = Mesh.concatenate(meshes)
    sh = _shells(m)
    # brute force: every pair, the same tests
    from core.shells import overlap_area
    from core.tolerances import SHELL_ANGLE_DEG

    g = m.face_geometry()
    tri = m.triangles()
    i, j = np.triu_indices(m.n_faces, 1)
    cos_tol = np.cos(np.radians(SHELL_ANGLE_DEG))
    c = tri.mean(axis=1)
    opp = np.einsum("pk,pk->p", g.normal[i], g.normal[j]) < -cos_tol

    def dist(a, b):
        return np.abs(np.einsum("pck,pk->pc", tri[a] - c[b][:, None], g.normal[b])).max(axis=1)

    ok = opp & (dist(i, j) <= SHELL_GAP_VOXEL * H) & (dist(j, i) <= SHELL_GAP_VOXEL * H)
    o = np.zeros(len(i))
    o[ok] = overlap_area(tri[i[ok]], g.normal[i[ok]], tri[j[ok]])
    cov = np.bincount(i, o, m.n_faces) + np.bincount(j, o, m.n_faces)
    want = 1 - 0.5 * np.minimum(cov / g.area, 1)
    assert sh.faces > 20
    np.testing.assert_allclose(sh.weight, want, atol=1e-12)


def test_bake_json_reports_double_layers(cli, tmp_path):
    import json

    from core.meshio import write_obj

    path = write_obj(_quad_layers(0.01 * H, "other", n=2, size=0.2), tmp_path / "leaf.obj")
    out = tmp_path / "leaf"
    for extra, faces in (((), 16), (("--no-shells",), 0)):
        r = cli("bake", str(path), "--out", str(out), "--resolution", "4", "--json", *extra)
        assert r.returncode == 0, r.stderr
        got = json.loads(r.stdout)
        assert got["double_layer_faces"] == faces
        assert got["double_layer_area"] == pytest.approx(0.04 if faces else 0.0, rel=1e-9)
