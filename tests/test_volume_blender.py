"""aniso3dtex_addon.volume in headless Blender: a Volume object linked to our .vdb, in the
right place, with a material that renders (tiny Cycles CPU renders, 16 spp): density applied
once, the directional material's extinction depends on the direction, relative paths, a
renamed source object updates its Volume."""
import importlib

import numpy as np
import pytest

from core import sggx, side_color, vdb as V
from core.grid import Grid

bpy = pytest.importorskip("bpy")


@pytest.fixture
def volume(extension):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield importlib.import_module(extension.__name__ + ".aniso3dtex_addon.volume")
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _cube(path, origin=(-0.5, -0.5, -0.5), h=0.125, n=8, density=1.0, flakes=None):
    """An n^3 cube of constant density; its SGGX grids are those of horizontal flakes of
    projected area ``flakes`` per voxel seen from above (sigma(w) = flakes |w_z|), or of the
    isotropic density when None."""
    g = Grid(origin, h, (n, n, n))
    vox = np.arange(g.size)
    s = np.zeros((g.size, 6))
    if flakes is None:
        s[:, :3] = density ** 2
    else:
        s[:, 2] = flakes ** 2
    V.write_vdb(path, g, vox, density=np.full(g.size, density),
                color=np.tile([0.8, 0.2, 0.1], (g.size, 1)), metadata={"test": True}, pair_id="cube",
                extra={**{name: s[:, k] for k, name in enumerate(sggx.GRIDS)},
                       # one colour per voxel: no side term (core.side_color), but the
                       # Directional material reads the grids (core.sggx.VOLUME_GRIDS)
                       **{name: np.zeros(g.size) for name in side_color.GRIDS}})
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
    assert attrs == {"color"}
    pv = nt.nodes[volume.PRINCIPLED_NODE]
    # density applied once: the Density Attribute times a constant 1/h, nothing linked in
    assert pv.inputs["Density Attribute"].default_value == "density"
    assert not pv.inputs["Density"].is_linked
    assert pv.inputs["Density"].default_value == pytest.approx(1 / g.h)
    assert volume.material_kind(obj) == "ISOTROPIC"


def test_same_name_reuses_and_reloads(volume, tmp_path):
    _cube(str(tmp_path / "a.vdb"))
    obj = volume.volume_from_vdb(str(tmp_path / "a.vdb"))
    g2 = _cube(str(tmp_path / "b.vdb"), origin=(1.0, 2.0, 3.0), h=0.25)
    obj2 = volume.volume_from_vdb(str(tmp_path / "b.vdb"))
    assert obj2 == obj and len(bpy.data.objects) == 1 and len(bpy.data.volumes) == 1
    lo, hi = _world_box(obj2)
    assert np.allclose(lo, g2.lower, atol=1e-6) and np.allclose(hi, g2.upper, atol=1e-6)
    pv = obj2.data.materials[0].node_tree.nodes[volume.PRINCIPLED_NODE]
    assert pv.inputs["Density"].default_value == pytest.approx(4.0)


def _render_setup(tmp_path, location=(0, -4, 0), rotation=(np.pi / 2, 0, 0)):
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
    co.location = location
    co.rotation_euler = rotation
    sc.camera = co
    sc.render.image_settings.file_format = "OPEN_EXR"


def _render_alpha(tmp_path, name="r"):
    return _render_rgba(name, tmp_path)[..., 3]


def test_cycles_render_alpha(volume, tmp_path):
    _cube(str(tmp_path / "cube.vdb"))  # optical depth 8 through the cube: alpha ~ 1
    volume.volume_from_vdb(str(tmp_path / "cube.vdb"))
    _render_setup(tmp_path)  # looks along +y at the cube
    alpha = _render_alpha(tmp_path)
    assert alpha[32, 32] > 0.5
    assert alpha[1, 1] < 0.01 and alpha[62, 62] < 0.01
    # The 1 m cube covers 64/3 px around the centre: rows/cols ~21..43.
    cols = np.where(alpha.max(axis=0) > 0.5)[0]
    assert 20 <= cols.min() <= 24 and 40 <= cols.max() <= 44


