"""Sheets (core.sheets) and the renderer's sheet correction: a surface does not shadow itself."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

from core import store
from core.bake import bake
from core.clip import clip_mesh
from core.errors import FormatError
from core.grid import Grid
from core.mesh import Material, Mesh
from core.render import light_transmittance, render
from core.samples import make_tree
from core.scene import load_scene
from core.render import SHEET_REACH
from core.sheets import SMOOTH_DEG, _components, closed_bodies, face_sheets, voxel_sheets

E_SUN = 3.0


def grid_plane(n=4, z=0.5, size=1.0, x0=0.0):
    """An n x n grid of quads (2n^2 triangles) in the plane z, normal +Z."""
    xs = np.linspace(x0, x0 + size, n + 1)
    X, Y = np.meshgrid(xs, np.linspace(0.0, size, n + 1), indexing="ij")
    v = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, z)])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return v, f


def mesh_of(parts, two_sided=False):
    verts, faces, off = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + off)
        off += len(v)
    return Mesh(np.concatenate(verts), np.concatenate(faces), None, None,
                [Material("white", kd=(1.0, 1.0, 1.0), two_sided=two_sided)])


def box_mesh():
    """A unit cube, 12 triangles, outward normals (90 deg creases)."""
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    return Mesh(v, f)


def prism_mesh(sides=6):
    """The side faces of a regular prism: neighbours meet at 360/sides degrees."""
    t = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.column_stack([np.cos(t), np.sin(t)])
    v = np.concatenate([np.column_stack([ring, np.zeros(sides)]), np.column_stack([ring, np.ones(sides)])])
    f = []
    for i in range(sides):
        j = (i + 1) % sides
        f += [(i, j, sides + j), (i, sides + j, sides + i)]
    return Mesh(v, np.array(f))


# -- which faces form a sheet ---------------------------------------------------------------

def test_tessellated_plane_is_one_sheet_and_separate_planes_are_two():
    one = mesh_of([grid_plane(5)])
    assert len(np.unique(face_sheets(one))) == 1
    two = mesh_of([grid_plane(3), grid_plane(3, z=0.7)])
    s = face_sheets(two)
    assert len(np.unique(s)) == 2 and len(np.unique(s[:18])) == 1


def test_split_vertices_at_a_seam_still_join():
    v, f = grid_plane(2)
    # duplicate every vertex per face (as OBJ seams do): positions still weld
    mesh = Mesh(v[f.reshape(-1)], np.arange(3 * len(f)).reshape(-1, 3))
    assert len(np.unique(face_sheets(mesh))) == 1


def test_creases_split_sheets_by_the_dihedral_angle():
    assert len(np.unique(face_sheets(box_mesh()))) == 6  # 90 deg > SMOOTH_DEG
    assert SMOOTH_DEG > 60.0
    assert len(np.unique(face_sheets(prism_mesh(6)))) == 1  # 60 deg sides: one convex sheet
    assert len(np.unique(face_sheets(prism_mesh(6), smooth_deg=30.0))) == 6


def test_a_fold_back_splits_and_winding_does_not():
    quad = np.array([[0, 0, 0], [0, 1, 0], [1, 0.5, 0], [-1, 0.5, 0.0]], float)
    consistent = Mesh(quad, np.array([[0, 1, 2], [1, 0, 3]]))
    flipped = Mesh(quad, np.array([[0, 1, 2], [0, 1, 3]]))  # the second wound the other way
    assert face_sheets(consistent).tolist() == [0, 0]
    assert face_sheets(flipped).tolist() == [0, 0]
    # the second triangle folded back over the first (175 deg): the two sides of a thin blade
    fold = Mesh(np.array([[0, 0, 0], [0, 1, 0], [1, 0.5, 0], [1, 0.5, 0.05]], float),
                np.array([[0, 1, 2], [1, 0, 3]]))
    assert face_sheets(fold).tolist() == [0, 1]


def test_edges_of_three_faces_join_nothing():
    """Where three faces share an edge which two continue each other is undefined: none join,
    whatever the face order."""
    v = np.array([[0, 0, 0], [0, 1, 0], [1, 0.5, 0], [-1, 0.5, 0.0], [-1, 0.5, 0.2]], float)
    f = np.array([[0, 1, 2], [1, 0, 3], [1, 0, 4]])
    for perm in ([0, 1, 2], [2, 0, 1], [1, 2, 0]):
        s = face_sheets(Mesh(v, f[perm]))
        assert len(np.unique(s)) == 3


def test_components_label_is_the_smallest_node():
    # two chains given in scrambled order and a singleton
    u = np.array([5, 3, 1, 7, 8])
    w = np.array([3, 1, 0, 8, 6])
    lab = _components(10, u, w)
    assert lab.tolist() == [0, 0, 2, 0, 4, 0, 6, 6, 6, 9]


def test_components_carry_the_parity_of_each_node_to_its_label():
    """Chains given in scrambled order with odd edges (a face wound against its neighbour):
    each node's parity to its label is the XOR of the odd edges on its path to the label."""
    u = np.array([5, 3, 1, 7, 8, 4])
    w = np.array([3, 1, 0, 8, 6, 2])
    odd = np.array([True, False, True, True, True, False])
    lab, par = _components(10, u, w, odd)
    assert lab.tolist() == [0, 0, 2, 0, 2, 0, 6, 6, 6, 9]
    assert par.tolist() == [False, True, False, True, False, False, False, False, True, False]


