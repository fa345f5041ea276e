"""The add-on in headless Blender: operators on sample_blends/tree.blend, cancellation, bad
selections, the material/texture path into the bake, gathering, scene export, images, and a
clean unregister."""
from __future__ import annotations

import importlib
import math
import os
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from core import store  # noqa: E402
from core.jobs import Progress  # noqa: E402

TREE = Path(__file__).resolve().parents[1] / "sample_blends" / "tree.blend"


pytestmark = pytest.mark.usefixtures("factory")  # conftest: registered, empty scene around each


def _open_tree():
    bpy.ops.wm.open_mainfile(filepath=str(TREE))
    tree = bpy.data.objects["tree"]
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    tree.select_set(True)
    bpy.context.view_layer.objects.active = tree
    return bpy.context.scene


def _settings(out, resolution=16, **kw):
    s = bpy.context.scene.aniso3dtex
    s.output_folder = str(out) + os.sep
    s.resolution = resolution
    for k, v in kw.items():
        setattr(s, k, v)
    return s


@pytest.fixture(scope="module")
def tree_bake(addon, tmp_path_factory):
    """One bake of the tree (resolution 16) shared by the tests that only read it."""
    out = tmp_path_factory.mktemp("tree_bake")
    _open_tree()
    s = _settings(out)
    assert bpy.ops.aniso3dtex.bake("INVOKE_DEFAULT") == {"FINISHED"}
    return {"prefix": s.last_prefix, "out": out, "polygons": s.last_polygons,
            "voxels": s.last_active_voxels}


def _link_object(name, verts, faces, edges=()):
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, list(edges), faces)
    me.update()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _select_only(*objs):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    for o in objs:
        o.select_set(True)
    bpy.context.view_layer.objects.active = objs[0] if objs else None


# -- the operators on the sample tree ------------------------------------------------------------

def test_bake_tree(tree_bake):
    prefix = tree_bake["prefix"]
    assert os.path.basename(prefix) == "tree"
    for p in store.paths(prefix):
        assert os.path.isfile(p) and os.path.getsize(p) > 0
    assert tree_bake["polygons"] == 200_000
    assert 0 < tree_bake["voxels"] <= 16 ** 3
    tex = store.load(prefix)
    assert tex.kind == "improved" and tex.n_voxels == tree_bake["voxels"]


def test_bake_stats_and_settings(tree_bake):
    # the loaded bake records the settings it was made with
    tex = store.load(tree_bake["prefix"])
    assert tex.params["points"] == 24 and tex.params["one_sided"] is False
    assert max(tex.grid.dims) == 16


def test_import_volume(tree_bake):
    _open_tree()
    s = bpy.context.scene.aniso3dtex
    s.last_prefix = tree_bake["prefix"]
    s.volume_material = "ISOTROPIC"
    assert bpy.ops.aniso3dtex.import_volume() == {"FINISHED"}
    obj = bpy.data.objects["Aniso3DTex tree"]
    assert obj.type == "VOLUME"
    assert os.path.samefile(bpy.path.abspath(obj.data.filepath), tree_bake["prefix"] + ".vdb")
    n = len(bpy.data.objects)
    # the Directional material shows the grids derived from the .a3t, beside the pair
    s.volume_material = "DIRECTIONAL"
    assert bpy.ops.aniso3dtex.import_volume() == {"FINISHED"}  # updates, never duplicates
    assert len(bpy.data.objects) == n
    assert os.path.samefile(bpy.path.abspath(obj.data.filepath),
                            tree_bake["prefix"] + ".directional.vdb")


