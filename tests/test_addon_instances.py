"""Instances are geometry: the scenes foliage is made with, built with bpy, baked through the
add-on, and previewed against Cycles rendering the same Blender scene (64^2, 16 spp, the
project's Cycles conventions from bench.cycles_reference): particle instances on an emitter
that is not rendered, Geometry Nodes instances not realized, an Empty instancing a
collection (nested instances inside)."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bench.cycles_reference import render_blender_scene  # noqa: E402
from bench.instances import build_forest  # noqa: E402
from core.errors import InputError  # noqa: E402

#: The preview's coverage against Cycles' (relative), the issue's bound for these scenes.
COVERAGE_REL = 0.15
RES = 64


pytestmark = pytest.mark.usefixtures("factory")  # conftest: registered, empty scene around each


def _select_only(*objs):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    for o in objs:
        o.select_set(True)
    bpy.context.view_layer.objects.active = objs[0]


def _mesh_object(name, verts, faces, collection=None):
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.update()
    obj = bpy.data.objects.new(name, me)
    (collection or bpy.context.scene.collection).objects.link(obj)
    return obj


def _leaf(size=0.25):
    """A leaf quad in a collection that is not in the scene (a source, not rendered itself)."""
    parts = bpy.data.collections.new("parts")
    s = size / 2
    return _mesh_object("leaf", [(-s, 0, 0), (s, 0, 0), (s, 0, size), (-s, 0, size)],
                        [(0, 1, 2, 3)], parts)


def _particle_ball(count=300, show_emitter=False):
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2, radius=1.0)
    emitter = bpy.context.active_object
    emitter.name = "emitter"
    ps = emitter.modifiers.new("leaves", "PARTICLE_SYSTEM").particle_system
    st = ps.settings
    st.type = "HAIR"
    st.count = count
    st.hair_length = 0.3
    st.render_type = "OBJECT"
    st.instance_object = _leaf()
    st.particle_size = 1.0
    st.use_advanced_hair = True
    st.use_rotations = True
    st.rotation_mode = "NOR"
    st.phase_factor_random = 2.0
    st.rotation_factor_random = 1.0
    emitter.show_instancer_for_render = show_emitter
    bpy.context.view_layer.update()
    return emitter


def _camera_and_sun(lo, hi):
    """An orthographic camera framing [lo, hi] from -Y, and a sun from the front-left-top."""
    scene = bpy.context.scene
    centre = (np.asarray(lo) + np.asarray(hi)) / 2
    cam = bpy.data.cameras.new("camera")
    cam.type = "ORTHO"
    cam.ortho_scale = float(max(hi[0] - lo[0], hi[2] - lo[2])) * 1.2
    cam.clip_end = 1000.0
    cam_obj = bpy.data.objects.new("camera", cam)
    scene.collection.objects.link(cam_obj)
    cam_obj.location = (centre[0], lo[1] - 10.0, centre[2])
    cam_obj.rotation_euler = (math.pi / 2, 0.0, 0.0)  # local -Z along +Y, +Y up
    scene.camera = cam_obj
    sun = bpy.data.lights.new("sun", "SUN")
    sun.energy = 3.0
    sun.angle = 0.0
    sun_obj = bpy.data.objects.new("sun", sun)
    scene.collection.objects.link(sun_obj)
    from mathutils import Vector

    sun_obj.rotation_euler = Vector((-0.4, -0.8, 0.45)).to_track_quat("Z", "Y").to_euler()
    scene.render.resolution_x = scene.render.resolution_y = RES
    scene.render.resolution_percentage = 100
    bpy.context.view_layer.update()


def _bake_and_preview(tmp_path, resolution=32):
    s = bpy.context.scene.aniso3dtex
    s.output_folder = str(tmp_path) + os.sep
    s.resolution = resolution
    s.preview_mode, s.preview_width, s.preview_height = "SIZE", RES, RES
    s.preview_samples = 4
    assert bpy.ops.aniso3dtex.bake() == {"FINISHED"}, s.last_message
    report = s.last_message
    assert bpy.ops.aniso3dtex.preview() == {"FINISHED"}, s.last_message
    img = bpy.data.images["Aniso3DTex Preview"]
    px = np.empty(RES * RES * 4, np.float32)
    img.pixels.foreach_get(px)
    return s, float(px.reshape(-1, 4)[:, 3].mean()), report


def _cycles_coverage():
    img = render_blender_scene(bpy.context.scene, RES, RES, spp=16)
    return float(img[..., 3].mean())


def _frame(addon, objs):
    mesh, _ = addon["gather"].gather(objs, bpy.context.evaluated_depsgraph_get())
    lo, hi = mesh.bounds()
    _camera_and_sun(lo, hi)
    return mesh


def _assert_gathered_is_what_cycles_renders(addon, mesh, cycles, rel=0.01):
    """Cycles rendering the gathered triangles covers what it covers rendering the scene
    (the gather is exact; what remains between preview and Cycles is the method's). Resets
    the scene (render_polygons starts from an empty one)."""
    from bench.cycles_reference import render_polygons

    d, _ = addon["scene_export"].scene_dict(bpy.context.scene, (RES, RES))
    got = float(render_polygons(mesh, d, spp=16)[..., 3].mean())
    assert got == pytest.approx(cycles, rel=rel)


def _assert_coverage(preview, cycles):
    assert cycles > 0.05, cycles  # the scene is in view
    assert abs(preview - cycles) <= COVERAGE_REL * cycles, (preview, cycles)


# -- particles on an emitter that is not rendered -----------------------------------------------

def test_particle_instances_without_the_hidden_emitter(addon, tmp_path):
    emitter = _particle_ball(count=600, show_emitter=False)
    _select_only(emitter)
    mesh = _frame(addon, [emitter])
    assert mesh.n_faces == 600 * 2  # the leaves only: the emitter's 80 faces are not rendered
    s, preview, report = _bake_and_preview(tmp_path)
    assert s.last_polygons == 1200 and s.last_instances == 600
    assert "(600 instances)" in report
    cycles = _cycles_coverage()
    _assert_coverage(preview, cycles)
    _assert_gathered_is_what_cycles_renders(addon, mesh, cycles)


def test_shown_emitter_is_baked_with_its_particles(addon):
    emitter = _particle_ball(count=50, show_emitter=True)
    mesh, warnings = addon["gather"].gather([emitter], bpy.context.evaluated_depsgraph_get())
    assert mesh.n_faces == 50 * 2 + 80 and warnings == []


def test_viewport_particle_amount_below_render_warns(addon):
    emitter = _particle_ball(count=50)
    emitter.particle_systems[0].settings.display_percentage = 20
    bpy.context.view_layer.update()
    mesh, warnings = addon["gather"].gather([emitter], bpy.context.evaluated_depsgraph_get())
    assert 0 < mesh.n_faces < 50 * 2  # the viewport shows ~20 %
    assert len(warnings) == 1 and "Viewport Display Amount" in warnings[0]


# -- Geometry Nodes instances, not realized -----------------------------------------------------

def test_geometry_nodes_instances_match_the_realized_geometry(addon):
    meshes = {}
    for realized in (False, True):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        forest = build_forest(trees=3, leaves=40, realized=realized)
        stats = {}
        meshes[realized], warnings = addon["gather"].gather(
            [forest], bpy.context.evaluated_depsgraph_get(), stats=stats)
        assert warnings == []
        if not realized:  # 3 trunks + 3 x 40 leaves, nested instances of a Geometry Nodes tree
            assert stats["instances"] == 3 + 3 * 40 and stats["sources"] == 2
    inst, real = meshes[False], meshes[True]
    assert inst.n_faces == real.n_faces == 3 * (40 * 2 + 8)
    np.testing.assert_allclose(inst.total_area(), real.total_area(), rtol=1e-5)
    for a, b in zip(inst.bounds(), real.bounds()):
        np.testing.assert_allclose(a, b, atol=1e-5)
    # the same triangles (as sets of centroids), not only the same totals
    ci = np.sort(np.round(inst.triangles().mean(axis=1), 4).view("f8,f8,f8").ravel())
    cr = np.sort(np.round(real.triangles().mean(axis=1), 4).view("f8,f8,f8").ravel())
    assert np.array_equal(ci, cr)


def test_geometry_nodes_instances_preview_against_cycles(addon, tmp_path):
    forest = build_forest(trees=3, leaves=150)
    _select_only(forest)
    _frame(addon, [forest])
    s, preview, report = _bake_and_preview(tmp_path)
    assert s.last_instances == 3 + 3 * 150
    _assert_coverage(preview, _cycles_coverage())


def test_hidden_instancer_geometry_is_left_out_only_for_instancers(addon):
    """Show Instancer for Render off hides a Geometry Nodes object's own faces when it makes
    instances (the tree's trunk), not when it makes none, as Cycles decides."""
    build_forest(trees=1, leaves=4)
    tree = bpy.data.objects["tree"]  # trunk (4 quads) + 4 leaf instances by Geometry Nodes
    bpy.context.scene.collection.objects.link(tree)
    tree.show_instancer_for_render = False
    plain = _mesh_object("plain", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)])
    plain.modifiers.new("nodes", "NODES").node_group = bpy.data.node_groups["forest"].copy()
    plain.modifiers["nodes"].node_group = None  # an empty modifier: passes the mesh through
    plain.show_instancer_for_render = False
    bpy.context.view_layer.update()
    dg = bpy.context.evaluated_depsgraph_get()
    mesh, warnings = addon["gather"].gather([tree], dg)
    assert mesh.n_faces == 4 * 2  # the leaves, not the trunk's 8 triangles
    mesh, warnings = addon["gather"].gather([plain], dg)
    assert mesh.n_faces == 1