def test_flip_marks_the_faces_wound_against_their_sheet():
    """A tessellated plane with a random half of its faces rewound, beside a second plane
    wound consistently: one sheet each, and ``flip`` is exactly the rewound faces (relative
    to each sheet's first face)."""
    v1, f1 = grid_plane(5)
    v2, f2 = grid_plane(3, z=0.7)
    f = np.concatenate([f1, f2 + len(v1)])
    rewound = np.random.default_rng(4).random(len(f)) < 0.5
    f[rewound] = f[rewound][:, ::-1]
    s, flip = face_sheets(Mesh(np.concatenate([v1, v2]), f), with_flip=True)
    assert len(np.unique(s)) == 2
    want = rewound ^ rewound[s]  # relative to the sheet's first face (its id)
    np.testing.assert_array_equal(flip, want)


def test_a_fold_back_joins_the_two_layers_in_one_shell():
    """A blade folded back onto itself (175 deg) is two sheets but one shell; the fold is
    oriented as one surface (the second face's normal turned along with its winding)."""
    fold = Mesh(np.array([[0, 0, 0], [0, 1, 0], [1, 0.5, 0], [1, 0.5, 0.05]], float),
                np.array([[0, 1, 2], [1, 0, 3]]))
    sheet, flip, shell = face_sheets(fold, with_flip=True, with_shells=True)
    assert sheet.tolist() == [0, 1] and shell.tolist() == [0, 0] and flip.tolist() == [False, False]
    crossing = box_mesh()  # 90 deg creases: six sheets, six shells
    _, shell = face_sheets(crossing, with_shells=True)
    assert len(np.unique(shell)) == 6


def test_closed_bodies_find_the_inside_whatever_the_winding():
    """A closed box wound at random: closed, and ``inward`` is exactly its faces wound into
    it (the box's faces are outward as built); an open box (one side removed) is not closed,
    nor is a plane."""
    box = box_mesh()
    rewound = np.random.default_rng(2).random(box.n_faces) < 0.5
    f = box.faces.copy()
    f[rewound] = f[rewound][:, ::-1]
    closed, inward = closed_bodies(Mesh(box.vertices, f))
    assert closed.all()
    np.testing.assert_array_equal(inward, rewound)
    opened = Mesh(box.vertices, box.faces[2:])
    assert not closed_bodies(opened)[0].any()
    assert not closed_bodies(mesh_of([grid_plane(3)]))[0].any()
    # beside open faces (labelled apart from them): exactly the box's faces, whatever order
    plane = mesh_of([grid_plane(3)])
    both = Mesh(np.concatenate([plane.vertices + 5.0, box.vertices]),
                np.concatenate([plane.faces, f + len(plane.vertices)]))
    order = np.random.default_rng(3).permutation(both.n_faces)
    closed, inward = closed_bodies(both.take_faces(order))
    is_box = np.arange(both.n_faces)[order] >= plane.n_faces
    np.testing.assert_array_equal(closed, is_box)
    np.testing.assert_array_equal(inward[is_box], rewound[np.arange(both.n_faces)[order][is_box]
                                                          - plane.n_faces])


def test_leaves_of_the_sample_tree_are_two_triangle_sheets():
    tree = make_tree(polygons=2000)
    s = face_sheets(tree)
    leaves = tree.material > 0
    _, counts = np.unique(s[leaves], return_counts=True)
    assert np.all(counts == 2)


