"""core.clip: the exact voxel clipper.

Contracts checked here (see core/clip.py's docstring):

* area: the pieces of every face inside the grid partition its area (relative 1e-9); faces
  crossing the grid's boundary keep exactly their part inside the (closed) grid box, checked
  against an independent pure-Python Sutherland-Hodgman clip;
* geometry: every piece lies in its voxel, to ``SNAP_VOXEL`` (vertices may be moved that far
  onto a plane) plus rounding; no zero-area piece; centroids are barycentric, sum to 1, lie in
  the parent, and match an independent polygon-centroid computation;
* determinism: face order, batch size and ``with_vertices`` do not change the result;
* the boundary rule: a face lying in a grid plane belongs to the voxel on the plane's upper
  side, or to the last voxel on the grid's upper boundary;
* input handling: degenerate faces dropped and counted; bad meshes raise InputError naming
  the problem and the count.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import core.jobs
from core import clip as clip_module
from core.clip import clip_mesh, iter_clip
from core.errors import InputError
from core.grid import Grid
from core.jobs import Progress, run
from core.mesh import Mesh
from core.samples import make_flakes, make_tree
from core.tolerances import PIECE_AREA_REL, SNAP_VOXEL

EPS = np.finfo(np.float64).eps
AREA_REL = 1e-9


# -- helpers ------------------------------------------------------------------------------

def soup(tris) -> Mesh:
    """A mesh of unshared triangles (T, 3, 3)."""
    tris = np.asarray(tris, dtype=np.float64).reshape(-1, 3, 3)
    return Mesh(tris.reshape(-1, 3), np.arange(3 * len(tris)).reshape(-1, 3))


def voxel_grid(dims=(4, 3, 5), origin=(0.0, 0.0, 0.0), h=1.0) -> Grid:
    return Grid(tuple(float(o) for o in origin), float(h), tuple(dims))


def to_world(grid: Grid, u) -> np.ndarray:
    return grid.lower + grid.h * np.asarray(u, dtype=np.float64)


def clip_convex(poly, axis, value, keep_below):
    """Sutherland-Hodgman of a 3D polygon (list of arrays) against one axis plane."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        da, db = a[axis] - value, b[axis] - value
        if keep_below:
            da, db = -da, -db
        if da >= 0:
            out.append(a)
        if (da > 0 > db) or (da < 0 < db):
            t = da / (da - db)
            p = a + t * (b - a)
            p[axis] = value
            out.append(p)
    return out


def clip_to_box(tri, lo, hi):
    poly = [np.array(p, dtype=np.float64) for p in tri]
    for axis in range(3):
        poly = clip_convex(poly, axis, lo[axis], keep_below=False)
        if len(poly) < 3:
            return []
        poly = clip_convex(poly, axis, hi[axis], keep_below=True)
        if len(poly) < 3:
            return []
    return poly


def polygon_area_centroid(pts):
    """Area and area centroid of a planar convex 3D polygon (fan from its first vertex)."""
    pts = np.asarray(pts, dtype=np.float64)
    if len(pts) < 3:
        return 0.0, None
    p0 = pts[0]
    cr = np.cross(pts[1:-1] - p0, pts[2:] - p0)  # 2 * vector area of each fan triangle
    total = cr.sum(axis=0)
    area = 0.5 * np.linalg.norm(total)
    if area == 0:
        return 0.0, None
    nrm = total / np.linalg.norm(total)
    w = 0.5 * cr @ nrm
    cen = (w[:, None] * (p0 + pts[1:-1] + pts[2:]) / 3.0).sum(axis=0) / w.sum()
    return area, cen


def box_area(mesh: Mesh, grid: Grid) -> float:
    """Independent: total area of the mesh inside the closed grid box (voxel units -> world)."""
    total = 0.0
    u = grid.to_voxel_units(mesh.triangles())
    dims = np.asarray(grid.dims, float)
    for tri in u:
        a, _ = polygon_area_centroid(clip_to_box(tri, np.zeros(3), dims))
        total += a
    return total * grid.h ** 2


def brute_force_pieces(mesh: Mesh, grid: Grid) -> dict:
    """Independent: {(face, voxel): (area, centroid world)} by clipping every face against
    every voxel box its bounding box touches (closed boxes; zero-area contacts skipped)."""
    out = {}
    dims = np.asarray(grid.dims)
    for f, tri in enumerate(grid.to_voxel_units(mesh.triangles())):
        lo = np.clip(np.floor(tri.min(axis=0)).astype(int), 0, dims - 1)
        hi = np.clip(np.floor(tri.max(axis=0)).astype(int), 0, dims - 1)
        for i in range(lo[0], hi[0] + 1):
            for j in range(lo[1], hi[1] + 1):
                for k in range(lo[2], hi[2] + 1):
                    cell = np.array([i, j, k], float)
                    a, c = polygon_area_centroid(clip_to_box(tri, cell, cell + 1))
                    if a > 1e-12:
                        out[(f, int(grid.ravel([i, j, k])))] = (a * grid.h ** 2, to_world(grid, c))
    return out