def test_mirrored_instances_keep_their_normals(addon):
    """A mirror S flips a surface's handedness: the gatherer reverses the winding so the
    triangle's right-handed normal is the mirrored normal S n, not -S n."""
    normals = []
    for sx in (1.0, -1.0):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        forest = build_forest(trees=2, leaves=5)
        forest.scale = (sx, 1.0, 1.0)
        bpy.context.view_layer.update()
        mesh, _ = addon["gather"].gather([forest], bpy.context.evaluated_depsgraph_get())
        normals.append(mesh.face_geometry().normal)
    plain, mirrored = normals
    assert len(plain) == len(mirrored) == 2 * (5 * 2 + 8)
    np.testing.assert_allclose(mirrored, plain * np.array([-1.0, 1.0, 1.0]), atol=1e-5)


# -- an Empty instancing a collection --------------------------------------------------------------

def _collection_trees():
    """Two Empties instancing a collection that holds a Geometry Nodes tree (nested)."""
    forest = build_forest(trees=1, leaves=120)
    bpy.data.objects.remove(forest)
    parts = bpy.data.collections["forest parts"]
    leaf = bpy.data.objects["leaf"]
    parts.objects.unlink(leaf)
    bpy.data.collections.new("leaf source").objects.link(leaf)
    empties = []
    for i, (x, rz) in enumerate(((0.0, 0.0), (1.8, 0.7))):
        e = bpy.data.objects.new(f"tree_instance_{i}", None)
        e.instance_type = "COLLECTION"
        e.instance_collection = parts
        e.location = (x, 0.0, 0.0)
        e.rotation_euler = (0.0, 0.0, rz)
        bpy.context.scene.collection.objects.link(e)
        empties.append(e)
    bpy.context.view_layer.update()
    return empties