def test_preview(tree_bake, addon):
    pytest.importorskip("core.render")
    scene = _open_tree()
    s = scene.aniso3dtex
    s.last_prefix = tree_bake["prefix"]
    s.preview_mode, s.preview_width, s.preview_height = "SIZE", 32, 32
    assert bpy.ops.aniso3dtex.preview("INVOKE_DEFAULT") == {"FINISHED"}
    img = bpy.data.images[addon["image"].PREVIEW_NAME]
    assert tuple(img.size) == (32, 32) and img.is_float
    px = np.empty(32 * 32 * 4, np.float32)
    img.pixels.foreach_get(px)
    px = px.reshape(32, 32, 4)
    assert px[..., 3].max() > 0.5  # the tree covers part of the frame
    assert px[..., 3].min() == 0.0  # ... and the corners are empty (transparent film)
    # the crown (green) sits above the trunk: more coverage in the top half (Blender rows are
    # bottom-up, so the top of the image is the end of the array)
    assert px[16:, :, 3].sum() > px[:16, :, 3].sum()
    assert px[16:, :, 1].sum() > px[16:, :, 0].sum()  # green dominates red in the crown


def _preview(addon, settings, size=24):
    """Render Preview at size x size; the image's pixels (bottom row first)."""
    settings.preview_mode, settings.preview_width, settings.preview_height = "SIZE", size, size
    assert bpy.ops.aniso3dtex.preview("INVOKE_DEFAULT") == {"FINISHED"}
    px = np.empty(size * size * 4, np.float32)
    bpy.data.images[addon["image"].PREVIEW_NAME].pixels.foreach_get(px)
    return px.reshape(size, size, 4)


def test_preview_hotspot_brightens(addon, tmp_path):
    """On a bake of the method's plain model, the Hot-Spot Correction setting renders with the
    bake's measured facet size: brighter (less self-shadowing of finite leaves), same
    coverage."""
    _open_tree()
    s = _settings(tmp_path, model="PLAIN")
    assert bpy.ops.aniso3dtex.bake("INVOKE_DEFAULT") == {"FINISHED"}
    assert store.load(s.last_prefix).correlation is None
    shots = []
    for on in (False, True):
        s.hotspot = on
        shots.append(_preview(addon, s))
    s.model = "CORRELATED"
    plain, hot = shots
    np.testing.assert_allclose(hot[..., 3], plain[..., 3], atol=1e-6)
    assert hot[..., :3].sum() > 1.02 * plain[..., :3].sum()


def test_sheet_aware_shadows_reach_the_bake_and_brighten_the_preview(addon, tmp_path):
    """The Sheet-Aware Shadows bake setting stores the sheet share, and the preview of that
    bake is brighter (surfaces stop shadowing themselves) with the same coverage."""
    _open_tree()
    shots = []
    for on in (False, True):
        s = _settings(tmp_path / str(on), sheets=on, model="PLAIN")
        assert bpy.ops.aniso3dtex.bake("INVOKE_DEFAULT") == {"FINISHED"}
        tex = store.load(s.last_prefix)
        assert (tex.sheets is not None) == on and tex.params["sheets"] == on
        shots.append(_preview(addon, s))
    s.model = "CORRELATED"
    plain, sheets = shots
    np.testing.assert_allclose(sheets[..., 3], plain[..., 3], atol=1e-6)
    # 16 voxels across: many leaves share a voxel, so each one's own share is small (+2 %)
    assert sheets[..., :3].sum() > 1.01 * plain[..., :3].sum()


def test_the_default_model_stores_correlation_data_and_plain_is_one_setting_away(tree_bake, addon):
    """The default Shadow Model bakes core.correlation's per-voxel data; PLAIN (checked in
    test_preview_hotspot_brightens) bakes none."""
    tex = store.load(tree_bake["prefix"])
    assert bpy.context.scene.aniso3dtex.bl_rna.properties["model"].default == "CORRELATED"
    assert tex.params["model"] == "correlated" and tex.correlation is not None
    assert tex.correlation.omega.shape == (tex.n_voxels, 7)