def assert_area_conserved(sub, expected, rel=AREA_REL):
    assert sub.area_out == pytest.approx(expected, rel=rel, abs=0.0), (
        f"area {sub.area_out!r} != {expected!r} (rel {abs(sub.area_out - expected) / expected:.3g})")


def assert_pieces_valid(sub, mesh: Mesh):
    """Every structural contract of a SubPolygons (clipped with vertices)."""
    grid = sub.grid
    m = len(sub)
    assert sub.voxel.shape == (m,) and sub.face.shape == (m,) and sub.area.shape == (m,)
    assert sub.normal.shape == (m, 3) and sub.centroid_bary.shape == (m, 3)
    if m == 0:
        return
    assert sub.voxel.dtype == np.int64 and sub.face.dtype == np.int64
    assert sub.voxel.min() >= 0 and sub.voxel.max() < grid.size
    assert sub.face.min() >= 0 and sub.face.max() < mesh.n_faces
    # sorted by voxel, then by parent face; one piece per (face, voxel)
    order = np.lexsort((sub.face, sub.voxel))
    assert np.array_equal(order, np.arange(m))
    key = sub.voxel * mesh.n_faces + sub.face
    assert len(np.unique(key)) == m, "a face has two pieces in one voxel"

    parent_area = mesh.face_areas()[sub.face]
    assert np.all(sub.area > 0)
    assert np.all(sub.area > PIECE_AREA_REL * parent_area), "zero-area (touching) piece kept"
    assert np.all(sub.area <= parent_area * (1 + 1e-12))
    assert np.allclose(np.linalg.norm(sub.normal, axis=1), 1.0, atol=1e-12)

    # centroid: barycentric, sums to 1, inside the parent triangle
    cb = sub.centroid_bary
    assert np.all(np.isfinite(cb))
    assert np.allclose(cb.sum(axis=1), 1.0, atol=1e-12, rtol=0)
    assert cb.min() >= -1e-12 and cb.max() <= 1 + 1e-12

    # vertices: each piece a polygon of >= 3 vertices inside its voxel
    counts = np.diff(sub.vertex_offsets)
    assert sub.vertex_offsets[0] == 0 and sub.vertex_offsets[-1] == len(sub.vertex_bary)
    assert counts.min() >= 3 and counts.max() <= 9
    vb = sub.vertex_bary
    assert np.allclose(vb.sum(axis=1), 1.0, atol=1e-12, rtol=0)
    assert vb.min() >= -1e-12
    owner = np.repeat(np.arange(m), counts)
    u = grid.to_voxel_units(sub.vertex_positions(mesh))
    ijk = grid.unravel(sub.voxel)[owner]
    corners = grid.to_voxel_units(mesh.triangles())[sub.face]
    scale = 1.0 + np.abs(corners).max(axis=(1, 2))[owner]
    # SNAP_VOXEL: snapping may move a vertex that far onto a plane; the rest is rounding of
    # positions computed from barycentrics (a few ulps of the largest coordinate).
    tol = SNAP_VOXEL + 64 * EPS * scale
    below = (u - ijk).min(axis=1) + tol
    above = (ijk + 1 - u).min(axis=1) + tol
    assert below.min() >= 0, f"vertex {-(below.min() - tol[below.argmin()]):.3g} voxels below its voxel"
    assert above.min() >= 0, f"vertex {-(above.min() - tol[above.argmin()]):.3g} voxels above its voxel"

    # the area from the vertex polygon equals the barycentric area (affine map of the parent)
    pos = sub.vertex_positions(mesh)
    pa = np.array([polygon_area_centroid(pos[a:b])[0]
                   for a, b in zip(sub.vertex_offsets[:-1], sub.vertex_offsets[1:])])
    # (the polygon area from positions carries rounding of order eps * longest edge**2)
    edges = mesh.triangles()[sub.face] - np.roll(mesh.triangles()[sub.face], 1, axis=1)
    longest_sq = np.einsum("fij,fij->fi", edges, edges).max(axis=1)
    assert np.all(np.abs(pa - sub.area) <= 1e-9 * sub.area + 64 * EPS * longest_sq)


def centroid_world(sub, mesh):
    return np.einsum("mi,mij->mj", sub.centroid_bary, mesh.triangles()[sub.face])


# -- area conservation --------------------------------------------------------------------