def test_collection_instance_empty_polls_bakes_and_matches_cycles(addon, tmp_path):
    empties = _collection_trees()
    _select_only(*empties)
    assert bpy.ops.aniso3dtex.bake.poll()  # not greyed out for Empties
    mesh = _frame(addon, empties)
    s, preview, report = _bake_and_preview(tmp_path)
    assert s.last_polygons == 2 * (120 * 2 + 8) and s.last_instances == 2 * (1 + 120)
    assert os.path.basename(bpy.path.abspath(s.last_prefix)) == "tree_instance_0"
    cycles = _cycles_coverage()
    _assert_coverage(preview, cycles)
    _assert_gathered_is_what_cycles_renders(addon, mesh, cycles)


def test_only_selected_instancers_count(addon):
    empties = _collection_trees()
    stats = {}
    mesh, _ = addon["gather"].gather(empties[:1], bpy.context.evaluated_depsgraph_get(), stats=stats)
    assert mesh.n_faces == 120 * 2 + 8 and stats["instances"] == 121


def test_empty_instancing_nothing_polls_false(addon):
    e = bpy.data.objects.new("lonely", None)
    bpy.context.scene.collection.objects.link(e)
    _select_only(e)
    assert not bpy.ops.aniso3dtex.bake.poll()


def test_script_bakes_a_collection_instance(addon, run_py, tmp_path):
    _collection_trees()
    blend = tmp_path / "trees.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    script = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts", "bake.py")
    r = run_py(script, str(blend), "--objects", "tree_instance_0", "tree_instance_1",
               "--resolution", "8", "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "(242 instances)" in r.stdout
    assert (tmp_path / "o" / "tree_instance_0.vdb").is_file()


# -- shared real assets as collection instances ------------------------------------------------------

def _asset_instances(real_assets, name, copies=2):
    """``copies`` Empties instancing a collection that holds a shared real asset (as shipped:
    textures, cut-outs), side by side and turned."""
    from bench.cycles_reference import _blender_mesh_module
    from core.meshio import load_mesh

    mesh = load_mesh(real_assets / name / f"{name}.obj", scale=0.01, y_up=True)
    parts = bpy.data.collections.new(f"{name} source")
    _blender_mesh_module().mesh_to_object(mesh, name, collection=parts)
    lo, hi = mesh.bounds()
    empties = []
    for i in range(copies):
        e = bpy.data.objects.new(f"{name}_{i}", None)
        e.instance_type = "COLLECTION"
        e.instance_collection = parts
        e.location = (i * 0.7 * float(hi[0] - lo[0]), 0.0, 0.0)
        e.rotation_euler = (0.0, 0.0, 0.9 * i)
        bpy.context.scene.collection.objects.link(e)
        empties.append(e)
    bpy.context.view_layer.update()
    return mesh, empties


def test_real_textured_asset_instances_match_cycles(addon, tmp_path, real_assets):
    source, empties = _asset_instances(real_assets, "littlePlant")
    _select_only(*empties)
    mesh = _frame(addon, empties)
    assert mesh.n_faces == 2 * source.n_faces
    s, preview, report = _bake_and_preview(tmp_path)
    assert s.last_instances == 2
    cycles = _cycles_coverage()
    _assert_coverage(preview, cycles)
    _assert_gathered_is_what_cycles_renders(addon, mesh, cycles)


def test_real_cut_out_asset_instances_match_cycles(addon, tmp_path, real_assets):
    """The bush's leaf cards are cut out by their texture's alpha: the gathered instances
    (geometry, UVs, alpha read back from the Principled material) cover in Cycles what the
    Blender scene covers, and the preview covers it within the issue's bound (thin shells
    count its doubled cards once: without them the preview was +31 %)."""
    source, empties = _asset_instances(real_assets, "bush")
    _select_only(*empties)
    mesh = _frame(addon, empties)
    assert mesh.n_faces == 2 * source.n_faces
    assert any(m.image is not None and m.image[..., 3].min() < 0.5 for m in mesh.materials)
    s, preview, report = _bake_and_preview(tmp_path)
    assert s.last_instances == 2
    cycles = _cycles_coverage()
    _assert_coverage(preview, cycles)
    _assert_gathered_is_what_cycles_renders(addon, mesh, cycles)


def test_one_bush_instance_bakes_as_the_cli_bakes_its_obj(addon, cli, tmp_path, real_assets):
    """The add-on's path (OBJ -> Blender objects and Principled materials -> an instanced
    collection -> gathered) and the CLI's (``python -m core bake`` on the OBJ) bake the same
    texture: the same voxel size, previews of the same scene within 1 % coverage (what is
    left between the preview and Cycles is then the core's, not the add-on's)."""
    from core import render, store

    _, empties = _asset_instances(real_assets, "bush", copies=1)
    _select_only(*empties)
    _frame(addon, empties)
    s = bpy.context.scene.aniso3dtex
    s.size_mode, s.voxel_size = "VOXEL_SIZE", 0.05
    _, preview, _ = _bake_and_preview(tmp_path / "addon")  # writes addon/bush_0
    r = cli("bake", str(real_assets / "bush" / "bush.obj"), "--scale", "0.01", "--y-up",
            "--voxel-size", "0.05", "--out", str(tmp_path / "bush"))
    assert r.returncode == 0, r.stderr
    d, _ = addon["scene_export"].scene_dict(bpy.context.scene, (RES, RES))
    texture = store.load(str(tmp_path / "bush"))
    baked = store.load(addon["properties"].last_prefix(s))
    assert texture.grid.dims == baked.grid.dims
    via_cli = float(render.render(texture, d, samples=4)[..., 3].mean())
    assert preview == pytest.approx(via_cli, rel=0.01), (preview, via_cli)
    cycles = _cycles_coverage()
    _assert_coverage(preview, cycles)


# -- visibility inside an instanced collection --------------------------------------------------

def _two_quads_collection():
    col = bpy.data.collections.new("pair")
    a = _mesh_object("A", [(-1.5, 0, -0.5), (-0.5, 0, -0.5), (-0.5, 0, 0.5), (-1.5, 0, 0.5)], [(0, 1, 2, 3)], col)
    b = _mesh_object("B", [(0.5, 0, -0.5), (1.5, 0, -0.5), (1.5, 0, 0.5), (0.5, 0, 0.5)], [(0, 1, 2, 3)], col)
    e = bpy.data.objects.new("pair_instance", None)
    e.instance_type, e.instance_collection = "COLLECTION", col
    bpy.context.scene.collection.objects.link(e)
    return e, a, b


def test_object_hidden_from_render_in_an_instanced_collection_is_left_out(addon):
    e, a, b = _two_quads_collection()
    b.hide_render = True
    bpy.context.view_layer.update()
    mesh, warnings = addon["gather"].gather([e], bpy.context.evaluated_depsgraph_get())
    assert mesh.n_faces == 2 and warnings == []  # A only, as Cycles renders it
    assert mesh.bounds()[1][0] == pytest.approx(-0.5)
    _camera_and_sun(np.array([-1.5, 0, -0.5]), np.array([1.5, 0, 0.5]))
    _assert_gathered_is_what_cycles_renders(addon, mesh, _cycles_coverage())


def test_object_hidden_in_the_viewport_in_an_instanced_collection_is_named(addon):
    e, a, b = _two_quads_collection()
    b.hide_viewport = True  # Cycles renders it; the viewport's depsgraph does not have it
    bpy.context.view_layer.update()
    mesh, warnings = addon["gather"].gather([e], bpy.context.evaluated_depsgraph_get())
    assert mesh.n_faces == 2
    assert len(warnings) == 1 and "B" in warnings[0] and "hidden in the viewport" in warnings[0]


def test_modifier_differing_between_viewport_and_render_is_named(addon):
    forest = build_forest(trees=1, leaves=2)
    tree = bpy.data.objects["tree"]  # an instanced source, not selected
    sub = tree.modifiers.new("smooth", "SUBSURF")
    sub.levels, sub.render_levels = 0, 2
    bpy.context.view_layer.update()
    mesh, warnings = addon["gather"].gather([forest], bpy.context.evaluated_depsgraph_get())
    assert len(warnings) == 1 and "tree: smooth" in warnings[0] and "viewport" in warnings[0]


def test_hidden_emitter_without_particles_is_named_not_silent(addon):
    emitter = _particle_ball(count=0)
    other = _mesh_object("other", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)])
    bpy.context.view_layer.update()
    dg = bpy.context.evaluated_depsgraph_get()
    mesh, warnings = addon["gather"].gather([emitter, other], dg)
    assert mesh.n_faces == 1
    assert warnings == ["skipped emitter: not rendered (Show Instancer for Render off) and no "
                        "instance with faces"]
    with pytest.raises(InputError, match="not rendered"):
        addon["gather"].gather([emitter], dg)