def test_world_shadows_darken_a_world_lit_preview(tree_bake, addon):
    """With a grey world and no sun, World Shadows shadow the world light: darker, same
    coverage; 0 is the uniform ambient term."""
    scene = _open_tree()
    for o in [o for o in scene.objects if o.type == "LIGHT"]:
        bpy.data.objects.remove(o)
    world = scene.world or bpy.data.worlds.new("grey")
    scene.world = world
    world.color = (0.5, 0.5, 0.5)
    for node in (world.node_tree.nodes if world.node_tree else ()):
        if node.type == "BACKGROUND":
            node.inputs["Color"].default_value = (0.5, 0.5, 0.5, 1.0)
            node.inputs["Strength"].default_value = 1.0
    world_rgb = addon["scene_export"].world_color(world, [])
    assert world_rgb == pytest.approx([0.5] * 3)
    s = scene.aniso3dtex
    s.last_prefix = tree_bake["prefix"]
    shots = []
    for k in (0, 14):
        s.world_occlusion = k
        shots.append(_preview(addon, s))
    open_, shadowed = shots
    np.testing.assert_allclose(shadowed[..., 3], open_[..., 3], atol=1e-6)
    fg = [img[..., :3] - 0.5 * (1.0 - img[..., 3:4]) for img in shots]  # the tree's own light
    assert fg[1].sum() < 0.8 * fg[0].sum()
    s.world_occlusion = 3  # 1..5 directions are refused with one clear message
    with pytest.raises(RuntimeError, match="occlusion"):
        bpy.ops.aniso3dtex.preview()


def test_repeated_previews_reuse_the_loaded_bake_and_its_light_walks(tree_bake, addon):
    """A second preview of the same bake from another viewpoint loads nothing and repeats no
    camera-independent light walk (core.render's transmittance cache), and renders what a
    fresh load renders. The default model's suns are walked again, each once: their shared
    hot-spot depth depends on the camera (docs/method.md section 6.0, item 4)."""
    ops = addon["operators"]
    # the add-on reaches the core inside its own package (not the top-level ``core``)
    render_mod = importlib.import_module(f"{ops.__package__.rsplit('.', 1)[0]}.core.render")
    scene = _open_tree()
    s = scene.aniso3dtex
    s.last_prefix = tree_bake["prefix"]
    ops.clear_preview_cache()
    first = _preview(addon, s)
    walks = []
    real = render_mod.light_transmittance
    # each walk: whether it carries the camera-dependent shared depth (its ``shared`` argument)
    render_mod.light_transmittance = lambda *a, **k: walks.append(
        (a[4] if len(a) > 4 else k.get("shared")) is not None) or real(*a, **k)
    try:
        scene.camera.location.x += 0.5
        moved = _preview(addon, s)
        n_lights = sum(o.type == "LIGHT" for o in scene.objects)
        assert walks == [True] * n_lights and n_lights >= 1, walks
        ops.clear_preview_cache()  # a fresh load: the walks run again, same image
        fresh = _preview(addon, s)
        assert len(walks) > n_lights
    finally:
        render_mod.light_transmittance = real
    np.testing.assert_array_equal(moved, fresh)
    assert not np.array_equal(first, moved)


def test_preview_needs_a_bake():
    _open_tree()
    assert not bpy.ops.aniso3dtex.preview.poll()
    bpy.context.scene.aniso3dtex.last_prefix = "/nonexistent/tree"
    with pytest.raises(RuntimeError, match="missing"):
        bpy.ops.aniso3dtex.preview()
    with pytest.raises(RuntimeError, match="missing"):
        bpy.ops.aniso3dtex.import_volume()


# -- cancellation ----------------------------------------------------------------------------------

def _tree_job(addon, out):
    ops = addon["operators"]
    ctx = bpy.context
    s = _settings(out)
    prefix = ops.bake_prefix(ctx, s)
    gen = ops.iter_bake_selected(list(ctx.selected_objects), ctx.evaluated_depsgraph_get(), s, prefix)
    return addon["jobs"].Job(gen, "test bake"), prefix