@pytest.fixture(scope="module")
def tree():
    return make_tree(seed=0, polygons=20000)


@pytest.fixture(scope="module")
def tree_clip(tree):
    lo, hi = tree.bounds()
    return clip_mesh(tree, Grid.from_bounds(lo, hi, 50))


def test_tree_area_conserved_at_50(tree, tree_clip):
    sub = tree_clip
    assert sub.grid.dims == (40, 40, 50)
    assert sub.n_faces == tree.n_faces == 40000
    assert sub.dropped_faces == 0 and sub.outside_faces == 0
    assert sub.area_in == pytest.approx(tree.total_area(), rel=1e-12)
    assert_area_conserved(sub, tree.total_area())
    # per face, too: the pieces of each face sum to its area
    per_face = np.bincount(sub.face, sub.area, minlength=tree.n_faces)
    assert np.allclose(per_face, tree.face_areas(), rtol=AREA_REL, atol=0)
    assert len(sub) > tree.n_faces  # many faces are cut
    assert sub.active_voxels == len(np.unique(sub.voxel))


def test_tree_pieces_valid(tree, tree_clip):
    assert_pieces_valid(tree_clip, tree)


@pytest.mark.parametrize("orientation", ["random", "horizontal"])
def test_flakes_area_conserved(orientation):
    mesh = make_flakes(n=20000, orientation=orientation, seed=3, edge=0.02)
    lo, hi = mesh.bounds()
    sub = clip_mesh(mesh, Grid.from_bounds(lo, hi, 32))
    assert sub.dropped_faces == 0 and sub.outside_faces == 0
    assert_area_conserved(sub, mesh.total_area())
    assert np.allclose(np.bincount(sub.face, sub.area, minlength=mesh.n_faces),
                       mesh.face_areas(), rtol=AREA_REL, atol=0)
    assert len(sub) > mesh.n_faces  # edge 0.02 vs voxel ~0.031: plenty of cut flakes
    assert_pieces_valid(sub, mesh)
    if orientation == "horizontal":
        assert np.allclose(sub.normal[:, 2], 1.0)


def test_horizontal_flakes_on_a_grid_plane():
    """A layer of flakes lying exactly in the plane z = 3 (exact in binary): every piece goes
    to k = 3, the voxel above the plane, and nothing is lost."""
    grid = voxel_grid((8, 8, 6), origin=(-1.0, -1.0, -0.75), h=0.25)
    mesh = make_flakes(n=3000, orientation="horizontal", seed=5, box=(1.5, 1.5, 1.0), edge=0.1)
    mesh.vertices[:, 2] = grid.lower[2] + 3 * grid.h
    sub = clip_mesh(mesh, grid)
    assert_area_conserved(sub, mesh.total_area())
    assert np.all(grid.unravel(sub.voxel)[:, 2] == 3)
    assert_pieces_valid(sub, mesh)


def test_random_meshes_area_conserved():
    rng = np.random.default_rng(11)
    grid = voxel_grid((7, 5, 6), origin=(-0.3, 1.1, 2.0), h=0.37)
    for size in (0.05, 0.7, 3.0, 20.0):  # voxels: inside one, a few, many, beyond the grid
        centres = rng.uniform(0, 1, (500, 1, 3)) * grid.dims
        u = centres + rng.normal(0, size, (500, 3, 3))
        mesh = soup(to_world(grid, u))
        sub = clip_mesh(mesh, grid)
        assert sub.dropped_faces == 0
        inside = np.all((u >= 0) & (u <= np.asarray(grid.dims)), axis=(1, 2))
        if inside.all():
            assert_area_conserved(sub, mesh.total_area())
        else:
            assert_area_conserved(sub, box_area(mesh, grid))
            # faces wholly inside still keep all their area
            per_face = np.bincount(sub.face, sub.area, minlength=mesh.n_faces)
            assert np.allclose(per_face[inside], mesh.face_areas()[inside], rtol=AREA_REL, atol=0)
        assert_pieces_valid(sub, mesh)


def test_faces_on_grid_planes_area_conserved():
    """Axis-aligned faces in grid planes, with integer voxel-unit corners (exact in world)."""
    rng = np.random.default_rng(2)
    grid = voxel_grid((6, 5, 4), origin=(-1.0, 0.5, 2.0), h=0.5)
    dims = np.asarray(grid.dims)
    tris = []
    for axis in range(3):
        for _ in range(60):
            u = rng.integers(0, dims + 1, (3, 3)).astype(float)
            u[:, axis] = rng.integers(0, dims[axis] + 1)
            tris.append(u)
    mesh = soup(to_world(grid, tris))
    sub = clip_mesh(mesh, grid)
    good = mesh.face_areas() > 0
    assert sub.dropped_faces == int((~good).sum())
    assert_area_conserved(sub, mesh.face_areas()[good].sum())
    assert_pieces_valid(sub, mesh)