# -- phi per voxel --------------------------------------------------------------------------

def test_phi_one_sheet_is_one_and_k_sheets_share_by_area():
    # in one unit voxel: a tessellated wall alone, then with a second, half-size parallel sheet
    wall = grid_plane(4, z=0.3, size=1.0)
    half = grid_plane(2, z=0.7, size=np.sqrt(0.5))
    grid = Grid((0.0, 0.0, 0.0), 1.0, (1, 1, 1))
    for parts, want in (([wall], 1.0), ([wall, half], (1.0 + 0.25) / 1.5 ** 2)):
        mesh = mesh_of(parts)
        sub = clip_mesh(mesh, grid, with_vertices=False)
        vs = voxel_sheets(sub.voxel, sub.face, sub.area, face_sheets(mesh), sub.active_voxels)
        assert vs.phi == pytest.approx([want], rel=1e-9)
        assert vs.main_share == pytest.approx([1.0 / (1.0 + 0.5 * (len(parts) - 1))], rel=1e-9)
        assert vs.main[0] == 0  # the wall (faces 0..) is the larger sheet


def test_phi_and_main_sheet_match_a_brute_force_count_on_a_tree():
    tree = make_tree(polygons=1500)
    grid = Grid.from_bounds(*tree.bounds(), 12)
    sub = clip_mesh(tree, grid, with_vertices=False)
    sheet = face_sheets(tree)
    vs = voxel_sheets(sub.voxel, sub.face, sub.area, sheet, sub.active_voxels)
    voxels = np.unique(sub.voxel)
    for k in range(0, len(voxels), 7):
        sel = sub.voxel == voxels[k]
        per = {}
        for s_id, a in zip(sheet[sub.face[sel]], sub.area[sel]):
            per[s_id] = per.get(s_id, 0.0) + a
        ids, areas = np.array(list(per.keys())), np.array(list(per.values()))
        assert vs.phi[k] == pytest.approx((areas ** 2).sum() / areas.sum() ** 2, rel=1e-9)
        assert vs.main_share[k] == pytest.approx(areas.max() / areas.sum(), rel=1e-9)
        assert per[vs.main[k]] == pytest.approx(areas.max(), rel=1e-12)


# -- the renderer ---------------------------------------------------------------------------

def sun_scene(direction=(0, 0, 1), res=16):
    return {"camera": {"type": "orthographic", "location": [0.5, 0.5, 10.0], "look_at": [0.5, 0.5, 0.0],
                       "up": [0, 1, 0], "ortho_scale": 1.0, "resolution": [res, res]},
            "lights": [{"type": "sun", "direction": list(direction), "strength": E_SUN}],
            "world": [0, 0, 0]}


def test_a_wall_is_not_shadowed_by_itself():
    """One opaque wall filling a voxel, lit along its normal: the exp model attenuates its light
    by its own half path, e^-(1/2); with sheets the whole share is its own, so it is fully lit."""
    mesh = mesh_of([grid_plane(4, z=0.5)])
    grid = Grid((0.0, 0.0, 0.0), 1.0, (1, 1, 1))
    sun = load_scene(sun_scene()).lights[0]
    plain = bake(mesh, grid, kind="improved", model="plain").texture
    sheets = bake(mesh, grid, kind="improved", sheets=True, model="plain").texture
    assert plain.sheets is None and sheets.sheets.phi == pytest.approx([1.0])
    assert light_transmittance(plain, sun) == pytest.approx([math.exp(-0.5)], rel=1e-6)
    assert light_transmittance(sheets, sun) == pytest.approx([1.0], abs=1e-12)
    img = render(sheets, sun_scene())
    # coverage (the eye side is unchanged) x the unshadowed facet's Kd E / pi
    want = E_SUN / math.pi * (1 - math.exp(-1.0))
    assert img[..., :3].mean() == pytest.approx(want, rel=1e-4)
    assert img[..., 3].mean() == pytest.approx(1 - math.exp(-1.0), rel=1e-4)