def test_selected_object_disabled_in_renders_is_left_out_and_named(addon):
    """A leaf source kept in the scene with Disable in Renders (or in a collection disabled
    in renders) and box-selected with its emitter: Cycles does not render it, nor its
    instances; the bake leaves it out and says so."""
    e, a, b = _two_quads_collection()
    stray = _mesh_object("stray", [(5, 0, 0), (6, 0, 0), (6, 0, 1)], [(0, 1, 2)])
    stray.hide_render = True
    bpy.context.view_layer.update()
    dg = bpy.context.evaluated_depsgraph_get()
    mesh, warnings = addon["gather"].gather([e, stray], dg)
    assert mesh.n_faces == 4 and mesh.bounds()[1][0] < 5.0
    assert warnings == ["skipped stray: disabled in renders (Cycles does not render it)"]
    with pytest.raises(InputError, match="nothing to bake: stray: disabled in renders"):
        addon["gather"].gather([stray], dg)
    stray.hide_render = False
    off = bpy.data.collections.new("off")
    bpy.context.scene.collection.children.link(off)
    off.objects.link(e)
    bpy.context.scene.collection.objects.unlink(e)
    off.hide_render = True  # the instancer's collection: its instances are not rendered either
    bpy.context.view_layer.update()
    mesh, warnings = addon["gather"].gather([e, stray], bpy.context.evaluated_depsgraph_get())
    assert mesh.n_faces == 1 and warnings == [f"skipped {e.name}: disabled in renders (Cycles "
                                              f"does not render it)"]