def test_face_spanning_the_whole_grid():
    """A triangle far larger than the grid in the plane z = 2.5: every voxel of that layer
    gets exactly a full cross-section h**2; a tilted one matches the independent clip."""
    grid = voxel_grid((5, 6, 7), origin=(1.0, -2.0, 0.25), h=0.125)
    big = np.array([[-50.0, -50.0, 2.5], [200.0, -50.0, 2.5], [-50.0, 200.0, 2.5]])
    mesh = soup(to_world(grid, big))
    sub = clip_mesh(mesh, grid)
    assert len(sub) == 30
    ijk = grid.unravel(sub.voxel)
    assert np.all(ijk[:, 2] == 2)
    assert sorted(map(tuple, ijk[:, :2].tolist())) == [(i, j) for i in range(5) for j in range(6)]
    assert np.allclose(sub.area, grid.h ** 2, rtol=AREA_REL, atol=0)
    assert_pieces_valid(sub, mesh)

    tilted = soup(to_world(grid, [[-40.0, -30.0, 10.0], [60.0, -20.0, -3.0], [-10.0, 70.0, 1.0]]))
    sub = clip_mesh(tilted, grid)
    assert sub.outside_faces == 0
    assert_area_conserved(sub, box_area(tilted, grid))
    assert_pieces_valid(sub, tilted)

    # and a grid fitted to a single face: all of it is kept
    lo, hi = tilted.bounds()
    fitted = Grid.from_bounds(lo, hi, 50)
    sub = clip_mesh(tilted, fitted)
    assert_area_conserved(sub, tilted.total_area())
    assert len(sub) > tilted.total_area() / (np.sqrt(3) * fitted.h ** 2)  # a piece is <= sqrt(3) h^2
    assert_pieces_valid(sub, tilted)


def test_vertices_on_voxel_corners():
    """Triangles of a random lattice, every corner exactly on a voxel corner (grid planes
    crossing at the vertices), including the grid's outer corners."""
    rng = np.random.default_rng(9)
    grid = voxel_grid((5, 5, 5), origin=(0.5, -0.25, 1.0), h=0.25)
    u = rng.integers(0, 6, (400, 3, 3)).astype(float)
    u[:4] = [[[0, 0, 0], [5, 0, 0], [0, 5, 5]], [[5, 5, 5], [0, 5, 5], [5, 0, 0]],
             [[0, 0, 5], [5, 5, 0], [5, 0, 5]], [[1, 1, 1], [2, 2, 2], [1, 2, 3]]]
    mesh = soup(to_world(grid, u))
    sub = clip_mesh(mesh, grid)
    good = mesh.face_areas() > 0
    assert sub.dropped_faces == int((~good).sum())
    assert sub.outside_faces == 0
    assert_area_conserved(sub, mesh.face_areas()[good].sum())
    assert_pieces_valid(sub, mesh)


# -- pieces against an independent clipper ------------------------------------------------

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pieces_match_brute_force_clip(seed):
    rng = np.random.default_rng(seed)
    grid = voxel_grid((4, 5, 3), origin=(0.1, -0.7, 0.3), h=0.6)
    centres = rng.uniform(0, 1, (40, 1, 3)) * grid.dims
    u = centres + rng.normal(0, 1.2, (40, 3, 3))
    mesh = soup(to_world(grid, u))
    sub = clip_mesh(mesh, grid)
    ref = brute_force_pieces(mesh, grid)
    got = {(int(f), int(v)): i for i, (f, v) in enumerate(zip(sub.face, sub.voxel))}
    tiny = {k for k, (a, _) in ref.items() if a <= 1e-9 * mesh.face_areas()[k[0]]}
    assert set(got) - set(ref) == set()
    assert set(ref) - set(got) <= tiny
    cen = centroid_world(sub, mesh)
    pos = sub.vertex_positions(mesh)
    off = sub.vertex_offsets
    for key, i in got.items():
        area, c = ref[key]
        parent = mesh.face_areas()[key[0]]
        assert sub.area[i] == pytest.approx(area, rel=1e-9, abs=1e-12 * parent)
        scale = grid.h * 1e-9 * max(1.0, np.sqrt(parent) / grid.h)
        assert np.allclose(cen[i], c, atol=scale, rtol=0), key
        # the centroid of the piece's own vertex polygon agrees too
        a2, c2 = polygon_area_centroid(pos[off[i]:off[i + 1]])
        assert a2 == pytest.approx(area, rel=1e-9, abs=1e-12 * parent)
        assert np.allclose(c2, c, atol=scale, rtol=0)