def test_cancel_mid_bake_leaves_nothing(addon, tmp_path):
    _open_tree()
    out = tmp_path / "new" / "folder"
    job, prefix = _tree_job(addon, out)
    seen = []
    while not job.done:
        job.step(budget=0.0)  # one step per "tick"
        seen.append(job.progress)
        if job.progress.message != "gathering meshes" and 0.1 < job.progress.fraction < 0.9:
            break
    assert not job.done, [p.message for p in seen]
    job.cancel()
    assert job.done and job.cancelled and job.result is None
    assert not out.exists() and not (tmp_path / "new").exists()  # nothing, not even the folder
    assert bpy.context.scene.aniso3dtex.last_prefix == ""  # no stats recorded either


def test_cancel_after_writing_deletes_the_files(addon, tmp_path):
    _open_tree()
    job, prefix = _tree_job(addon, tmp_path)
    while not job.done and job.progress.message != "saved":
        job.step(budget=0.0)
    assert not job.done and all(os.path.isfile(p) for p in store.paths(prefix))
    job.cancel()
    assert not any(os.path.exists(p) for p in store.paths(prefix))
    assert list(tmp_path.iterdir()) == []



def test_cancel_after_rewriting_the_directional_file_deletes_it_too(addon, tmp_path):
    """A bake that rewrote PREFIX.directional.vdb (a Directional Volume shows the bake),
    closed before it returns: it leaves none of the files it wrote, that one included."""
    from core import directional_vdb

    _open_tree()
    job, prefix = _tree_job(addon, tmp_path)
    while not job.done:
        job.step(budget=0.0)
    derived = directional_vdb.ensure(prefix)
    job, prefix = _tree_job(addon, tmp_path)
    while not job.done and job.progress.message != "saved":
        job.step(budget=0.0)
    assert not job.done and directional_vdb.is_current(prefix)  # rewritten for the new pair
    job.cancel()
    assert not any(os.path.exists(p) for p in (*store.paths(prefix), derived))
    assert list(tmp_path.iterdir()) == []

def test_job_driver_runs_to_the_end(addon):
    def gen():
        for i in range(5):
            yield Progress(i / 5, "step")
        return "result"

    job = addon["jobs"].Job(gen(), "x")
    while not job.step(budget=0.0):
        pass
    assert job.result == "result" and not job.cancelled
    assert addon["jobs"].run_sync(gen()) == "result"


# -- bad selections and settings ---------------------------------------------------------------------

def test_non_mesh_selection_polls_false():
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    bpy.context.scene.collection.objects.link(cam)
    _select_only(cam)
    assert not bpy.ops.aniso3dtex.bake.poll()
    with pytest.raises(RuntimeError, match="Select a mesh object with faces"):
        bpy.ops.aniso3dtex.bake()


def test_nothing_selected_polls_false():
    assert not bpy.ops.aniso3dtex.bake.poll()


def test_empty_mesh_and_mesh_without_faces_poll_false():
    empty = _link_object("empty", [], [])
    edges = _link_object("edges", [(0, 0, 0), (1, 0, 0), (1, 1, 0)], [], edges=[(0, 1), (1, 2)])
    for obj in (empty, edges):
        _select_only(obj)
        assert not bpy.ops.aniso3dtex.bake.poll(), obj.name


def test_faces_removed_by_modifiers_give_one_error(addon, tmp_path):
    plane = _link_object("plane", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], [(0, 1, 2, 3)])
    mod = plane.modifiers.new("mask", "MASK")  # masks every vertex (no such group): no faces left
    mod.vertex_group = "none"
    _select_only(plane)
    _settings(tmp_path)
    assert bpy.ops.aniso3dtex.bake.poll()
    with pytest.raises(RuntimeError, match="no faces"):
        bpy.ops.aniso3dtex.bake()
    assert list(tmp_path.iterdir()) == []