def test_child_of_a_vertex_instancer_is_baked_only_where_it_is_instanced(addon):
    """Blender hides the child of a vertex (or face) instancer in renders and draws it only
    at the parent's vertices; the viewport's depsgraph still shows the original."""
    parent = _mesh_object("parent", [(0, 0, 30), (3, 0, 30)], [])
    child = _mesh_object("child", [(0, 0, 0), (1, 0, 0), (1, 0, 1)], [(0, 1, 2)])
    child.parent = parent
    parent.instance_type = "VERTS"
    bpy.context.view_layer.update()
    dg = bpy.context.evaluated_depsgraph_get()
    mesh, warnings = addon["gather"].gather([parent, child], dg)
    assert mesh.n_faces == 2 and mesh.bounds()[0][2] == pytest.approx(30.0)  # not at the origin
    assert warnings == []
    mesh, warnings = addon["gather"].gather([parent], dg)
    assert mesh.n_faces == 2
    with pytest.raises(InputError, match="child: rendered only where parent instances it"):
        addon["gather"].gather([child], dg)
    other = _mesh_object("other", [(5, 0, 0), (6, 0, 0), (6, 0, 1)], [(0, 1, 2)])
    mesh, warnings = addon["gather"].gather([child, other], bpy.context.evaluated_depsgraph_get())
    assert mesh.n_faces == 1 and len(warnings) == 1 and "select parent" in warnings[0]


@pytest.mark.parametrize("content", ["nothing", "curve", "faceless mesh", "empty"])
def test_instancer_of_nothing_with_faces_is_one_line(addon, content):
    parts = bpy.data.collections.new("parts")
    if content == "curve":  # a poly line, no bevel: Cycles renders nothing of it
        cu = bpy.data.curves.new("line", "CURVE")
        cu.splines.new("POLY").points.add(2)
        parts.objects.link(bpy.data.objects.new("line", cu))
    elif content == "faceless mesh":
        _mesh_object("points", [(0, 0, 0), (1, 0, 0)], [], parts)
    elif content == "empty":
        parts.objects.link(bpy.data.objects.new("marker", None))
    e = bpy.data.objects.new("tree_instance", None)
    e.instance_type, e.instance_collection = "COLLECTION", parts
    bpy.context.scene.collection.objects.link(e)
    bpy.context.view_layer.update()
    with pytest.raises(InputError) as err:
        addon["gather"].gather([e], bpy.context.evaluated_depsgraph_get())
    assert str(err.value) == ("nothing to bake: tree_instance renders no faces (no mesh with "
                              "faces, nor instances of one)")


def test_tree_asset_collection_with_its_leaf_source_hidden_from_render(addon):
    """The usual tree asset: a collection holding the emitter (Show Instancer for Render off)
    and its leaf source (hidden from render, far below), instanced by an Empty. Cycles renders
    the leaves where the particles put them -- not the source's own place, not the emitter."""
    asset = bpy.data.collections.new("tree asset")
    leaf = _mesh_object("leaf", [(-0.1, 0, 0), (0.1, 0, 0), (0.1, 0, 0.2), (-0.1, 0, 0.2)],
                        [(0, 1, 2, 3)], asset)
    leaf.location = (0.0, 0.0, -20.0)
    leaf.hide_render = True
    emitter = _mesh_object("emitter", [(0, 0, 0), (2, 0, 0), (2, 0, 2), (0, 0, 2)],
                           [(0, 1, 2, 3)], asset)
    st = emitter.modifiers.new("leaves", "PARTICLE_SYSTEM").particle_system.settings
    st.type, st.count, st.render_type, st.instance_object = "HAIR", 60, "OBJECT", leaf
    st.use_advanced_hair, st.particle_size = True, 1.0
    emitter.show_instancer_for_render = False
    e = bpy.data.objects.new("tree_instance", None)
    e.instance_type, e.instance_collection = "COLLECTION", asset
    e.location = (0.5, 0.0, 0.0)
    bpy.context.scene.collection.objects.link(e)
    bpy.context.view_layer.update()
    stats = {}
    mesh, warnings = addon["gather"].gather([e], bpy.context.evaluated_depsgraph_get(), stats=stats)
    assert warnings == [] and stats["instances"] == 60
    assert mesh.n_faces == 60 * 2  # the leaves only
    assert mesh.bounds()[0][2] > -1.0  # not the source at z = -20
    _camera_and_sun(*mesh.bounds())
    _assert_gathered_is_what_cycles_renders(addon, mesh, _cycles_coverage())


