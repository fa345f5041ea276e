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


def _brute_force_weights(m, h=H):
    """Every pair of faces, the module's tests in the module's order: opposite normals, centroids
    within reach_i + reach_j, every corner within the gap of the other's plane, the overlap
    measured on the plane of the pair's face of higher level (lower index within a level)."""
    from core.shells import overlap_area, reach_levels
    from core.tolerances import SHELL_ANGLE_DEG

    g = m.face_geometry()
    tri = m.triangles()
    c = tri.mean(axis=1)
    reach = np.linalg.norm(tri - c[:, None], axis=2).max(axis=1)
    _, level = reach_levels(reach)
    i, j = np.triu_indices(m.n_faces, 1)
    cos_tol = np.cos(np.radians(SHELL_ANGLE_DEG))
    opp = np.einsum("pk,pk->p", g.normal[i], g.normal[j]) < -cos_tol
    near = np.linalg.norm(c[i] - c[j], axis=1) <= reach[i] + reach[j]

    def dist(a, b):
        return np.abs(np.einsum("pck,pk->pc", tri[a] - c[b][:, None], g.normal[b])).max(axis=1)

    ok = opp & near & (dist(i, j) <= SHELL_GAP_VOXEL * h) & (dist(j, i) <= SHELL_GAP_VOXEL * h)
    a, b = i[ok], j[ok]
    swap = level[b] > level[a]
    a, b = np.where(swap, b, a), np.where(swap, a, b)
    o = np.zeros(len(i))
    o[ok] = overlap_area(tri[a], g.normal[a], tri[b])
    cov = np.minimum((np.bincount(i, o, m.n_faces) + np.bincount(j, o, m.n_faces)) / g.area, 1)
    return 1 - 0.5 * cov, int(np.count_nonzero(cov > 0))


def _equals_brute_force(m, h=H):
    """core.shells on ``m``, asserted equal to the brute force in weights and face count."""
    sh = _shells(m, h=h)
    want, faces = _brute_force_weights(m, h=h)
    assert sh.faces == faces
    np.testing.assert_allclose(sh.weight, want, atol=1e-12)
    return sh


def _leaf(rng, n, c, s, tilt=0.0):
    """A square leaf of side ``s`` at ``c`` facing ``n`` (two triangles), tilted by ``tilt``
    radians about one of its edges' directions."""
    u = np.cross(n, [0.3, 0.5, 0.8])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    v = np.cos(tilt) * v + np.sin(tilt) * n
    return np.array([c + s * (x * u + y * v) for x, y in ((0, 0), (1, 0), (1, 1), (0, 1))]), u


def test_matches_brute_force_on_random_leaves():
    """Random small leaves, some with a back layer (its own triangulation, a random offset
    below the gap), some crossing: the candidate search finds every pair a brute-force
    all-pairs check finds."""
    rng = np.random.default_rng(3)
    meshes = []
    for k in range(60):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        quad, u = _leaf(rng, n, rng.uniform(0, 0.5, 3), rng.uniform(0.01, 0.08))
        F = [[0, 1, 2], [0, 2, 3]]
        if k % 2 == 0:
            back = quad + n * rng.uniform(-0.05, 0.05) * H + rng.uniform(-0.3, 0.3) * np.ptp(quad[:, 0]) * u
            quad = np.vstack([quad, back])
            F += [[4, 7, 5], [5, 7, 6]]
        meshes.append(Mesh(quad, np.array(F)))
    assert _equals_brute_force(Mesh.concatenate(meshes)).faces > 20


@pytest.mark.parametrize("blocks", ["default", "tiny"])
def test_fast_search_equals_brute_force_on_shells_cards_and_slabs(monkeypatch, blocks):
    """Leaves of sizes over a factor 30 (several reach levels) in a small box: thin shells
    (a back layer tilted up to a few degrees, shifted, offset below the gap), slabs (a back
    layer beyond the gap), cards crossing at random angles (some 10 degrees off opposite),
    leaves without a back layer; with the search's default blocks and with tiny ones (one
    face's candidates then span several pair blocks). The weights equal a brute-force check
    of every pair."""
    import core.shells as shells

    if blocks == "tiny":
        monkeypatch.setattr(shells, "PAIR_BLOCK", 7)
        monkeypatch.setattr(shells, "QUERY_BLOCK", 5)
    rng = np.random.default_rng(11)
    meshes = []
    for k in range(150):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        s = 0.01 * 30 ** rng.uniform(0, 1)
        quad, u = _leaf(rng, n, rng.uniform(0, 0.4, 3), s)
        F = [[0, 1, 2], [0, 2, 3]]
        kind = k % 5
        if kind in (0, 1, 2):  # shell (0, 1) or slab (2): a reversed back layer
            gap = rng.uniform(-0.09, 0.09) if kind < 2 else rng.choice([-1, 1]) * rng.uniform(0.11, 0.5)
            back, _ = _leaf(rng, n, quad[0] + n * gap * H + rng.uniform(-0.4, 0.4) * s * u, s,
                            tilt=rng.uniform(-1, 1) * (0.5 * H / s if kind == 1 else 0.0))
            quad = np.vstack([quad, back])
            F += [[4, 7, 5], [5, 7, 6]]  # the other diagonal, reversed
        elif kind == 3:  # a card through the leaf's centre, at an angle from opposite
            a = np.radians(rng.choice([10.0, 30.0, 90.0, 170.0]) * rng.uniform(0.9, 1.1))
            w = np.cross(n, u)
            n2 = -(np.cos(a) * n + np.sin(a) * w)
            card, _ = _leaf(rng, n2, quad.mean(axis=0) - 0.5 * s * u, s)
            quad = np.vstack([quad, card])
            F += [[4, 5, 6], [4, 6, 7]]
        meshes.append(Mesh(quad, np.array(F)))
    m = Mesh.concatenate(meshes)
    assert _equals_brute_force(m).faces > 60
    _, level = shells.reach_levels(np.linalg.norm(m.triangles() - m.triangles().mean(1)[:, None], axis=2).max(1))
    assert level.max() >= 3  # the search's levels are exercised