def _centre_alpha(alpha):
    return float(alpha[24:40, 24:40].mean())


def test_density_is_applied_once(volume, tmp_path):
    # 0.0625 per voxel over 8 voxels: optical depth 0.5, alpha 1 - e^-0.5 = 0.39 (applied
    # twice it would be 1 - e^-0.03125 = 0.03); Cycles' trilinear lookup thins the outer half
    # voxels a little
    _cube(str(tmp_path / "cube.vdb"), density=0.0625)
    volume.volume_from_vdb(str(tmp_path / "cube.vdb"))
    _render_setup(tmp_path)
    a = _centre_alpha(_render_alpha(tmp_path))
    assert a == pytest.approx(1 - np.exp(-0.5), rel=0.12), a


def test_directional_material_depends_on_direction(volume, tmp_path):
    # horizontal flakes: sigma = 0.25 |w_z| per voxel -> optical depth 2 from above, 0 from the side
    _cube(str(tmp_path / "cube.vdb"), density=0.125, flakes=0.25)
    obj = volume.volume_from_vdb(str(tmp_path / "cube.vdb"), material="DIRECTIONAL")
    assert volume.material_kind(obj) == "DIRECTIONAL"
    assert bpy.context.scene.cycles.shading_system  # OSL on
    _render_setup(tmp_path)
    side = _centre_alpha(_render_alpha(tmp_path, "side"))
    _render_setup(tmp_path, location=(0, 0, 4), rotation=(0, 0, 0))
    top = _centre_alpha(_render_alpha(tmp_path, "top"))
    assert top == pytest.approx(1 - np.exp(-2.0), rel=0.08), top
    assert side < 0.02, side


def _render_rgba(name, tmp_path):
    sc = bpy.context.scene
    sc.render.filepath = str(tmp_path / f"{name}.exr")
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(str(tmp_path / f"{name}.exr"))
    px = np.empty(64 * 64 * 4, np.float32)
    img.pixels.foreach_get(px)
    return px.reshape(64, 64, 4)


def test_directional_follows_the_scenes_sun(volume, tmp_path):
    # Horizontal flakes (sigma = 0.25 |w_z| per voxel, optical depth 2 through the cube) seen
    # from above. Lit from straight above, each flake's top is seen and lit: single
    # scattering gives albedo E / (2 pi) (1 - e^-4) (eye and light paths both of depth
    # 2 per unit depth); lit from below, the tops the eye sees are unlit: black, where the
    # Henyey-Greenstein lobe alone would show the light coming through.
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy, sun.data.angle = 1.0, 0.0
    bpy.context.scene.collection.objects.link(sun)
    _cube(str(tmp_path / "cube.vdb"), density=0.125, flakes=0.25)
    obj = volume.volume_from_vdb(str(tmp_path / "cube.vdb"), material="DIRECTIONAL")
    script = obj.data.materials[0].node_tree.nodes[volume.SCRIPT_NODE]
    assert script.inputs["UseLight"].default_value == 1
    _render_setup(tmp_path, location=(0, 0, 4), rotation=(0, 0, 0))
    above = _render_rgba("above", tmp_path)[24:40, 24:40].mean(axis=(0, 1))
    expected = 0.8 / (2 * np.pi) * (1 - np.exp(-4.0))
    assert above[0] == pytest.approx(expected, rel=0.1), (above, expected)
    assert above[1] / above[0] == pytest.approx(0.25, rel=0.1)  # the colour grid's hue
    sun.rotation_euler = (0.4, 1.1, 0.3)  # after the import: the drivers follow it
    bpy.context.view_layer.update()
    toward = tuple(sun.matrix_world.col[2].xyz)  # a sun shines along its local -Z
    assert tuple(script.inputs["Light"].default_value) == pytest.approx(toward, abs=1e-6)
    sun.rotation_euler = (np.pi, 0, 0)
    bpy.context.view_layer.update()
    assert tuple(script.inputs["Light"].default_value) == pytest.approx((0, 0, -1), abs=1e-6)
    below = _render_rgba("below", tmp_path)[24:40, 24:40].mean(axis=(0, 1))
    assert below[0] < 0.02 * above[0], (below, above)


