"""core.meshio: OBJ round trip, the real assets, bad inputs, axis conversion."""
from pathlib import Path

import numpy as np
import pytest

from core.errors import InputError
from core.mesh import Material, Mesh
from core.meshio import load_mesh, write_obj
from core.samples import make_tree

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
DECO = REAL / "decorativePlant" / "decorativePlant.obj"
LITTLE = REAL / "littlePlant" / "littlePlant.obj"
needs_real = pytest.mark.usefixtures("real_assets")  # skip locally, fail in CI when missing


@pytest.fixture(scope="module")
def tree():
    return make_tree(seed=0)


def test_tree_round_trip(tree, tmp_path):
    path = write_obj(tree, tmp_path / "tree.obj")
    assert (tmp_path / "tree.mtl").is_file()
    back = load_mesh(path)
    assert back.n_faces == tree.n_faces
    np.testing.assert_allclose(back.face_areas(), tree.face_areas(), rtol=1e-9)
    assert back.total_area() == pytest.approx(tree.total_area(), rel=1e-12)
    assert np.array_equal(back.material, tree.material)  # the tree is grouped by material
    for a, b in zip(back.materials, tree.materials):
        assert a.name == b.name
        assert a.kd == pytest.approx(b.kd) and a.ks == pytest.approx(b.ks)
        assert a.n == pytest.approx(b.n)
    assert not list(tmp_path.glob("*.tmp"))


def test_round_trip_uvs_and_image(tmp_path):
    img = np.zeros((2, 3, 4), np.float32)
    img[..., 0] = 1.0
    img[..., 3] = 1.0
    m = Mesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]], [1, 0],
             np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float),
             [Material("a b", kd=(0.1, 0.2, 0.3)), Material("tex", image=img)])
    back = load_mesh(write_obj(m, tmp_path / "q.obj"))
    order = np.argsort(m.material, kind="stable")
    assert np.allclose(back.uvs, m.uvs[order])
    assert [x.name for x in back.materials] == ["a_b", "tex"]
    assert back.materials[1].image.shape == (2, 3, 4)
    # map_Kd replaces Kd on reading (Blender's importer), so the written image carries kd
    assert back.materials[1].kd == (1.0, 1.0, 1.0)
    assert np.allclose(back.materials[1].image[..., 0], 0.8, atol=2e-3)


@needs_real
def test_decorative_plant():
    m = load_mesh(DECO, scale=0.01, y_up=True)
    assert len(m.materials) == 5
    names = {x.name: x for x in m.materials}
    assert set(names) == {"Branches", "GroundMat", "Leaves", "PotMat", "Wood"}
    assert names["Leaves"].kd == pytest.approx((0.35, 0.45, 0.26))
    # as Blender's importer builds it (Specular IOR Level = Ks 0.3, Roughness = 1 -
    # sqrt(Ns / 1000)) through the add-on's Principled -> Phong convention
    r = 1 - np.sqrt(20 / 1000)
    assert names["PotMat"].ks == pytest.approx(0.08 * 0.3)
    assert names["PotMat"].n == pytest.approx(2 / r**2 - 2)
    assert m.n_faces == 2 * 31714  # all quads, fan-triangulated
    lo, hi = m.bounds()
    assert 0.9 < hi[2] - lo[2] < 1.2  # about a metre tall once in metres, Z-up
    assert m.uvs is None


@needs_real
def test_little_plant_textures():
    m = load_mesh(LITTLE, scale=0.01, y_up=True)
    assert len(m.materials) == 3 and m.n_faces == 2232
    assert m.uvs is not None and m.uvs.shape == (2232, 3, 2)
    # every group keeps its UVs (trimesh's OBJ loader drops those of two groups)
    for i, mat in enumerate(m.materials):
        assert mat.image is not None and mat.image.shape == (256, 256, 4)
        assert mat.image.dtype == np.float32 and 0 <= mat.image.min() and mat.image.max() <= 1
        uv = m.uvs[m.material == i]
        assert uv.std() > 0.01
    assert np.all((m.uvs >= 0) & (m.uvs <= 1))
    assert m.bounds()[0][2] == pytest.approx(0.0, abs=1e-6)