# -- independence of face order, batching and with_vertices ---------------------------------

def _assert_same_result(a, b, face_map=None, rtol=1e-12):
    fa = a.face if face_map is None else face_map[a.face]
    ia = np.lexsort((fa, a.voxel))
    ib = np.lexsort((b.face, b.voxel))
    assert np.array_equal(a.voxel[ia], b.voxel[ib])
    assert np.array_equal(fa[ia], b.face[ib])
    assert np.allclose(a.area[ia], b.area[ib], rtol=rtol, atol=0)
    assert np.allclose(a.centroid_bary[ia], b.centroid_bary[ib], rtol=0, atol=1e-12)
    assert np.array_equal(a.normal[ia], b.normal[ib])


@pytest.mark.parametrize("which", ["tree", "random"])
def test_face_order_does_not_matter(which, tree):
    rng = np.random.default_rng(4)
    if which == "tree":
        mesh, grid = tree, Grid.from_bounds(*tree.bounds(), 50)
    else:
        grid = voxel_grid((6, 6, 6), origin=(0.0, 0.0, 0.0), h=0.3)
        u = rng.uniform(0, 6, (3000, 1, 3)) + rng.normal(0, 1.5, (3000, 3, 3))
        mesh = soup(to_world(grid, u))
    perm = rng.permutation(mesh.n_faces)
    permuted = Mesh(mesh.vertices, mesh.faces[perm], mesh.material[perm], None, mesh.materials)
    a = clip_mesh(mesh, grid, with_vertices=False)
    b = clip_mesh(permuted, grid, with_vertices=False)
    assert len(a) == len(b) and a.active_voxels == b.active_voxels
    sa = np.bincount(a.voxel, a.area, minlength=grid.size)
    sb = np.bincount(b.voxel, b.area, minlength=grid.size)
    assert np.allclose(sa, sb, rtol=1e-12, atol=0)
    # same multiset of (voxel, parent, area) once faces are mapped through the permutation
    _assert_same_result(b, a, face_map=perm)


def test_batch_size_does_not_matter(tree, tree_clip, monkeypatch):
    monkeypatch.setattr(clip_module, "BATCH_FACES", 777)
    sub = clip_mesh(tree, tree_clip.grid)
    assert np.array_equal(sub.voxel, tree_clip.voxel)
    assert np.array_equal(sub.face, tree_clip.face)
    assert np.allclose(sub.area, tree_clip.area, rtol=1e-12, atol=0)
    assert np.array_equal(sub.vertex_offsets, tree_clip.vertex_offsets)
    assert np.allclose(sub.vertex_bary, tree_clip.vertex_bary, rtol=0, atol=1e-12)