@pytest.mark.parametrize("kind", ["improved", "basic", "isotropic"])
def test_other_sheets_still_shadow(kind):
    """Two walls in two voxels, sun from above: the upper one is fully lit, the lower one is
    shadowed by the upper one's voxel (a different voxel: no correction) exactly as without
    sheets but for its own half path."""
    mesh = mesh_of([grid_plane(4, z=0.5), grid_plane(4, z=1.5)])
    grid = Grid((0.0, 0.0, 0.0), 1.0, (1, 1, 2))
    sun = load_scene(sun_scene()).lights[0]
    plain = bake(mesh, grid, kind=kind, model="plain").texture
    sheets = bake(mesh, grid, kind=kind, sheets=True, model="plain").texture
    T0, T1 = light_transmittance(plain, sun), light_transmittance(sheets, sun)
    rho = plain.density_at(np.tile([[0.0, 0.0, 1.0]], (2, 1)))  # per voxel toward the sun
    assert T1[1] == pytest.approx(1.0, abs=1e-12)
    assert T1[0] == pytest.approx(math.exp(-rho[1]), rel=1e-6)  # the upper voxel, whole
    assert T0[0] == pytest.approx(math.exp(-rho[1] - 0.5 * rho[0]), rel=1e-6)


def oblique_wall(n_vox=6, slope=0.5):
    """A tessellated plane z = 0.5 + slope * x across n_vox voxels in x (one sheet)."""
    xs = np.linspace(0.0, n_vox, 4 * n_vox + 1)
    ys = np.linspace(0.0, 1.0, 5)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    v = np.column_stack([X.ravel(), Y.ravel(), 0.5 + slope * X.ravel() / n_vox])
    nx, ny = len(xs), len(ys)
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return v, f


def test_a_surface_continuing_into_the_next_voxels_does_not_shadow_itself():
    """A plane lit at a grazing angle: its light path from each voxel centre runs through the
    next voxels the same plane crosses. Near ones (main sheet = own) lose the shared share;
    with one sheet everywhere the light is (almost) unattenuated."""
    mesh = mesh_of([oblique_wall()])
    grid = Grid((0.0, 0.0, 0.0), 1.0, (6, 1, 1))
    sun = load_scene(sun_scene((0.95, 0.0, 0.31))).lights[0]  # along the plane, slightly above
    plain = bake(mesh, grid, model="plain").texture
    tex = bake(mesh, grid, sheets=True, model="plain").texture
    assert np.all(tex.sheets.phi == 1.0) and len(np.unique(tex.sheets.main)) == 1
    T0, T1 = light_transmittance(plain, sun), light_transmittance(tex, sun)
    assert np.all(T1[:-1] > T0[:-1] + 0.25)  # every voxel with neighbours toward the light
    assert np.all(T1 > 0.999)
    # the own voxel alone recovers less: switch the neighbours off by giving them other ids
    own_only = bake(mesh, grid, sheets=True, model="plain").texture
    own_only.sheets.main = np.arange(tex.n_voxels)
    T2 = light_transmittance(own_only, sun)
    assert np.all(T2[:-2] < T1[:-2] - 0.05)


def test_the_same_sheet_far_away_still_shadows():
    """A U-shaped sheet (two parallel walls joined by a smooth bend far to the side): beyond
    SHEET_REACH voxels the other arm is an occluder like any other."""
    gap = int(SHEET_REACH) + 2  # voxels between the arms
    lower = grid_plane(4, z=0.5)
    upper = grid_plane(4, z=0.5 + gap)
    # join them with a smooth half-cylinder off the grid (x > 1), so the arms are one sheet
    t = np.linspace(-np.pi / 2, np.pi / 2, 24)
    cx, cz, r = 1.0, 0.5 + gap / 2, gap / 2
    ring = np.column_stack([cx + r * np.cos(t), cz + r * np.sin(t)])
    ring[0], ring[-1] = (1.0, 0.5), (1.0, 0.5 + gap)  # exactly on the arms' edges: they weld
    ys = np.linspace(0.0, 1.0, 5)
    v = np.array([[x, y, z] for x, z in ring for y in ys])
    idx = np.arange(len(v)).reshape(len(ring), len(ys))
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    mesh = mesh_of([lower, upper, (v, f)], two_sided=True)
    assert len(np.unique(face_sheets(mesh))) == 1
    grid = Grid((0.0, 0.0, 0.0), 1.0, (1, 1, gap + 1))
    sun = load_scene(sun_scene()).lights[0]
    tex = bake(mesh, grid, sheets=True, model="plain").texture
    T = light_transmittance(tex, sun)
    k = tex.grid.unravel(tex.voxels)[:, 2]
    rho_up = tex.density_at(np.array([[0.0, 0.0, 1.0]] * tex.n_voxels))[k == gap][0]
    assert T[k == gap][0] == pytest.approx(1.0, abs=1e-12)  # the top arm: its own sheet
    assert T[k == 0][0] == pytest.approx(math.exp(-rho_up), rel=1e-5)  # shadowed by it