def test_relative_output_in_unsaved_blend(tmp_path):
    plane = _link_object("plane", [(0, 0, 0), (1, 0, 0), (1, 1, 0)], [(0, 1, 2)])
    _select_only(plane)
    bpy.context.scene.aniso3dtex.output_folder = "//aniso3dtex/"
    with pytest.raises(RuntimeError, match="not saved"):
        bpy.ops.aniso3dtex.bake()
    assert "not saved" in bpy.context.scene.aniso3dtex.last_message


def test_bad_settings_give_one_error(tmp_path):
    plane = _link_object("plane", [(0, 0, 0), (1, 0, 0), (1, 1, 0)], [(0, 1, 2)])
    _select_only(plane)
    _settings(tmp_path, texture_type="basic", points=3)
    with pytest.raises(RuntimeError, match="at least 6 directions"):
        bpy.ops.aniso3dtex.bake()
    assert list(tmp_path.iterdir()) == []


# -- materials and textures reach the bake -------------------------------------------------------------

def _textured_plane(rgba, name="plane", colorspace="sRGB", size=8):
    plane = _link_object(name, [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], [(0, 1, 2, 3)])
    uv = plane.data.uv_layers.new(name="UVMap")
    uv.uv.foreach_set("vector", np.array([0, 0, 1, 0, 1, 1, 0, 1], np.float32))
    img = bpy.data.images.new(f"{name}_tex", size, size, alpha=True)
    img.colorspace_settings.name = colorspace
    img.pixels.foreach_set(np.tile(np.asarray(rgba, np.float32), size * size))
    mat = bpy.data.materials.new(f"{name}_mat")
    if mat.node_tree is None:
        mat.use_nodes = True
    nt = mat.node_tree
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    nt.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    bsdf.inputs["Base Color"].default_value = (0.0, 0.0, 1.0, 1.0)  # must be ignored: linked
    plane.data.materials.append(mat)
    return plane


def test_textured_material_colour_reaches_the_bake(tmp_path):
    plane = _textured_plane((1.0, 0.0, 0.0, 1.0))
    _select_only(plane)
    _settings(tmp_path, resolution=4, texture_type="isotropic")
    assert bpy.ops.aniso3dtex.bake() == {"FINISHED"}
    tex = store.load(bpy.context.scene.aniso3dtex.last_prefix)
    mean = tex.mean_color().mean(axis=0)
    np.testing.assert_allclose(mean, [1.0, 0.0, 0.0], atol=1e-3)


def test_srgb_byte_texture_is_decoded_to_linear(addon):
    plane = _textured_plane((0.5, 0.5, 0.5, 1.0))
    mesh, _ = addon["gather"].gather([plane], bpy.context.evaluated_depsgraph_get())
    img = mesh.materials[0].image
    assert img.shape == (8, 8, 4)
    np.testing.assert_allclose(img[0, 0, :3], ((0.5 + 0.055) / 1.055) ** 2.4, atol=3e-3)  # 0.214
    plane2 = _textured_plane((0.5, 0.5, 0.5, 0.5), name="data", colorspace="Non-Color")
    mesh, _ = addon["gather"].gather([plane2], bpy.context.evaluated_depsgraph_get())
    img = mesh.materials[0].image
    np.testing.assert_allclose(img[0, 0, :3], 0.5, atol=3e-3)
    assert img[0, 0, 3] == 1.0  # alpha not linked to the BSDF's Alpha: full coverage