def test_batches_sized_for_the_threads(tree, tree_clip, monkeypatch):
    # a mesh of a few batches is cut finer so that the threads get several each; never above
    # BATCH_FACES nor below MIN_BATCH_FACES; not a function of the thread count, so the
    # result is bit-identical at any
    bf, lo, nb = clip_module.BATCH_FACES, clip_module.MIN_BATCH_FACES, clip_module.MIN_BATCHES
    assert clip_module.batch_faces(40_292) == -(-40_292 // nb)
    assert -(-40_292 // clip_module.batch_faces(40_292)) >= nb
    assert clip_module.batch_faces(10 ** 7) == bf
    assert clip_module.batch_faces(1000) == lo
    results = []
    for threads in (1, 3):
        monkeypatch.setattr(core.jobs, "THREADS", threads)  # (the clip reads it when it runs)
        results.append(clip_mesh(tree, tree_clip.grid, with_vertices=False))
    one, three = results
    for name in ("voxel", "face", "area", "moments_b12"):
        assert np.array_equal(getattr(one, name), getattr(three, name)), name


def test_without_vertices_identical(tree, tree_clip):
    sub = clip_mesh(tree, tree_clip.grid, with_vertices=False)
    for name in ("voxel", "area", "face", "normal", "centroid_bary"):
        assert np.array_equal(getattr(sub, name), getattr(tree_clip, name)), name
    assert sub.vertex_offsets is None and sub.vertex_bary is None
    assert sub.summary() == tree_clip.summary()
    with pytest.raises(ValueError, match="with_vertices"):
        sub.vertex_positions(tree)


@pytest.mark.parametrize("with_vertices", [False, True])
def test_moments_of_chosen_faces_only(tree, tree_clip, with_vertices, monkeypatch):
    # moments for every third face (single-voxel and cut faces among them, several batches):
    # the same pieces and areas, those faces' moments, NaN for the others' (to rounding: the
    # polygons are grouped differently, as with another batch size)
    monkeypatch.setattr(clip_module, "BATCH_FACES", 4096)
    want = np.arange(tree.n_faces) % 3 == 0
    sub = run(iter_clip(tree, tree_clip.grid, with_vertices=with_vertices, with_centroids=want))
    assert np.array_equal(sub.voxel, tree_clip.voxel) and np.array_equal(sub.face, tree_clip.face)
    assert np.allclose(sub.area, tree_clip.area, rtol=1e-12, atol=0)
    rows = want[sub.face]
    assert 0 < rows.sum() < len(rows)
    assert np.allclose(sub.moments_b12[rows], tree_clip.moments_b12[rows], rtol=1e-9, atol=1e-12)
    assert np.isnan(sub.moments_b12[~rows]).all()
    every = run(iter_clip(tree, tree_clip.grid, with_vertices=False, with_centroids=np.ones(tree.n_faces, bool)))
    assert np.allclose(every.moments_b12, tree_clip.moments_b12, rtol=1e-9, atol=1e-12)
    none = run(iter_clip(tree, tree_clip.grid, with_vertices=False, with_centroids=np.zeros(tree.n_faces, bool)))
    assert none.moments_b12 is None and np.allclose(none.area, tree_clip.area, rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="with_centroids"):
        run(iter_clip(tree, tree_clip.grid, with_centroids=want[:-1]))


# -- the boundary rule ----------------------------------------------------------------------

PLANE_GRID = dict(dims=(4, 5, 6), origin=(-1.0, 0.5, 2.0), h=0.5)


def _face_in_plane(axis, value, span_lo, span_hi):
    """A triangle in the plane u[axis] = value, covering [span_lo, span_hi] on the other axes."""
    others = [a for a in range(3) if a != axis]
    tri = np.zeros((3, 3))
    tri[:, axis] = value
    corners = [(span_lo[0], span_lo[1]), (span_hi[0], span_lo[1]), (span_lo[0], span_hi[1])]
    for r, (p, q) in enumerate(corners):
        tri[r, others[0]], tri[r, others[1]] = p, q
    return tri


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("where", ["lower boundary", "interior", "upper boundary",
                                   "just below interior", "just above upper boundary"])
def test_face_on_grid_plane_goes_to_one_voxel(axis, where):
    grid = voxel_grid(**PLANE_GRID)
    n = grid.dims[axis]
    value, expected = {
        "lower boundary": (0.0, 0),
        "interior": (2.0, 2),  # the upper side of plane 2
        "upper boundary": (float(n), n - 1),  # the last voxel
        "just below interior": (2.0 - 0.1 * SNAP_VOXEL, 2),  # snapped onto plane 2
        "just above upper boundary": (n + 0.1 * SNAP_VOXEL, n - 1),
    }[where]
    tri = _face_in_plane(axis, value, (1.2, 0.3), (1.9, 0.8))  # inside cell (1, 0) of the others
    mesh = soup(to_world(grid, [tri]))
    sub = clip_mesh(mesh, grid)
    assert len(sub) == 1, "a face in a grid plane must go to exactly one voxel"
    ijk = [1, 0] if axis == 0 else [1, 0]
    expect = np.zeros(3, int)
    expect[axis] = expected
    others = [a for a in range(3) if a != axis]
    expect[others[0]], expect[others[1]] = ijk
    assert grid.unravel(sub.voxel)[0].tolist() == expect.tolist()
    assert sub.area[0] == pytest.approx(mesh.total_area(), rel=1e-12)
    assert sub.outside_faces == 0


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("value", [0, 3, "n"])
def test_large_face_on_grid_plane_single_layer(axis, value):
    """A face in a grid plane spanning many cells: every piece in the one layer the rule
    names, each cell of that layer at most once, area conserved."""
    grid = voxel_grid(**PLANE_GRID)
    n = grid.dims[axis]
    v = n if value == "n" else value
    others = [a for a in range(3) if a != axis]
    hi = [grid.dims[others[0]], grid.dims[others[1]]]
    tri = _face_in_plane(axis, float(v), (0.0, 0.0), (2 * hi[0], 2 * hi[1]))
    mesh = soup(to_world(grid, [tri]))
    sub = clip_mesh(mesh, grid)
    ijk = grid.unravel(sub.voxel)
    assert np.all(ijk[:, axis] == min(v, n - 1))
    assert len(np.unique(sub.voxel)) == len(sub)
    expected = hi[0] * hi[1] * grid.h ** 2  # the hypotenuse passes through the far corner
    assert_area_conserved(sub, expected)
    assert_pieces_valid(sub, mesh)


def test_face_outside_touching_upper_boundary_not_counted():
    """A face lying in the plane just beyond the grid (x = n + 1) is outside; a face touching
    the upper boundary x = n only along an edge leaves nothing (zero-area contact)."""
    grid = voxel_grid(**PLANE_GRID)
    n = grid.dims[0]
    outside = _face_in_plane(0, n + 1.0, (0.5, 0.5), (1.5, 1.5))
    touching = np.array([[n, 0.5, 0.5], [n, 1.5, 0.5], [n + 2.0, 1.0, 1.0]])
    sub = clip_mesh(soup(to_world(grid, [outside, touching])), grid)
    assert sub.outside_faces == 1
    assert len(sub) == 0 and sub.area_out == 0.0


# -- property-based -------------------------------------------------------------------------

PROP_GRID = voxel_grid((4, 3, 5), origin=(0.0, 0.0, 0.0), h=1.0)
PROP_DIMS = np.asarray(PROP_GRID.dims, float)
coord = st.floats(-1.5, 6.5, allow_nan=False, allow_infinity=False)


@st.composite
def triangles(draw):
    kind = draw(st.sampled_from(["random", "sliver", "plane", "lattice", "huge"]))
    if kind == "random":
        tri = np.array([[draw(coord) for _ in range(3)] for _ in range(3)])
    elif kind == "sliver":
        a = np.array([draw(coord) for _ in range(3)])
        b = np.array([draw(coord) for _ in range(3)])
        t = draw(st.floats(0.0, 1.0))
        thin = draw(st.floats(1e-12, 1e-3))
        perp = np.array([draw(st.floats(-1, 1)) for _ in range(3)])
        tri = np.array([a, b, a + t * (b - a) + thin * perp])
    elif kind == "plane":  # in a grid plane (possibly the boundary or just outside it)
        axis = draw(st.integers(0, 2))
        tri = np.array([[draw(coord) for _ in range(3)] for _ in range(3)])
        tri[:, axis] = draw(st.integers(-1, int(PROP_DIMS[axis]) + 1))
    elif kind == "lattice":  # integer corners: vertices on voxel corners, edges in planes
        tri = np.array([[draw(st.integers(-1, 6)) for _ in range(3)] for _ in range(3)], float)
    else:  # far larger than the grid
        big = st.floats(-1000.0, 1000.0, allow_nan=False)
        tri = np.array([[draw(big) for _ in range(3)] for _ in range(3)])
    # Apply the clipper's documented snap here (coordinates within SNAP_VOXEL of a plane go
    # onto it), so the independent reference clips the same triangle; the snap itself is
    # tested in test_face_on_grid_plane_goes_to_one_voxel.
    nearest = np.round(tri)
    return kind, np.where(np.abs(tri - nearest) <= SNAP_VOXEL, nearest, tri)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(triangles())
def test_property_area_conserved_and_pieces_inside(case):
    kind, tri = case
    mesh = soup([tri])
    sub = clip_mesh(mesh, PROP_GRID)
    if sub.dropped_faces:
        assert len(sub) == 0 and sub.area_in == 0.0
        return
    expected = box_area(mesh, PROP_GRID)
    parent = mesh.total_area()
    # relative 1e-9 of the area inside, plus: PIECE_AREA_REL contacts may go (1e-12 of the
    # parent), and any area computed from float corners carries ~eps * longest edge**2
    # (which dominates for slivers: both ours and the reference's)
    e = tri - np.roll(tri, 1, axis=0)
    longest_sq = float(np.einsum("ij,ij->i", e, e).max())
    tol = AREA_REL * expected + 1e-12 * parent + 64 * EPS * longest_sq
    assert abs(sub.area_out - expected) <= tol, (kind, sub.area_out, expected)
    assert_pieces_valid(sub, mesh)
    if kind == "plane":
        axis = int(np.flatnonzero(np.ptp(tri, axis=0) == 0)[0])
        v = int(tri[0, axis])
        if 0 <= v <= PROP_DIMS[axis] and len(sub):
            assert np.all(PROP_GRID.unravel(sub.voxel)[:, axis] == min(v, PROP_GRID.dims[axis] - 1))


def test_a_tiny_piece_of_a_large_face_has_its_centroid_inside_it():
    """Found by Hypothesis: the sliver of a unit triangle 1e-6 inside the grid (5e-13 of its
    area) had its centroid 7.4e-5 outside the face in barycentric coordinates (its sums are
    differences of the face's sums below two planes)."""
    tri = np.array([[0.0, 1.0, -1.0], [0.0, 0.0, 1e-6], [0.0, 0.0, -1.0]])
    mesh = soup([tri])
    sub = clip_mesh(mesh, PROP_GRID)
    assert len(sub) == 1
    assert_pieces_valid(sub, mesh)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(triangles(), min_size=2, max_size=12), st.randoms(use_true_random=False))
def test_property_meshes_order_independent(cases, rnd):
    tris = np.array([t for _, t in cases])
    mesh = soup(tris)
    perm = np.array(rnd.sample(range(len(tris)), len(tris)))
    a = clip_mesh(mesh, PROP_GRID)
    b = clip_mesh(soup(tris[perm]), PROP_GRID)
    _assert_same_result(b, a, face_map=perm)
    good = mesh.face_areas() > 0
    assert a.dropped_faces == b.dropped_faces <= int((~good).sum()) + len(tris)


# -- degenerate and bad input ---------------------------------------------------------------

def test_degenerate_faces_dropped_and_counted():
    grid = voxel_grid((4, 4, 4), h=1.0)
    good = [[0.5, 0.5, 0.5], [2.5, 0.7, 1.1], [1.0, 3.0, 2.0]]
    tris = [
        good,
        [[0.5, 0.5, 0.5], [0.5, 0.5, 0.5], [2.0, 1.0, 1.0]],  # repeated vertex
        [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0]],  # a point
        [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [3.0, 3.0, 3.0]],  # collinear
        [[0.1, 0.2, 0.3], [3.1, 0.2, 0.3], [1.6, 0.2 + 1e-16, 0.3]],  # sliver below 1e-14
        good,
    ]
    mesh = soup(tris)
    # repeated vertex by index, too
    mesh = Mesh(np.vstack([mesh.vertices, [[3, 3, 3]]]),
                np.vstack([mesh.faces, [[0, 0, 18]], [[18, 1, 18]]]))
    sub = clip_mesh(mesh, grid)
    assert sub.dropped_faces == 6
    assert sub.n_faces == 8
    assert set(np.unique(sub.face).tolist()) == {0, 5}
    assert sub.area_in == pytest.approx(2 * mesh.face_areas()[0], rel=1e-12)
    assert_area_conserved(sub, sub.area_in)
    assert sub.summary()["dropped_faces"] == 6