def test_directional_without_a_sun_uses_the_lobe(volume, tmp_path):
    _cube(str(tmp_path / "cube.vdb"), density=0.125, flakes=0.25)
    obj = volume.volume_from_vdb(str(tmp_path / "cube.vdb"), material="DIRECTIONAL")
    script = obj.data.materials[0].node_tree.nodes[volume.SCRIPT_NODE]
    assert script.inputs["UseLight"].default_value == 0
    assert not obj.data.materials[0].node_tree.animation_data or \
        not obj.data.materials[0].node_tree.animation_data.drivers


def test_directional_needs_the_grids(volume, tmp_path):
    g = Grid((0, 0, 0), 0.5, (2, 2, 2))
    V.write_vdb(str(tmp_path / "old.vdb"), g, np.arange(8), density=np.ones(8),
                color=np.ones((8, 3)), metadata={}, pair_id="old")
    with pytest.raises(RuntimeError, match="lacks the directional grids"):
        volume.volume_from_vdb(str(tmp_path / "old.vdb"), material="DIRECTIONAL")


def test_directional_volume_of_a_bake_shows_its_derived_file(volume, tmp_path):
    from core import directional_vdb, store
    from core.bake import bake
    from core.samples import make_flakes

    mesh = make_flakes(400, "horizontal", seed=2)
    tex = bake(mesh, Grid.from_bounds(*mesh.bounds(), 5), kind="improved", points=24).texture
    (tmp_path / "out").mkdir()
    prefix = str(tmp_path / "out" / "flakes")
    store.save(prefix, tex)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend"))
    obj = volume.volume_from_vdb(prefix + ".vdb", material="DIRECTIONAL")
    assert obj.data.filepath == "//out/flakes.directional.vdb"  # relative, like the pair
    assert obj.data.grids.load(), obj.data.grids.error_message
    assert set(sggx.GRIDS) | {"density", "color"} <= {g.name for g in obj.data.grids}
    assert directional_vdb.is_current(prefix)
    # the isotropic material keeps showing the bake's own file
    obj = volume.volume_from_vdb(prefix + ".vdb", material="ISOTROPIC")
    assert obj.data.filepath == "//out/flakes.vdb"


def test_osl_script_compiles_with_bundled_oslquery(volume):
    nt = bpy.data.materials.new("m").node_tree
    node = nt.nodes.new("ShaderNodeScript")
    node.mode = "INTERNAL"
    volume.bundled.import_bundled("oslquery")
    node.script = volume._script_text()
    volume.compile_script(node)
    assert node.bytecode.startswith("OpenShadingLanguage")
    assert set(volume.SCRIPT_INPUTS) | set(volume.SIDE_INPUTS) | {
        "Albedo", "Scale", "Anisotropy", "UseLight", "Light"} <= set(node.inputs.keys())
    assert list(node.outputs.keys()) == ["Volume"]


def test_path_relative_by_preference(volume, tmp_path):
    (tmp_path / "data").mkdir()
    _cube(str(tmp_path / "data" / "cube.vdb"))
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend"))
    prefs = bpy.context.preferences.filepaths
    assert prefs.use_relative_paths  # Blender's default
    obj = volume.volume_from_vdb(str(tmp_path / "data" / "cube.vdb"))
    assert obj.data.filepath == "//data/cube.vdb"
    assert bpy.path.abspath(obj.data.filepath) == str(tmp_path / "data" / "cube.vdb")
    obj = volume.volume_from_vdb(str(tmp_path / "data" / "cube.vdb"), relative=False)
    assert obj.data.filepath == str(tmp_path / "data" / "cube.vdb")