def test_image_rows_come_out_top_first(addon):
    img = bpy.data.images.new("rows", 2, 2, alpha=True, float_buffer=True)
    img.colorspace_settings.name = "Linear Rec.709"
    # Blender order: bottom row first. Bottom = red, top = green.
    img.pixels.foreach_set(np.array([1, 0, 0, 1] * 2 + [0, 1, 0, 1] * 2, np.float32))
    px = addon["gather"].image_pixels(img)
    np.testing.assert_allclose(px[0, :, :3], [[0, 1, 0]] * 2)  # top row first
    np.testing.assert_allclose(px[1, :, :3], [[1, 0, 0]] * 2)
    out = addon["image"].array_to_image(px, "back")  # and back into Blender
    got = np.empty(16, np.float32)
    out.pixels.foreach_get(got)
    np.testing.assert_allclose(got, [1, 0, 0, 1] * 2 + [0, 1, 0, 1] * 2)
    assert out.is_float and out.colorspace_settings.name == "Linear Rec.709"
    again = addon["image"].array_to_image(np.zeros((3, 5, 4)), "back")  # reused, resized
    assert again == out and tuple(again.size) == (5, 3)


# -- gathering ----------------------------------------------------------------------------------------

def test_gather_world_space_modifiers_and_defaults(addon):
    tri = _link_object("tri", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)])
    tri.location = (10, 0, 0)
    tri.scale = (2, 2, 2)
    arr = tri.modifiers.new("array", "ARRAY")  # evaluated mesh: 2 copies
    arr.count = 2
    bpy.context.view_layer.update()
    mesh, warnings = addon["gather"].gather([tri], bpy.context.evaluated_depsgraph_get())
    assert mesh.n_faces == 2 and mesh.uvs is None
    lo, hi = mesh.bounds()
    np.testing.assert_allclose(lo, [10, 0, 0], atol=1e-6)
    np.testing.assert_allclose(hi, [10 + 2 * 2 * 1, 2, 0], atol=1e-5)  # relative offset 1 width
    m = mesh.materials[0]
    assert m.kd == (0.8, 0.8, 0.8) and m.two_sided and m.image is None


def test_gather_mirrored_object_keeps_normals(addon):
    tri = _link_object("tri", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)])  # normal +Z
    tri.scale = (-1, 1, 1)
    bpy.context.view_layer.update()
    mesh, _ = addon["gather"].gather([tri], bpy.context.evaluated_depsgraph_get())
    t = mesh.triangles()[0]
    n = np.cross(t[1] - t[0], t[2] - t[0])
    assert n[2] > 0


def test_gather_tree_materials_invert_the_mapping(addon):
    _open_tree()
    tree = bpy.data.objects["tree"]
    mesh, warnings = addon["gather"].gather([tree], bpy.context.evaluated_depsgraph_get())
    assert warnings == []
    assert mesh.n_faces == 200_000 and len(mesh.materials) == 5
    bark, leaf = mesh.materials[0], mesh.materials[1]
    assert bark.kd_back is None and bark.ks == 0.0
    assert leaf.kd_back is not None and leaf.kd_back != leaf.kd  # Backfacing mix -> kd / kd_back
    assert leaf.n == pytest.approx(20.0, rel=1e-4) and leaf.ks == pytest.approx(0.08)
    np.testing.assert_array_equal(np.unique(mesh.material), np.arange(5))


def test_gather_diffuse_bsdf_and_one_sided(addon):
    tri = _link_object("tri", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)])
    mat = bpy.data.materials.new("diffuse")
    if mat.node_tree is None:
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    diff = nt.nodes.new("ShaderNodeBsdfDiffuse")
    diff.inputs["Color"].default_value = (0.1, 0.2, 0.3, 1.0)
    nt.links.new(diff.outputs["BSDF"], out.inputs["Surface"])
    tri.data.materials.append(mat)
    mesh, _ = addon["gather"].gather([tri], bpy.context.evaluated_depsgraph_get(), two_sided=False)
    m = mesh.materials[0]
    assert m.kd == pytest.approx((0.1, 0.2, 0.3)) and m.ks == 0.0 and not m.two_sided