def test_nested_geometry_nodes_instancer_not_rendered_keeps_its_instances(addon):
    """A Geometry Nodes tree inside an instanced collection with Show Instancer for Render
    off: its trunk (its own geometry) is not rendered, its leaf instances are."""
    empties = _collection_trees()
    bpy.data.objects["tree"].show_instancer_for_render = False
    bpy.context.view_layer.update()
    mesh, warnings = addon["gather"].gather(empties, bpy.context.evaluated_depsgraph_get())
    assert warnings == [] and mesh.n_faces == 2 * 120 * 2  # the leaves, no trunk
    _camera_and_sun(*mesh.bounds())
    _assert_gathered_is_what_cycles_renders(addon, mesh, _cycles_coverage())


# -- hair curves (baked as prisms), point clouds and hair strands (named, left out) -----------------

def _fur(count=300, points=6, radius=None, seed=1):
    """A Curves object: ``count`` random-walk hairs of ``points`` points in a 1 m box, the
    points' radius attribute ``radius`` (None: no attribute, Cycles' default)."""
    rng = np.random.default_rng(seed)
    curves = bpy.data.hair_curves.new("fur")
    curves.add_curves([points] * count)
    steps = rng.normal(size=(count, points, 3)) * 0.06
    steps[:, 0] = 0.0
    pos = rng.uniform(-0.5, 0.5, (count, 1, 3)) + np.cumsum(steps, axis=1)
    curves.position_data.foreach_set("vector", pos.astype(np.float32).ravel())
    if radius is not None:
        attr = curves.attributes.new("radius", "FLOAT", "POINT")
        attr.data.foreach_set("value", np.full(count * points, radius, np.float32))
    mat = bpy.data.materials.new("fur")
    if mat.node_tree is None:
        mat.use_nodes = True
    bsdf = next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (0.6, 0.4, 0.2, 1.0)
    curves.materials.append(mat)
    obj = bpy.data.objects.new("Fur", curves)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.update()
    return obj


@pytest.mark.parametrize("radius", [None, 0.02])
def test_hair_curves_bake_as_prisms_covering_what_cycles_covers(addon, tmp_path, radius):
    """Hair curves (Cycles' default radius 0.005, or a radius attribute): the preview covers
    what Cycles' render of the curves covers, with their colour, and so does Cycles
    rendering the gathered prisms (one-sided, 6 triangles a segment)."""
    fur = _fur(radius=radius)
    _select_only(fur)
    mesh = _frame(addon, [fur])
    assert mesh.n_faces == 300 * 5 * 6 and not any(m.two_sided for m in mesh.materials)
    assert mesh.materials[0].kd == pytest.approx((0.6, 0.4, 0.2))
    s, preview, report = _bake_and_preview(tmp_path)
    cycles_img = render_blender_scene(bpy.context.scene, RES, RES, spp=16)
    cycles = float(cycles_img[..., 3].mean())
    _assert_coverage(preview, cycles)
    px = np.empty(RES * RES * 4, np.float32)
    bpy.data.images["Aniso3DTex Preview"].pixels.foreach_get(px)
    colour = float(px.reshape(-1, 4)[:, :3].mean())
    assert colour == pytest.approx(float(cycles_img[..., :3].mean()), rel=COVERAGE_REL)
    _assert_gathered_is_what_cycles_renders(addon, mesh, cycles, rel=0.05)


