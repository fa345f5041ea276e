"""sample_blends/*.blend: the reference scenes written by scripts/make_sample_blends.py."""
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")

BLENDS = Path(__file__).resolve().parents[1] / "sample_blends"


@pytest.fixture
def open_blend():
    def _open(name):
        bpy.ops.wm.open_mainfile(filepath=str(BLENDS / name))
        return bpy.context.scene
    yield _open
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _check_scene(scene):
    assert scene.render.engine == "CYCLES"
    assert scene.render.film_transparent
    assert tuple(scene.world.color) == (0.0, 0.0, 0.0)
    cam = scene.camera
    assert cam is not None and cam.data.type == "PERSP" and cam.data.sensor_fit == "VERTICAL"
    assert cam.data.angle_y == pytest.approx(0.698, abs=0.01)
    suns = [o for o in scene.objects if o.type == "LIGHT" and o.data.type == "SUN"]
    assert len(suns) == 1 and suns[0].data.energy == pytest.approx(3.0)


def _flat_shaded(me):
    """The conventions' geometric normals: Cycles renders the scene as the bake sees it."""
    import numpy as np

    smooth = np.zeros(len(me.polygons), dtype=bool)
    me.polygons.foreach_get("use_smooth", smooth)
    return not smooth.any()


def _principled(mat):
    return any(n.bl_idname == "ShaderNodeBsdfPrincipled" for n in mat.node_tree.nodes)


def test_tree_blend(open_blend):
    scene = open_blend("tree.blend")
    _check_scene(scene)
    meshes = [o for o in scene.objects if o.type == "MESH"]
    assert len(meshes) == 1
    me = meshes[0].data
    assert len(me.polygons) > 50_000
    assert _flat_shaded(me)
    assert len(me.materials) == 5 and all(_principled(m) for m in me.materials)
    leaf = me.materials[1]
    assert any(n.bl_idname == "ShaderNodeNewGeometry" for n in leaf.node_tree.nodes)
    bsdf = leaf.node_tree.nodes["Principled BSDF"]
    assert bsdf.inputs["Base Color"].is_linked  # front/back mix
    assert bsdf.inputs["Roughness"].default_value == pytest.approx((2 / 22) ** 0.5, abs=1e-4)
    assert me.materials[0].node_tree.nodes["Principled BSDF"].inputs[
        "Specular IOR Level"].default_value == 0.0
    assert BLENDS.joinpath("tree.blend").stat().st_size < 20e6


def test_flakes_blend(open_blend):
    scene = open_blend("flakes.blend")
    _check_scene(scene)
    obj = scene.objects["flakes_random"]
    assert len(obj.data.polygons) == 40_000
    assert scene.objects["flakes_horizontal"].hide_render
    assert all(_flat_shaded(scene.objects[n].data) for n in ("flakes_random", "flakes_horizontal"))


def _blender_mesh():
    import importlib.util

    path = BLENDS.parent / "aniso3dtex_addon" / "blender_mesh.py"
    spec = importlib.util.spec_from_file_location("aniso3dtex_blender_mesh_test", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_mesh_to_object_uvs_and_textures(open_blend, real_assets):
    import numpy as np

    from core.meshio import load_mesh

    real = real_assets / "littlePlant" / "littlePlant.obj"
    bpy.ops.wm.read_factory_settings(use_empty=True)
    mesh = load_mesh(real, scale=0.01, y_up=True)
    bm = _blender_mesh()
    obj = bm.mesh_to_object(mesh, "plant")
    me = obj.data
    assert len(me.polygons) == mesh.n_faces
    co = np.empty(3 * len(me.vertices), np.float32)
    me.vertices.foreach_get("co", co)
    assert np.allclose(co.reshape(-1, 3), mesh.vertices, atol=1e-6)
    uv = np.empty(2 * len(me.loops), np.float32)
    me.uv_layers["UVMap"].uv.foreach_get("vector", uv)
    assert np.allclose(uv.reshape(-1, 3, 2), mesh.uvs, atol=1e-6)
    mi = np.empty(len(me.polygons), np.int32)
    me.polygons.foreach_get("material_index", mi)
    assert np.array_equal(mi, mesh.material)
    for mat, src in zip(me.materials, mesh.materials):
        tex = [n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeTexImage"]
        assert len(tex) == 1
        img = tex[0].image
        assert img.packed_file is not None and img.colorspace_settings.name == "Linear Rec.709"
        px = np.empty(len(img.pixels), np.float32)
        img.pixels.foreach_get(px)
        assert np.allclose(px.reshape(src.image.shape)[::-1], src.image, atol=1e-5)


def test_phong_mapping_round_trip():
    bm = _blender_mesh()
    for n in (1.0, 20.0, 500.0):
        assert bm.n_from_roughness(bm.roughness_from_n(n)) == pytest.approx(n)
    assert bm.ks_from_level(bm.level_from_ks(0.05)) == pytest.approx(0.05)
    assert bm.level_from_ks(0.0) == 0.0 and bm.level_from_ks(1.0) == 1.0