def test_random_leaves_barely_change():
    """Many small separate leaves per voxel: phi ~ 1/k, so the correction is their own share."""
    tree = make_tree(polygons=3000)
    grid = Grid.from_bounds(*tree.bounds(), 10)
    sun = load_scene(sun_scene((0.3, -0.4, 0.87))).lights[0]
    plain = bake(tree, grid, model="plain").texture
    sheets = bake(tree, grid, sheets=True, model="plain").texture
    T0, T1 = light_transmittance(plain, sun), light_transmittance(sheets, sun)
    assert np.all(T1 >= T0 - 1e-12)
    crowded = np.diff(plain.offsets) >= 8
    assert np.median(T1[crowded] / T0[crowded]) < 1.15


# -- storage and settings -------------------------------------------------------------------

def test_sheet_arrays_round_trip_and_are_checked(tmp_path):
    tree = make_tree(polygons=1000)
    grid = Grid.from_bounds(*tree.bounds(), 10)
    for kind in ("improved", "basic", "isotropic"):
        tex = bake(tree, grid, kind=kind, sheets=True, model="plain").texture
        prefix = os.path.join(tmp_path, kind)
        store.save(prefix, tex)
        back = store.load(prefix).sheets
        assert np.max(np.abs(back.phi - tex.sheets.phi)) <= 0.5 / 255 + 1e-12
        assert np.max(np.abs(back.main_share - tex.sheets.main_share)) <= 0.5 / 255 + 1e-12
        assert np.array_equal(back.main, tex.sheets.main)
        assert store.load(prefix).params["sheets"] is True
    plain = bake(tree, grid, model="plain").texture
    store.save(os.path.join(tmp_path, "plain"), plain)
    assert store.load(os.path.join(tmp_path, "plain")).sheets is None
    # bad sheets are refused before anything is written
    from core.errors import InputError

    for name, bad in (("main", lambda t: t.sheets.main[:-1]), ("phi", lambda t: t.sheets.phi * np.nan),
                      ("main", lambda t: t.sheets.main - 10 ** 9)):
        tex = bake(tree, grid, sheets=True, model="plain").texture
        setattr(tex.sheets, name, bad(tex))
        with pytest.raises(InputError, match=f"sheets.{name}"):
            store.save(os.path.join(tmp_path, "bad"), tex)
        assert not os.path.exists(os.path.join(tmp_path, "bad.a3t"))
    # a file whose sheet array is truncated is a format error naming it
    from core import sidecar

    prefix = os.path.join(tmp_path, "improved")
    header, arrays = sidecar.read_sidecar(prefix + ".a3t")
    arrays["sheet_main"] = arrays["sheet_main"][:-1]
    tmp = sidecar.prepare_sidecar(prefix + ".a3t", header, arrays)
    sidecar.commit(tmp, prefix + ".a3t")
    with pytest.raises(FormatError, match="sheet_main"):
        store.load(prefix)


def test_cli_bake_sheets(tmp_path, cli):
    out = os.path.join(tmp_path, "t")
    r = cli("bake", "sample:flakes-random", "--resolution", "8", "--sheets", "--out", out)
    assert r.returncode == 0, r.stderr
    assert store.load(out).sheets is not None