def test_y_up_and_scale(tmp_path):
    p = tmp_path / "tiny.obj"
    p.write_text("v 1 2 3\nv 4 5 6\nv 7 8 10\nf 1 2 3\n")
    m = load_mesh(p, y_up=True, scale=0.5)
    assert np.allclose(m.vertices, 0.5 * np.array([[1, -3, 2], [4, -6, 5], [7, -10, 8]]))
    assert np.allclose(load_mesh(p).vertices[0], [1, 2, 3])


def test_obj_features(tmp_path):
    """Quads, negative indices, v//vn, a missing MTL, faces before any usemtl."""
    p = tmp_path / "mix.obj"
    p.write_text("mtllib nowhere.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
                 "vn 0 0 1\nf 1//1 2//1 3//1 4//1\nusemtl red\nf -4//1 -2//1 -1//1\n")
    with pytest.warns(UserWarning, match="nowhere"):
        m = load_mesh(p)
    assert m.n_faces == 3
    assert [x.name for x in m.materials] == ["default", "red"]
    assert m.material.tolist() == [0, 0, 1]
    assert m.faces[2].tolist() == [0, 2, 3]


@pytest.mark.parametrize("name, text, match", [
    ("missing.obj", None, "no such file"),
    ("garbage.obj", "\x00\x01\x02garbage", "not an OBJ"),
    ("empty.obj", "# nothing\nv 0 0 0\n", "no faces"),
    ("bad.ply", "this is not a ply file\n", "cannot read PLY"),
    ("mesh.xyz", "1 2 3\n", "unknown mesh format"),
])
def test_bad_inputs(tmp_path, name, text, match):
    p = tmp_path / name
    if text is not None:
        p.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        load_mesh(p)
    assert name in str(info.value) and "\n" not in str(info.value)


def test_trimesh_formats(tmp_path, tree):
    import trimesh

    small = make_tree(polygons=3000)
    tm = trimesh.Trimesh(small.vertices, small.faces, process=False)
    for suffix in (".ply", ".stl", ".glb"):
        p = tmp_path / f"t{suffix}"
        tm.export(p)
        m = load_mesh(p)
        assert m.n_faces == small.n_faces
        assert m.total_area() == pytest.approx(small.total_area(), rel=1e-5)


def test_scene_transforms_and_materials(tmp_path):
    import trimesh

    box = trimesh.creation.box()
    scene = trimesh.Scene()
    scene.add_geometry(box, node_name="a", geom_name="a")
    b = box.copy()
    b.visual = trimesh.visual.TextureVisuals(
        material=trimesh.visual.material.PBRMaterial(baseColorFactor=[0.2, 0.4, 0.6, 1.0]))
    scene.add_geometry(b, node_name="b", geom_name="b",
                       transform=trimesh.transformations.translation_matrix([10, 0, 0]))
    p = tmp_path / "scene.glb"
    scene.export(p)
    m = load_mesh(p)
    assert m.n_faces == 24 and len(m.materials) == 2
    lo, hi = m.bounds()
    assert hi[0] == pytest.approx(10.5)
    assert any(np.allclose(x.kd, (0.2, 0.4, 0.6), atol=0.01) for x in m.materials)


def test_obj_reader_handles_layout_variants(tmp_path):
    """Indented and CRLF lines, tabs, vertex colours, negative (relative) indices, mixed
    v/vt and v//vn tokens, a quad, comments, no final newline: the same triangles as plain."""
    plain = ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
             "f 1/1 2/2 3/3 4/4\n")
    odd = ("# a comment\r\n  v 0 0 0 0.5 0.5 0.5\r\n\tv 1 0 0\r\nv\t1 1 0\r\nv 0 1 0\r\n"
           "vt 0 0\r\nvt 1 0\r\nvt 1 1\r\nvt 0 1\r\n   \r\nf -4/-4 -3/-3 -2/-2 -1/-1")
    a_path, b_path = tmp_path / "a.obj", tmp_path / "b.obj"
    a_path.write_text(plain)
    b_path.write_bytes(odd.encode())
    a, b = load_mesh(a_path), load_mesh(b_path)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.uvs, b.uvs)
    assert len(b.faces) == 2
    mixed = tmp_path / "c.obj"
    mixed.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nvn 0 0 1\nf 1//1 2 3/0/1\n")
    assert load_mesh(mixed).faces.tolist() == [[0, 1, 2]]
    bad = tmp_path / "d.obj"
    bad.write_text("v 0 0 zero\nv 1 0 0\nv 1 1 0\nf 1 2 3\n")
    with pytest.raises(InputError, match="d.obj"):
        load_mesh(bad)