def _crowd(n, seed=0):
    """``n`` random triangles inside one small box: every opposite pair is a candidate."""
    rng = np.random.default_rng(seed)
    tri = 0.5 + 1e-3 * rng.random((n, 3, 3))
    return Mesh(tri.reshape(-1, 3), np.arange(3 * n).reshape(n, 3))


def test_crowd_matches_brute_force_and_stays_within_its_memory_bound():
    """A crowd of tiny triangles in one voxel (all pairs within the gap: the candidate pairs
    grow with the square of the faces): the weights equal the brute force, and the search's
    traced peak stays below core.shells.search_bytes, which does not grow with the pairs."""
    import tracemalloc

    from core.shells import search_bytes

    m = _crowd(600)
    want, faces = _brute_force_weights(m, h=1.0)
    tracemalloc.start()
    try:
        sh = _shells(m, h=1.0)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert sh.faces == faces > 100
    np.testing.assert_allclose(sh.weight, want, atol=1e-12)
    bound = search_bytes(m, m.face_geometry(), np.array([True]))
    assert peak <= bound
    # twice the faces: four times the pairs, the bound about twice (its block is a constant)
    m2 = _crowd(1200, seed=1)
    assert search_bytes(m2, m2.face_geometry(), np.array([True])) < 1.2 * bound


def test_single_layer_leaves_find_no_candidates():
    """Faces of a one-layer leaf and of an axis-aligned wall 0.2 voxel thick never reach the
    plane tests: the plane-keyed search yields no pair for them."""
    import core.shells as shells
    from core.tolerances import SHELL_ANGLE_DEG

    wall = _quad_layers(2 * SHELL_GAP_VOXEL * H, n=6, size=0.3)
    front = wall.face_geometry().normal[:, 2] > 0
    for m in (wall, Mesh(wall.vertices, wall.faces[front])):  # both layers; the front alone
        tri = m.triangles()
        c = tri.mean(axis=1)
        reach = np.linalg.norm(tri - c[:, None], axis=2).max(axis=1)
        pairs = list(shells._candidate_pairs(c, reach, m.face_geometry().normal,
                                             SHELL_GAP_VOXEL * H, np.cos(np.radians(SHELL_ANGLE_DEG))))
        assert sum(len(p[0]) for p in pairs) == 0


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


def test_coincident_faces_match_brute_force():
    """Copies of one triangle, some reversed, all on the same centroid (the search's frames
    then have no extent but the faces' own): the weights equal the brute force (1/2 each)."""
    t = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.05, 0.0]])
    V = np.vstack([t] * 6)
    F = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 11, 10], [12, 14, 13], [15, 17, 16]])
    sh = _equals_brute_force(Mesh(V, F))
    assert sh.faces == 6
    np.testing.assert_allclose(sh.weight, 0.5, atol=1e-12)


@pytest.mark.parametrize("name", ["palm", "decorativePlant", "bush"])
def test_real_asset_shells_match_brute_force_whatever_the_threads(real_assets, monkeypatch, name):
    """About 1,500 faces of a shared asset around one of its double layers (its own layers,
    triangulations and leaf sizes), on its 50^3 grid's voxel: the search's weights equal the
    brute force of every pair, and are the same bits with one worker thread or two."""
    import core.jobs
    from core.meshio import load_mesh

    mesh = load_mesh(real_assets / name / f"{name}.obj", scale=0.01, y_up=True)
    h = Grid.from_bounds(*mesh.bounds(), 50).h
    c = mesh.triangles().mean(axis=1)
    shells = _shells(mesh, h=h)
    seed = np.flatnonzero(shells.weight < 1)[len(np.flatnonzero(shells.weight < 1)) // 2]
    near = np.argsort(np.linalg.norm(c - c[seed], axis=1))[:1500]
    crop = Mesh(mesh.vertices, mesh.faces[np.sort(near)])
    monkeypatch.setattr(core.jobs, "THREADS", 2)
    two = _equals_brute_force(crop, h=h)
    assert two.faces > 100
    monkeypatch.setattr(core.jobs, "THREADS", 1)
    np.testing.assert_array_equal(_shells(crop, h=h).weight, two.weight)