def test_cli_bake_default_model_and_model_plain(tmp_path, cli):
    """The CLI bakes the correlated model by default; ``--model plain`` is the method's model
    (no correlation arrays); a wrong name is a one-line error."""
    for args, stored in (((), True), (("--model", "plain"), False)):
        out = os.path.join(tmp_path, "m" + str(len(args)))
        r = cli("bake", "sample:flakes-random", "--resolution", "8", *args, "--out", out)
        assert r.returncode == 0, r.stderr
        tex = store.load(out)
        assert (tex.correlation is not None) == stored
        assert tex.params["model"] == ("correlated" if stored else "plain")
    r = cli("bake", "sample:flakes-random", "--resolution", "8", "--model", "exact",
            "--out", os.path.join(tmp_path, "x"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_closed_bodies_are_one_sided_in_the_default_model_only():
    """A closed box of a two-sided material, half its triangles rewound: the default bake makes
    its 12 faces one-sided facing out (``closed_faces``), so from above only the top wall
    blocks -- the voxel's density toward the eye is the top's, as a one-sided box wound
    outward gives; the plain model keeps the material two-sided (both walls), and a cut-out
    material (an image with alpha < 1) stays two-sided too."""
    box = box_mesh()
    rewound = np.random.default_rng(5).random(box.n_faces) < 0.5
    f = box.faces.copy()
    f[rewound] = f[rewound][:, ::-1]
    mixed = Mesh(box.vertices * 0.5 + 0.25, f, None, None, [Material("m", two_sided=True)])
    outward = Mesh(box.vertices * 0.5 + 0.25, box.faces, None, None,
                   [Material("m", two_sided=False)])
    grid = Grid((0, 0, 0), 1.0, (1, 1, 1))
    up = np.array([[0.0, 0.0, 1.0]])
    default = bake(mixed, grid)
    assert default.stats["closed_faces"] == 12
    one = bake(outward, grid, model="plain").texture.density_at(up)
    np.testing.assert_allclose(default.texture.density_at(up), one, rtol=1e-9)
    plain = bake(mixed, grid, model="plain")
    assert plain.stats["closed_faces"] == 0
    assert plain.texture.density_at(up)[0] == pytest.approx(2.0 * one[0], rel=1e-9)
    image = np.ones((2, 2, 4), np.float32)
    image[0, 0, 3] = 0.5
    uvs = np.zeros((box.n_faces, 3, 2))
    cut = Mesh(mixed.vertices, f, None, uvs, [Material("m", two_sided=True, image=image)])
    assert bake(cut, grid).stats["closed_faces"] == 0


def test_edge_pairs_follow_rewound_and_renumbered_faces():
    """The bake sorts the edges once (core.sheets.edge_pairs) and carries them through its
    rewound (closed bodies) and renumbered (merge order) meshes: face_sheets on the carried
    pairs equals face_sheets recomputed on the final mesh (sheets, shells, flips; the joined
    lengths summed per sheet)."""
    from core.sheets import edge_pairs

    tree = make_tree(seed=3, polygons=600)
    box = box_mesh()
    mesh = Mesh(np.concatenate([tree.vertices, box.vertices + 5.0]),
                np.concatenate([tree.faces, box.faces + len(tree.vertices)]))
    rng = np.random.default_rng(7)
    flipped = rng.random(mesh.n_faces) < 0.3
    order = rng.permutation(mesh.n_faces)
    f = np.where(flipped[:, None], mesh.faces[:, ::-1], mesh.faces)
    final = Mesh(mesh.vertices, f).take_faces(order)
    carried = edge_pairs(mesh).rewound(flipped).take(order)
    want = face_sheets(final, with_joins=True, with_flip=True, with_shells=True)
    got = face_sheets(final, with_joins=True, with_flip=True, with_shells=True, pairs=carried)
    for a, b in zip(want[:1] + want[2:], got[:1] + got[2:]):
        np.testing.assert_array_equal(a, b)
    sheet = want[0]
    np.testing.assert_allclose(np.bincount(sheet, weights=got[1]),
                               np.bincount(sheet, weights=want[1]), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(closed_bodies(final, pairs=carried)[1], closed_bodies(final)[1])


def _icosahedron(r=0.3, c=0.5):
    p = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p],
                  [0, -1, -p], [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                  [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                  [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                  [8, 6, 7], [9, 8, 1]])
    return Mesh(v / np.linalg.norm(v[0]) * r + c, f)


def test_a_closed_sheet_has_the_size_of_a_square_of_its_area():
    """An icosahedron is one closed sheet (42 deg between neighbours' normals, no free edge):
    its perimeter less its joined edges is 0 up to rounding, so its size is sqrt(A), the
    size 4 A / P gives a square leaf -- not 0 or ~1e16 as the rounding fell before."""
    ico = _icosahedron()
    assert len(np.unique(face_sheets(ico))) == 1 and closed_bodies(ico)[0].all()
    grid = Grid((0, 0, 0), 1.0, (1, 1, 1))
    size = bake(ico, grid).texture.correlation.size
    assert size[0] == pytest.approx(np.sqrt(ico.total_area()), rel=1e-9)