def test_prisms_are_two_radii_wide_on_average_and_face_outward(addon):
    """strands.tubes: a segment's prism, seen from directions around its axis, is 2 r wide
    on average (-9 / +5 % at most), its faces point away from the axis, and segments join
    the points of each curve only (an empty or one-point curve has none)."""
    st = addon["strands"]
    start, end, curve = st.segments(np.array([0, 3, 5, 5, 6, 10]))
    np.testing.assert_array_equal(start, [0, 1, 3, 6, 7, 8])
    np.testing.assert_array_equal(end, [1, 2, 4, 7, 8, 9])
    np.testing.assert_array_equal(curve, [0, 0, 1, 4, 4, 4])
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    r = 0.01
    verts, faces = st.tubes(np.stack([np.zeros(3), axis]), np.full(2, r), np.array([0]), np.array([1]))
    assert faces.shape == (2 * st.SIDES, 3)
    tri = verts[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre = tri.mean(axis=1)
    radial = centre - np.outer(centre @ axis, axis)
    assert (np.einsum("ij,ij->i", normal, radial) > 0).all()  # outward
    area = 0.5 * np.linalg.norm(normal, axis=1)
    u = np.cross(axis, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    theta = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    views = np.outer(np.cos(theta), u) + np.outer(np.sin(theta), w)  # perpendicular to the axis
    unit = normal / np.linalg.norm(normal, axis=1, keepdims=True)
    # one-sided: the faces turned to the view; per unit length (the segment is 1 long)
    width = (np.clip(views @ unit.T, 0, None) * area).sum(axis=1)
    assert width.mean() == pytest.approx(2 * r, rel=1e-3)
    assert width.min() >= 0.9 * 2 * r and width.max() <= 1.05 * 2 * r


def test_hair_curves_keep_a_constant_alpha(addon):
    """A constant Principled Alpha on the hair material scales the prisms' cut-out as on
    faces (a 1 x 1 image, the prisms' UVs at 0); nothing is noted."""
    fur = _fur(count=4)
    bsdf = next(n for n in fur.data.materials[0].node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Alpha"].default_value = 0.5
    mesh, warnings = addon["gather"].gather([fur], bpy.context.evaluated_depsgraph_get())
    assert warnings == []
    assert mesh.materials[0].image.shape == (1, 1, 4) and mesh.materials[0].image[0, 0, 3] == 0.5
    assert mesh.uvs is not None and not mesh.uvs.any()


def test_curve_radius_default_is_what_cycles_renders(addon):
    """One straight 1 m hair without a radius attribute covers 1 m x 2 r in Cycles with
    r = gather.DEFAULT_CURVE_RADIUS (the measurement the constant comes from)."""
    curves = bpy.data.hair_curves.new("hair")
    curves.add_curves([5])
    curves.position_data.foreach_set("vector", np.array(
        [(x, 0.0, 0.0) for x in np.linspace(-0.5, 0.5, 5)], np.float32).ravel())
    hair = bpy.data.objects.new("Hair", curves)
    bpy.context.scene.collection.objects.link(hair)
    _camera_and_sun((-0.6, 0.0, -0.6), (0.6, 0.0, 0.6))
    scene = bpy.context.scene
    span = scene.camera.data.ortho_scale
    img = render_blender_scene(scene, 128, 128, spp=16)
    width = float(img[..., 3].mean()) * span * span / 1.0
    assert width == pytest.approx(2 * addon["gather"].DEFAULT_CURVE_RADIUS, rel=0.1)
    mesh, _ = addon["gather"].gather([hair], bpy.context.evaluated_depsgraph_get())
    assert mesh.total_area() == pytest.approx(
        3 * 1.0 * np.sqrt(3) * addon["gather"].DEFAULT_CURVE_RADIUS * addon["strands"].PRISM_SCALE,
        rel=1e-4)  # three sides of sqrt(3) x the circumradius, 1 m long


# -- what Cycles renders that the bake leaves out: hair curves, point clouds, hair strands -----------

def _points_object(name, verts, radius=None):
    """A mesh object whose Geometry Nodes turn its vertices into a point cloud (Mesh to Points,
    radius ``radius``, or no radius attribute with None), the mesh dropped."""
    from bench.instances import _group

    obj = _mesh_object(name, verts, [])
    ng, gin, gout = _group(bpy, f"{name} points")
    to_points = ng.nodes.new("GeometryNodeMeshToPoints")
    ng.links.new(gin.outputs[0], to_points.inputs["Mesh"])
    out = to_points.outputs["Points"]
    if radius is None:
        rm = ng.nodes.new("GeometryNodeRemoveAttribute")
        rm.inputs["Name"].default_value = "radius"
        ng.links.new(out, rm.inputs["Geometry"])
        out = rm.outputs["Geometry"]
    else:
        to_points.inputs["Radius"].default_value = radius
    ng.links.new(out, gout.inputs[0])
    obj.modifiers.new("points", "NODES").node_group = ng
    bpy.context.view_layer.update()
    return obj


def test_hair_strands_are_named_not_silent_and_point_clouds_baked(addon):
    """Hair particles rendered as paths: Cycles draws them, the bake leaves them out and one
    warning line names them. A Curves object and a Geometry Nodes point cloud are baked
    (prisms, icosahedra); an empty point cloud object renders nothing, and says so."""
    card = _mesh_object("card", [(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1)], [(0, 1, 2, 3)])
    curves = bpy.data.hair_curves.new("hair")
    curves.add_curves([4, 4])
    hair = bpy.data.objects.new("Hair", curves)
    bpy.context.scene.collection.objects.link(hair)
    dots = _points_object("Dots", [(0, 1, 0), (1, 1, 0), (1, 1, 1)], radius=0.05)
    points = bpy.data.objects.new("Points", bpy.data.pointclouds.new("points"))
    bpy.context.scene.collection.objects.link(points)
    bpy.ops.mesh.primitive_plane_add()
    furry = bpy.context.active_object
    furry.name = "Furry"
    fur = furry.modifiers.new("fur", "PARTICLE_SYSTEM").particle_system
    fur.name = "fur"
    fur.settings.type, fur.settings.count = "HAIR", 20
    bpy.context.view_layer.update()
    objs = [card, hair, dots, points, furry]
    _select_only(*objs)
    mesh, warnings = addon["gather"].gather(objs, bpy.context.evaluated_depsgraph_get())
    # the card, Hair's 2 curves of 3 segments, Dots' 3 points, Furry's plane
    assert mesh.n_faces == 2 + 6 * 2 * 3 + 20 * 3 + 2
    line = [w for w in warnings if "leaves out" in w]
    assert len(line) == 1 and "Furry (hair particles 'fur')" in line[0], warnings
    assert "Hair" not in line[0] and "Dots" not in line[0]
    assert any("skipped Points" in w for w in warnings), warnings
    with pytest.raises(InputError, match=r"nothing to bake: Points renders no faces"):
        addon["gather"].gather([points], bpy.context.evaluated_depsgraph_get())


def test_point_cloud_bakes_as_icosahedra_covering_what_cycles_covers(addon, tmp_path):
    """400 points (radius 0.02) Geometry Nodes make from a mesh's vertices: Cycles draws
    spheres; the preview of their icosahedra covers what Cycles covers, and so does Cycles
    rendering the gathered icosahedra."""
    rng = np.random.default_rng(4)
    dots = _points_object("Dots", [tuple(v) for v in rng.uniform(-0.5, 0.5, (400, 3))], radius=0.02)
    _select_only(dots)
    mesh = _frame(addon, [dots])
    assert mesh.n_faces == 400 * 20 and not any(m.two_sided for m in mesh.materials)
    s, preview, report = _bake_and_preview(tmp_path)
    cycles = _cycles_coverage()
    _assert_coverage(preview, cycles)
    _assert_gathered_is_what_cycles_renders(addon, mesh, cycles, rel=0.05)


def test_point_radius_default_is_what_cycles_renders(addon):
    """One point without a radius attribute covers pi r^2 in Cycles with r =
    gather.DEFAULT_POINT_RADIUS; its icosahedron's surface is 4 pi r^2 (mean projection pi r^2)."""
    dot = _points_object("Dot", [(0.0, 0.0, 0.0)])
    _camera_and_sun((-0.1, 0.0, -0.1), (0.1, 0.0, 0.1))
    scene = bpy.context.scene
    span = scene.camera.data.ortho_scale
    img = render_blender_scene(scene, 128, 128, spp=16)
    r = addon["gather"].DEFAULT_POINT_RADIUS
    assert float(img[..., 3].mean()) * span * span == pytest.approx(np.pi * r * r, rel=0.05)
    mesh, _ = addon["gather"].gather([dot], bpy.context.evaluated_depsgraph_get())
    assert mesh.total_area() == pytest.approx(4 * np.pi * r * r, rel=1e-6)


def test_icosahedra_show_a_spheres_area_on_average_and_face_outward(addon):
    """strands.spheres: the icosahedron's projected area over random directions is pi r^2 on
    average (within 5 % any way), its faces point away from the centre."""
    st = addon["strands"]
    r = 0.03
    centre = np.array([1.0, -2.0, 0.5])
    verts, faces = st.spheres(centre[None], np.array([r]))
    tri = verts[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert (np.einsum("ij,ij->i", normal, tri.mean(axis=1) - centre) > 0).all()
    area = 0.5 * np.linalg.norm(normal, axis=1)
    unit = normal / (2 * area[:, None])
    views = np.random.default_rng(0).normal(size=(4000, 3))
    views /= np.linalg.norm(views, axis=1, keepdims=True)
    shown = (np.clip(views @ unit.T, 0, None) * area).sum(axis=1)
    assert shown.mean() == pytest.approx(np.pi * r * r, rel=5e-3)
    assert shown.min() >= 0.95 * np.pi * r * r and shown.max() <= 1.05 * np.pi * r * r


def test_cyclic_hair_curves_stay_open_as_cycles_draws_them(addon):
    """Cycles draws a hair curve through its points and ignores the ``cyclic`` attribute
    (measured: a cyclic square of 4 points covers 3 sides), so the bake does not close it."""
    curves = bpy.data.hair_curves.new("hair")
    curves.add_curves([4])
    curves.position_data.foreach_set("vector", np.array(
        [(-0.4, 0, -0.4), (0.4, 0, -0.4), (0.4, 0, 0.4), (-0.4, 0, 0.4)], np.float32).ravel())
    curves.attributes.new("radius", "FLOAT", "POINT").data.foreach_set("value", [0.02] * 4)
    curves.attributes.new("cyclic", "BOOLEAN", "CURVE").data.foreach_set("value", [True])
    hair = bpy.data.objects.new("Hair", curves)
    bpy.context.scene.collection.objects.link(hair)
    _camera_and_sun((-0.5, 0.0, -0.5), (0.5, 0.0, 0.5))
    scene = bpy.context.scene
    span = scene.camera.data.ortho_scale
    covered = float(render_blender_scene(scene, RES, RES, spp=16)[..., 3].mean()) * span * span
    assert covered == pytest.approx(3 * 0.8 * 0.04, rel=0.1)  # 3 sides 0.8 long, 2 r wide
    mesh, warnings = addon["gather"].gather([hair], bpy.context.evaluated_depsgraph_get())
    assert mesh.n_faces == 3 * 2 * addon["strands"].SIDES and warnings == []


def test_bezier_hair_curves_are_baked_along_their_control_points_with_a_note(addon):
    """A Bezier curve (the ``curve_type`` attribute) is baked along its control points, and
    one note names it."""
    curves = bpy.data.hair_curves.new("hair")
    curves.add_curves([5, 5])
    pos = np.random.default_rng(0).uniform(-1, 1, (10, 3)).astype(np.float32)
    curves.position_data.foreach_set("vector", pos.ravel())
    mat = bpy.data.materials.new("strands")
    curves.materials.append(mat)
    hair = bpy.data.objects.new("Hair", curves)
    bpy.context.scene.collection.objects.link(hair)
    bpy.context.view_layer.update()
    mesh, warnings = addon["gather"].gather([hair], bpy.context.evaluated_depsgraph_get())
    assert warnings == []
    curves.set_types(type="BEZIER", indices=[1])
    bpy.context.view_layer.update()
    mesh, warnings = addon["gather"].gather([hair], bpy.context.evaluated_depsgraph_get())
    assert mesh.n_faces == 2 * 4 * 2 * addon["strands"].SIDES
    assert warnings == ["material 'strands': Bezier curves baked along their control points"]