def test_phong_round_trip(addon):
    bm = addon["blender_mesh"]
    from core.mesh import Material

    src = Material("m", (0.3, 0.4, 0.5), ks=0.05, n=50.0, kd_back=(0.6, 0.6, 0.1))
    got = addon["gather"].material_from_blender(bm.material_to_blender(src))
    assert got.kd == pytest.approx(src.kd) and got.kd_back == pytest.approx(src.kd_back)
    assert got.ks == pytest.approx(0.05) and got.n == pytest.approx(50.0, rel=1e-4)


# -- scene export -------------------------------------------------------------------------------------

def _camera(fit, lens=50.0, ortho=False):
    cam = bpy.data.cameras.new("cam")
    cam.sensor_fit, cam.lens, cam.sensor_width, cam.sensor_height = fit, lens, 36.0, 24.0
    if ortho:
        cam.type, cam.ortho_scale = "ORTHO", 6.0
    obj = bpy.data.objects.new("cam", cam)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = (0, -10, 0)
    obj.rotation_euler = (math.pi / 2, 0, 0)  # looks along +Y, up +Z
    bpy.context.scene.camera = obj
    bpy.context.view_layer.update()
    return obj


@pytest.mark.parametrize("fit, W, H, expect_tan", [
    ("VERTICAL", 200, 100, 24 / 100),
    ("HORIZONTAL", 200, 100, 36 / 100 * 100 / 200),
    ("AUTO", 200, 100, 36 / 100 * 100 / 200),  # wide: the sensor width spans the width
    ("AUTO", 100, 200, 36 / 100),  # tall: the sensor width spans the height
])
def test_camera_fov_conversion(addon, fit, W, H, expect_tan):
    _camera(fit)
    d, warnings = addon["scene_export"].scene_dict(bpy.context.scene, (W, H))
    c = d["camera"]
    assert c["type"] == "perspective" and c["resolution"] == [W, H]
    assert math.tan(math.radians(c["fov_y_deg"]) / 2) == pytest.approx(expect_tan, rel=1e-6)
    np.testing.assert_allclose(c["location"], [0, -10, 0], atol=1e-6)
    np.testing.assert_allclose(np.subtract(c["look_at"], c["location"]), [0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(c["up"], [0, 0, 1], atol=1e-6)
    from core.scene import load_scene

    load_scene(d)  # the core accepts it


def test_camera_vertical_fit_matches_blender_angle(addon):
    obj = _camera("VERTICAL")
    d, _ = addon["scene_export"].scene_dict(bpy.context.scene, (64, 64))
    assert math.radians(d["camera"]["fov_y_deg"]) == pytest.approx(obj.data.angle_y, rel=1e-6)


def test_ortho_camera_lights_and_world(addon):
    _camera("HORIZONTAL", ortho=True)
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy, sun.data.color = 3.0, (1.0, 0.5, 0.25)
    sun.rotation_euler = (math.pi / 2, 0, 0)  # local +Z -> world -Y
    point = bpy.data.objects.new("pt", bpy.data.lights.new("pt", "POINT"))
    point.data.energy, point.location = 1000.0, (1, 2, 3)
    spot = bpy.data.objects.new("spot", bpy.data.lights.new("spot", "SPOT"))
    for o in (sun, point, spot):
        bpy.context.scene.collection.objects.link(o)
    world = bpy.data.worlds.new("w")
    world.color = (0.9, 0.9, 0.9)  # the viewport colour: Cycles uses the Background node
    if world.node_tree is None:
        world.use_nodes = True
    bg = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
    bg.inputs["Color"].default_value = (0.1, 0.2, 0.3, 1.0)
    bg.inputs["Strength"].default_value = 2.0
    bpy.context.scene.world = world
    bpy.context.view_layer.update()
    d, warnings = addon["scene_export"].scene_dict(bpy.context.scene, (200, 100))
    assert d["camera"]["type"] == "orthographic"
    assert d["camera"]["ortho_scale"] == pytest.approx(3.0)  # width spans 6 -> height 3
    lights = {l["type"]: l for l in d["lights"]}
    np.testing.assert_allclose(lights["sun"]["direction"], [0, -1, 0], atol=1e-6)
    assert lights["sun"]["strength"] == 3.0 and lights["sun"]["color"] == pytest.approx([1, 0.5, 0.25])
    np.testing.assert_allclose(lights["point"]["location"], [1, 2, 3], atol=1e-6)
    assert lights["point"]["power"] == 1000.0
    assert len(d["lights"]) == 2 and any("spot" in w for w in warnings)
    assert d["world"] == pytest.approx([0.2, 0.4, 0.6])  # colour x strength


def test_no_camera_is_an_error(addon):
    from core.errors import InputError

    with pytest.raises(InputError, match="no active camera"):
        addon["scene_export"].scene_dict(bpy.context.scene, (8, 8))


# -- registration ---------------------------------------------------------------------------------------

def test_unregister_leaves_nothing(extension, addon):
    import sys

    pkg = sys.modules[extension.__name__ + ".aniso3dtex_addon"]
    names = [c.__name__ for c in pkg.classes]
    assert {"ANISO3DTEX_OT_bake", "ANISO3DTEX_OT_preview", "ANISO3DTEX_OT_import_volume",
            "ANISO3DTEX_PT_main"} <= set(names)
    extension.unregister()
    try:
        for name in names:
            assert not hasattr(bpy.types, name), name
        assert not hasattr(bpy.types.Scene, "aniso3dtex")
        with pytest.raises((AttributeError, RuntimeError, KeyError)):
            bpy.ops.aniso3dtex.bake.get_rna_type()  # the operator is gone
    finally:
        extension.register()
    assert hasattr(bpy.types, "ANISO3DTEX_OT_bake") and hasattr(bpy.types.Scene, "aniso3dtex")


def test_modal_runner_cancel_clears_its_state(addon, tmp_path):
    """The UI driver (timer, progress bar, status text, running flag) around a real bake:
    a few ticks, then Esc's path (cancel) — no files, no timer, not running."""
    from types import SimpleNamespace

    jobs = addon["jobs"]
    _open_tree()
    job, prefix = _tree_job(addon, tmp_path / "modal")
    ctx = SimpleNamespace(window_manager=bpy.context.window_manager, window=None, workspace=None)
    runner = jobs.ModalRunner(ctx, job)
    assert runner.timer is not None and job.name in jobs.RUNNING
    jobs.TICK_BUDGET, old = 0.0, jobs.TICK_BUDGET
    try:
        for _ in range(3):
            assert not runner.tick()
    finally:
        jobs.TICK_BUDGET = old
    runner.cancel()
    runner.finish()  # idempotent, as cancel() and finally may both call it
    assert runner.timer is None and job.name not in jobs.RUNNING and job.cancelled
    assert not (tmp_path / "modal").exists()


def test_thin_shells_once_is_the_default_and_one_setting_away(addon, tmp_path):
    """A leaf modelled as two opposite-facing layers 1e-4 apart bakes as one two-sided
    surface by default (its density halves against Thin Shells Once off) and the report
    names the double layers."""
    from core.mesh import Material, Mesh

    quad = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    v = np.concatenate([quad, quad + [0, 0, 1e-4]])
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6]])  # back layer reversed
    obj = addon["blender_mesh"].mesh_to_object(Mesh(v, f, None, None, [Material("leaf")]), "leaf")
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    assert bpy.context.scene.aniso3dtex.bl_rna.properties["thin_shells"].default is True
    total = {}
    for on in (True, False):
        s = _settings(tmp_path / str(on), resolution=8, thin_shells=on)
        assert bpy.ops.aniso3dtex.bake("INVOKE_DEFAULT") == {"FINISHED"}
        total[on] = float(store.load(s.last_prefix).S.sum())
        assert ("double" in s.last_message) == on, s.last_message
    assert total[True] == pytest.approx(0.5 * total[False], rel=1e-6)