def test_renamed_source_updates_its_volume(volume, tmp_path):
    _cube(str(tmp_path / "a.vdb"))
    src = bpy.data.objects.new("bush", bpy.data.meshes.new("bush"))
    bpy.context.scene.collection.objects.link(src)
    obj = volume.volume_from_vdb(str(tmp_path / "a.vdb"), name="Aniso3DTex bush", source=src)
    src.name = "hedge"
    _cube(str(tmp_path / "b.vdb"), h=0.25)
    obj2 = volume.volume_from_vdb(str(tmp_path / "b.vdb"), name="Aniso3DTex hedge", source=src)
    assert obj2 == obj and obj2.name == "Aniso3DTex hedge"
    assert [o.name for o in bpy.data.objects if o.type == "VOLUME"] == ["Aniso3DTex hedge"]
    assert len(bpy.data.volumes) == 1 and obj2.data.materials[0].name == "Aniso3DTex hedge Material"
    assert obj2.get(volume.SOURCE_PROP) == src
    # another source gets its own Volume; renaming it onto a taken name is refused
    other = bpy.data.objects.new("x", bpy.data.meshes.new("x"))
    obj3 = volume.volume_from_vdb(str(tmp_path / "a.vdb"), name="Aniso3DTex x", source=other)
    assert obj3 != obj2 and obj3.get(volume.SOURCE_PROP) == other
    bpy.data.objects.new("Aniso3DTex y", None)
    with pytest.raises(RuntimeError, match="taken"):
        volume.volume_from_vdb(str(tmp_path / "a.vdb"), name="Aniso3DTex y", source=other)


def test_material_choice(volume):
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    assert volume.resolve_material("AUTO", sc)[0] == "DIRECTIONAL"
    sc.cycles.device = "GPU"
    kind, why = volume.resolve_material("AUTO", sc)
    assert kind == "ISOTROPIC" and "GPU" in why
    sc.render.engine = "BLENDER_EEVEE_NEXT" if "BLENDER_EEVEE_NEXT" in {
        i.identifier for i in sc.render.bl_rna.properties["engine"].enum_items} else "BLENDER_EEVEE"
    kind, why = volume.resolve_material("AUTO", sc)
    assert kind == "ISOTROPIC" and "OSL" in why
    assert volume.resolve_material("DIRECTIONAL", sc)[0] == "DIRECTIONAL"


def test_operator_reuses_the_volume_of_a_renamed_object(extension, tmp_path):
    import os

    bpy.ops.wm.read_factory_settings(use_empty=True)
    extension.register()
    try:
        sc = bpy.context.scene
        me = bpy.data.meshes.new("bush")
        me.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)], [], [(0, 1, 2), (0, 1, 3)])
        obj = bpy.data.objects.new("bush", me)
        sc.collection.objects.link(obj)
        obj.select_set(True)
        bpy.context.view_layer.objects.active = obj
        s = sc.aniso3dtex
        s.output_folder = str(tmp_path) + os.sep
        s.resolution = 4
        s.volume_material = "ISOTROPIC"
        for name in ("bush", "hedge"):
            obj.name = name
            assert bpy.ops.aniso3dtex.bake("EXEC_DEFAULT") == {"FINISHED"}
            assert bpy.ops.aniso3dtex.import_volume() == {"FINISHED"}
        vols = [o for o in bpy.data.objects if o.type == "VOLUME"]
        assert [o.name for o in vols] == ["Aniso3DTex hedge"]
        assert bpy.path.abspath(vols[0].data.filepath) == str(tmp_path / "hedge.vdb")
        assert "Isotropic material" in s.last_message
    finally:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        extension.unregister()
