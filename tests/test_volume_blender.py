"""aniso3dtex_addon.volume in headless Blender: a Volume object linked to our .vdb, in the
right place, with a material that renders (tiny Cycles CPU render)."""
import importlib

import numpy as np
import pytest

from core import vdb as V
from core.grid import Grid

bpy = pytest.importorskip("bpy")


@pytest.fixture
def volume(extension):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield importlib.import_module(extension.__name__ + ".aniso3dtex_addon.volume")
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _cube(path, origin=(-0.5, -0.5, -0.5), h=0.125, n=8, density=1.0):
    g = Grid(origin, h, (n, n, n))
    vox = np.arange(g.size)
    V.write_vdb(path, g, vox, density=np.full(g.size, density),
                color=np.tile([0.8, 0.2, 0.1], (g.size, 1)), metadata={"test": True}, pair_id="cube")
    return g


def _world_box(obj):
    import mathutils
    bb = np.array([obj.matrix_world @ mathutils.Vector(c) for c in obj.bound_box])
    return bb.min(axis=0), bb.max(axis=0)


def test_object_grids_material_and_placement(volume, tmp_path):
    g = _cube(str(tmp_path / "cube.vdb"))
    obj = volume.volume_from_vdb(str(tmp_path / "cube.vdb"))
    assert obj.type == "VOLUME" and obj.name == "Aniso3DTex Volume"
    assert obj.data.grids.load(), obj.data.grids.error_message
    names = {gr.name for gr in obj.data.grids}
    assert {"density", "color", "index"} <= names
    # Cube of 8 voxels (one OpenVDB leaf, so Blender's leaf-level bounds are exact).
    lo, hi = _world_box(obj)
    assert np.allclose(lo, g.lower, atol=1e-6) and np.allclose(hi, g.upper, atol=1e-6)
    assert np.allclose(np.array(obj.matrix_world), np.eye(4))
    nt = obj.data.materials[0].node_tree
    attrs = {n.attribute_name for n in nt.nodes if n.bl_idname == "ShaderNodeAttribute"}
    assert attrs == {"density", "color"}
    scale = nt.nodes[volume._SCALE_NODE]
    assert scale.inputs[1].default_value == pytest.approx(1 / g.h)


def test_same_name_reuses_and_reloads(volume, tmp_path):
    _cube(str(tmp_path / "a.vdb"))
    obj = volume.volume_from_vdb(str(tmp_path / "a.vdb"))
    g2 = _cube(str(tmp_path / "b.vdb"), origin=(1.0, 2.0, 3.0), h=0.25)
    obj2 = volume.volume_from_vdb(str(tmp_path / "b.vdb"))
    assert obj2 == obj and len(bpy.data.objects) == 1 and len(bpy.data.volumes) == 1
    lo, hi = _world_box(obj2)
    assert np.allclose(lo, g2.lower, atol=1e-6) and np.allclose(hi, g2.upper, atol=1e-6)
    assert obj2.data.materials[0].node_tree.nodes[volume._SCALE_NODE].inputs[1].default_value \
        == pytest.approx(4.0)


def test_cycles_render_alpha(volume, tmp_path):
    _cube(str(tmp_path / "cube.vdb"))  # optical depth 8 through the cube: alpha ~ 1
    volume.volume_from_vdb(str(tmp_path / "cube.vdb"))
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.cycles.samples = 16
    sc.cycles.use_adaptive_sampling = False
    sc.cycles.use_denoising = False
    sc.cycles.max_bounces = 0
    sc.render.resolution_x = sc.render.resolution_y = 64
    sc.render.resolution_percentage = 100
    sc.render.film_transparent = True
    cam = bpy.data.cameras.new("cam")
    cam.type = "ORTHO"
    cam.ortho_scale = 3.0
    co = bpy.data.objects.new("cam", cam)
    sc.collection.objects.link(co)
    co.location = (0, -4, 0)
    co.rotation_euler = (np.pi / 2, 0, 0)  # looks along +y at the cube
    sc.camera = co
    sc.render.image_settings.file_format = "OPEN_EXR"
    sc.render.filepath = str(tmp_path / "r.exr")
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(str(tmp_path / "r.exr"))
    px = np.empty(64 * 64 * 4, np.float32)
    img.pixels.foreach_get(px)
    alpha = px.reshape(64, 64, 4)[..., 3]
    assert alpha[32, 32] > 0.5
    assert alpha[1, 1] < 0.01 and alpha[62, 62] < 0.01
    # The 1 m cube covers 64/3 px around the centre: rows/cols ~21..43.
    cols = np.where(alpha.max(axis=0) > 0.5)[0]
    assert 20 <= cols.min() <= 24 and 40 <= cols.max() <= 44