def test_all_degenerate_gives_empty_result():
    mesh = soup([[[0, 0, 0], [1, 1, 1], [2, 2, 2]]])
    sub = clip_mesh(mesh, voxel_grid())
    assert sub.dropped_faces == 1 and len(sub) == 0 and sub.active_voxels == 0
    assert sub.area_out == 0.0 and sub.area_in == 0.0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_coordinates_raise(bad):
    mesh = soup([[[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [0.5, 1.5, 0.5]]] * 3)
    mesh.faces[1, 0] = 0  # vertex 0 now used by two faces
    mesh.vertices[0, 1] = bad
    mesh.vertices[7, 2] = bad  # a second vertex, used by face 2
    with pytest.raises(InputError, match=r"NaN or infinite coordinates in 2 vertices \(used by 3 faces\)"):
        clip_mesh(mesh, voxel_grid())


@pytest.mark.parametrize("index", [-1, 9, 1000])
def test_out_of_range_indices_raise(index):
    mesh = soup([[[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [0.5, 1.5, 0.5]]] * 3)
    mesh.faces[0, 1] = index
    mesh.faces[2, 2] = index
    with pytest.raises(InputError, match=r"^2 faces have vertex indices outside 0\.\.8$"):
        clip_mesh(mesh, voxel_grid())


def test_empty_mesh_raises():
    with pytest.raises(InputError, match="empty.*no faces"):
        clip_mesh(Mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)), voxel_grid())
    with pytest.raises(InputError, match="empty.*no faces"):
        clip_mesh(Mesh(np.zeros((3, 3)), np.zeros((0, 3), dtype=np.int64)), voxel_grid())


# -- generator form -------------------------------------------------------------------------

def test_iter_clip_progress(tree, tree_clip, monkeypatch):
    monkeypatch.setattr(clip_module, "BATCH_FACES", 4096)
    gen = iter_clip(tree, tree_clip.grid, with_vertices=False)
    fractions = []
    while True:
        try:
            p = next(gen)
        except StopIteration as stop:
            result = stop.value
            break
        assert isinstance(p, Progress)
        assert p.message
        fractions.append(p.fraction)
    assert len(fractions) == -(-tree.n_faces // 4096) == 10
    assert np.all(np.diff(fractions) > 0)
    assert 0 < fractions[0] and fractions[-1] == 1.0
    assert np.array_equal(result.voxel, tree_clip.voxel)
    assert np.allclose(result.area, tree_clip.area, rtol=1e-12, atol=0)


def test_iter_clip_progress_single_batch():
    gen = iter_clip(soup([[[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [0.5, 1.5, 0.5]]]), voxel_grid())
    steps = list(gen)
    assert [p.fraction for p in steps] == [1.0]
