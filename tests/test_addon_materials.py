"""Node materials the gatherer reads (aniso3dtex_addon.gather): Mix Shader (constant and
texture factors, Principled + Translucent), a separate opacity map, a Color Attribute (per
corner and per point), a node group, and the one warning per material for what is not read.
Each material is built with bpy on a small mesh and checked in the gathered Mesh and, where
it changes the bake, in the baked texture."""
from __future__ import annotations

import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from core.bake import bake  # noqa: E402
from core.grid import Grid  # noqa: E402


pytestmark = pytest.mark.usefixtures("factory")  # conftest: registered, empty scene around each


@pytest.fixture(scope="module")
def gather(addon):
    return addon["gather"]


def _quads(n=2, name="quads"):
    """``n`` unit quads side by side in the XY plane, UV-mapped each to the whole [0, 1]^2."""
    verts, faces = [], []
    for i in range(n):
        verts += [(i, 0, 0), (i + 1, 0, 0), (i + 1, 1, 0), (i, 1, 0)]
        faces.append(tuple(range(4 * i, 4 * i + 4)))
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    uv = me.uv_layers.new(name="UVMap")
    uv.uv.foreach_set("vector", np.tile([0, 0, 1, 0, 1, 1, 0, 1], n).astype(np.float32))
    me.update()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _material(name):
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    return mat, nt, out


def _image(name, rgba, non_color=False):
    """A float image from (H, W, 4) linear RGBA, top row first."""
    rgba = np.asarray(rgba, np.float32)
    h, w = rgba.shape[:2]
    img = bpy.data.images.new(name, width=w, height=h, alpha=True, float_buffer=True)
    if non_color:
        img.colorspace_settings.name = "Non-Color"
    img.pixels.foreach_set(np.ascontiguousarray(rgba[::-1]).ravel())
    return img


def _tex(nt, img):
    node = nt.nodes.new("ShaderNodeTexImage")
    node.image = img
    return node


def _gather(gather, obj):
    bpy.context.view_layer.update()
    return gather.gather([obj], bpy.context.evaluated_depsgraph_get())


def _opaque_share(mesh):
    """The baked area over the mesh's (two-sided surfels count both sides)."""
    grid = Grid.from_bounds(*mesh.bounds(), 8)
    S = bake(mesh, grid, kind="isotropic").texture.S.sum() * grid.h ** 2
    return S / (2.0 * mesh.total_area())


def _principled(nt, rgb):
    p = nt.nodes.new("ShaderNodeBsdfPrincipled")
    p.inputs["Base Color"].default_value = (*rgb, 1.0)
    return p


def _mix_shader(nt, out, first, second, fac):
    """A Mix Shader of two BSDF nodes into the output's Surface; ``fac`` a number or a socket."""
    mix = nt.nodes.new("ShaderNodeMixShader")
    if isinstance(fac, (int, float)):
        mix.inputs["Fac"].default_value = fac
    else:
        nt.links.new(fac, mix.inputs["Fac"])
    nt.links.new(first.outputs["BSDF"], mix.inputs[1])
    nt.links.new(second.outputs["BSDF"], mix.inputs[2])
    nt.links.new(mix.outputs["Shader"], out.inputs["Surface"])
    return mix


# -- Mix Shader ---------------------------------------------------------------------------------

def test_mix_of_principled_and_translucent_blends_the_colours(gather):
    obj = _quads(1)
    mat, nt, out = _material("leaf mix")
    p = _principled(nt, (0.8, 0.0, 0.0))
    p.inputs["Specular IOR Level"].default_value = 0.5
    tr = nt.nodes.new("ShaderNodeBsdfTranslucent")
    tr.inputs["Color"].default_value = (0.0, 0.4, 0.0, 1.0)
    _mix_shader(nt, out, p, tr, 0.25)
    obj.data.materials.append(mat)
    mesh, warnings = _gather(gather, obj)
    m = mesh.materials[0]
    assert warnings == []
    assert m.kd == pytest.approx((0.6, 0.1, 0.0))
    assert m.ks == pytest.approx(0.75 * 0.04)  # Specular 0.5 -> 0.04, weighted by 1 - 0.25


def test_mix_shader_sharing_a_texture_keeps_it_exactly(gather):
    obj = _quads(1)
    mat, nt, out = _material("shared texture")
    img = _image("leaf", np.full((4, 4, 4), [0.5, 0.5, 0.5, 1.0]))
    p, tr = _principled(nt, (1, 1, 1)), nt.nodes.new("ShaderNodeBsdfTranslucent")
    for bsdf, socket in ((p, "Base Color"), (tr, "Color")):
        mul = nt.nodes.new("ShaderNodeMix")
        mul.data_type, mul.blend_type = "RGBA", "MULTIPLY"
        mul.inputs["Factor"].default_value = 1.0
        nt.links.new(_tex(nt, img).outputs["Color"], mul.inputs[6])
        mul.inputs[7].default_value = (0.2, 0.6, 0.2, 1.0) if bsdf is p else (0.6, 0.6, 0.2, 1.0)
        nt.links.new(mul.outputs[2], bsdf.inputs[socket])
    _mix_shader(nt, out, p, tr, 0.5)
    obj.data.materials.append(mat)
    mesh, warnings = _gather(gather, obj)
    m = mesh.materials[0]
    assert warnings == []
    assert m.kd == pytest.approx((0.4, 0.6, 0.2)) and m.image is not None
    np.testing.assert_allclose(m.image[..., :3], 0.5)


def test_mix_shader_texture_factor_is_the_image_mean(gather):
    obj = _quads(1)
    mat, nt, out = _material("texture factor")
    fac = np.zeros((4, 4, 4), np.float32)
    fac[..., 3] = 1.0
    fac[:1, :, :3] = 1.0  # a quarter white: mean luminance 0.25
    img = _image("factor", fac, non_color=True)
    a, b = _principled(nt, (1, 0, 0)), _principled(nt, (0, 0, 1))
    _mix_shader(nt, out, a, b, _tex(nt, img).outputs["Color"])
    obj.data.materials.append(mat)
    mesh, warnings = _gather(gather, obj)
    assert warnings == []
    assert mesh.materials[0].kd == pytest.approx((0.75, 0.0, 0.25), abs=1e-5)


@pytest.mark.parametrize("transparent_on_top, transparent_columns, opaque, rel", [
    (True, 2, 0.5, 0.1),      # factor 1 shows the Principled: the image's alpha is the opacity
    (False, 1, 0.25, 0.15),   # Transparent on the bottom socket: opacity 1 - image, not 0.75
])
def test_mix_with_transparent_by_an_image_is_a_cut_out(gather, transparent_on_top,
                                                         transparent_columns, opaque, rel):
    obj = _quads(1)
    mat, nt, out = _material("cut-out")
    alpha = np.ones((4, 4, 4), np.float32)
    alpha[:, :transparent_columns, 3] = 0.0
    img = _image("card", alpha)
    p = _principled(nt, (0.2, 0.5, 0.1))
    tr = nt.nodes.new("ShaderNodeBsdfTransparent")
    first, second = (tr, p) if transparent_on_top else (p, tr)
    _mix_shader(nt, out, first, second, _tex(nt, img).outputs["Alpha"])
    obj.data.materials.append(mat)
    mesh, warnings = _gather(gather, obj)
    m = mesh.materials[0]
    assert warnings == [] and m.kd == pytest.approx((0.2, 0.5, 0.1))
    expected = alpha[..., 3] if transparent_on_top else 1.0 - alpha[..., 3]
    np.testing.assert_array_equal(m.image[..., 3], expected)
    assert _opaque_share(mesh) == pytest.approx(opaque, rel=rel)


# -- a separate opacity map ----------------------------------------------------------------------

def test_separate_opacity_map_is_honoured(gather):
    obj = _quads(1)
    mat, nt, out = _material("opacity map")
    colour = _image("colour", np.full((8, 8, 4), [0.2, 0.6, 0.1, 1.0]))
    opacity = np.ones((4, 4, 4), np.float32)
    opacity[:, :, :3] = 0.0
    opacity[:, 3:, :3] = 1.0  # a quarter opaque (white in a black map), through Color
    omap = _image("opacity", opacity, non_color=True)
    p = _principled(nt, (1, 1, 1))
    nt.links.new(_tex(nt, colour).outputs["Color"], p.inputs["Base Color"])
    nt.links.new(_tex(nt, omap).outputs["Color"], p.inputs["Alpha"])
    nt.links.new(p.outputs["BSDF"], out.inputs["Surface"])
    obj.data.materials.append(mat)
    mesh, warnings = _gather(gather, obj)
    m = mesh.materials[0]
    assert warnings == []
    assert m.image.shape == (8, 8, 4)  # the finer grid (the colour's) carries the resampled map
    np.testing.assert_allclose(m.image[..., :3], np.broadcast_to([0.2, 0.6, 0.1], (8, 8, 3)), atol=1e-6)
    assert m.image[..., 3].mean() == pytest.approx(0.25, abs=0.07)
    # (bilinear with Repeat, as Blender samples: the first column blends with the last)
    assert m.image[:, 1:5, 3].max() == 0.0 and m.image[:, 6:, 3].min() >= 0.75
    assert _opaque_share(mesh) == pytest.approx(0.25, abs=0.07)  # not 1 (+300 % if ignored)


def test_fine_opacity_map_is_not_blurred_by_a_coarse_colour_texture(gather):
    obj = _quads(1)
    mat, nt, out = _material("fine cut-out")
    opacity = np.zeros((16, 16, 4), np.float32)
    opacity[:, 8:] = 1.0  # the right half opaque, sharp at 16 texels
    p = _principled(nt, (1, 1, 1))
    nt.links.new(_tex(nt, _image("coarse", np.full((2, 2, 4), [0.5, 0.5, 0.5, 1.0]))).outputs["Color"],
                 p.inputs["Base Color"])
    nt.links.new(_tex(nt, _image("fine", opacity)).outputs["Alpha"], p.inputs["Alpha"])
    nt.links.new(p.outputs["BSDF"], out.inputs["Surface"])
    obj.data.materials.append(mat)
    mesh, warnings = _gather(gather, obj)
    m = mesh.materials[0]
    assert warnings == [] and m.image.shape == (16, 16, 4)
    np.testing.assert_array_equal(m.image[..., 3], opacity[..., 3])
    np.testing.assert_allclose(m.image[..., :3], 0.5)
    assert _opaque_share(mesh) == pytest.approx(0.5, abs=0.03)


def test_opacity_map_on_a_plain_colour(gather):
    obj = _quads(1)
    mat, nt, out = _material("plain with opacity")
    opacity = np.ones((2, 2, 4), np.float32)
    opacity[0, :, 3] = 0.0
    p = _principled(nt, (0.3, 0.3, 0.3))
    nt.links.new(_tex(nt, _image("o", opacity)).outputs["Alpha"], p.inputs["Alpha"])
    nt.links.new(p.outputs["BSDF"], out.inputs["Surface"])
    obj.data.materials.append(mat)
    mesh, warnings = _gather(gather, obj)
    m = mesh.materials[0]
    assert warnings == [] and m.kd == pytest.approx((0.3, 0.3, 0.3))
    np.testing.assert_array_equal(m.image[..., 3], opacity[..., 3])
    np.testing.assert_array_equal(m.image[..., :3], 1.0)


# -- Color Attribute ---------------------------------------------------------------------------

@pytest.mark.parametrize("domain", ["CORNER", "POINT"])
def test_color_attribute_becomes_per_corner_colour(gather, domain):
    obj = _quads(2)
    me = obj.data
    attr = me.color_attributes.new("Col", "FLOAT_COLOR", domain)
    n = len(me.loops) if domain == "CORNER" else len(me.vertices)
    rgba = np.zeros((n, 4), np.float32)
    rgba[:, 3] = 1.0
    rgba[: n // 2, 0] = 1.0  # the first quad red, the second green
    rgba[n // 2:, 1] = 1.0
    attr.data.foreach_set("color", rgba.ravel())
    mat, nt, out = _material("vertex colours")
    p = _principled(nt, (1, 1, 1))
    vc = nt.nodes.new("ShaderNodeVertexColor")
    vc.layer_name = "Col"
    nt.links.new(vc.outputs["Color"], p.inputs["Base Color"])
    nt.links.new(p.outputs["BSDF"], out.inputs["Surface"])
    me.materials.append(mat)
    mesh, warnings = _gather(gather, obj)
    assert warnings == [] and mesh.colors is not None and mesh.colors.shape == (4, 3, 3)
    red = mesh.triangles().mean(axis=1)[:, 0] < 1.0
    np.testing.assert_allclose(mesh.colors[red], np.broadcast_to([1, 0, 0], (2, 3, 3)))
    np.testing.assert_allclose(mesh.colors[~red], np.broadcast_to([0, 1, 0], (2, 3, 3)))
    grid = Grid.from_bounds(*mesh.bounds(), 8)
    tex = bake(mesh, grid, kind="isotropic").texture
    kd = tex.kd.reshape(-1, 3)
    assert kd[:, 0].max() == pytest.approx(1.0) and kd[:, 1].max() == pytest.approx(1.0)
    assert kd[:, 2].max() == 0.0  # no blue anywhere: the colours came from the attribute


def test_color_attribute_through_attribute_node_times_a_colour(gather):
    obj = _quads(1)
    attr = obj.data.color_attributes.new("tint", "BYTE_COLOR", "CORNER")
    attr.data.foreach_set("color", np.tile([0.5, 0.5, 0.5, 1.0], 4).astype(np.float32))
    mat, nt, out = _material("tinted")
    p = _principled(nt, (1, 1, 1))
    node = nt.nodes.new("ShaderNodeAttribute")
    node.attribute_name = "tint"
    mul = nt.nodes.new("ShaderNodeMix")
    mul.data_type, mul.blend_type = "RGBA", "MULTIPLY"
    mul.inputs["Factor"].default_value = 1.0
    nt.links.new(node.outputs["Color"], mul.inputs[6])
    mul.inputs[7].default_value = (0.2, 0.4, 0.6, 1.0)
    nt.links.new(mul.outputs[2], p.inputs["Base Color"])
    nt.links.new(p.outputs["BSDF"], out.inputs["Surface"])
    obj.data.materials.append(mat)
    mesh, warnings = _gather(gather, obj)
    assert warnings == []
    assert mesh.materials[0].kd == pytest.approx((0.2, 0.4, 0.6))
    np.testing.assert_allclose(mesh.colors, 0.5, atol=5e-3)  # byte storage (sRGB), read linear


def test_missing_color_attribute_is_black_with_one_warning(gather):
    obj = _quads(1)
    mat, nt, out = _material("missing attribute")
    p = _principled(nt, (1, 1, 1))
    vc = nt.nodes.new("ShaderNodeVertexColor")
    vc.layer_name = "nope"
    nt.links.new(vc.outputs["Color"], p.inputs["Base Color"])
    nt.links.new(p.outputs["BSDF"], out.inputs["Surface"])
    obj.data.materials.append(mat)
    mesh, warnings = _gather(gather, obj)
    assert len(warnings) == 1 and "'missing attribute'" in warnings[0] and "black" in warnings[0]
    np.testing.assert_array_equal(mesh.colors, 0.0)


# -- node groups ---------------------------------------------------------------------------------

def test_node_group_feeding_base_color_is_followed(gather):
    obj = _quads(1)
    group = bpy.data.node_groups.new("leaf colour", "ShaderNodeTree")
    group.interface.new_socket("Tint", in_out="INPUT", socket_type="NodeSocketColor")
    group.interface.new_socket("Color", in_out="OUTPUT", socket_type="NodeSocketColor")
    gin, gout = group.nodes.new("NodeGroupInput"), group.nodes.new("NodeGroupOutput")
    mul = group.nodes.new("ShaderNodeMix")
    mul.data_type, mul.blend_type = "RGBA", "MULTIPLY"
    mul.inputs["Factor"].default_value = 1.0
    rgb = group.nodes.new("ShaderNodeRGB")
    rgb.outputs[0].default_value = (0.5, 1.0, 0.5, 1.0)
    group.links.new(gin.outputs["Tint"], mul.inputs[6])
    group.links.new(rgb.outputs[0], mul.inputs[7])
    group.links.new(mul.outputs[2], gout.inputs["Color"])
    mat, nt, out = _material("grouped")
    node = nt.nodes.new("ShaderNodeGroup")
    node.node_tree = group
    node.inputs["Tint"].default_value = (0.4, 0.2, 0.8, 1.0)
    p = _principled(nt, (1, 1, 1))
    nt.links.new(node.outputs["Color"], p.inputs["Base Color"])
    nt.links.new(p.outputs["BSDF"], out.inputs["Surface"])
    obj.data.materials.append(mat)
    mesh, warnings = _gather(gather, obj)
    assert warnings == []
    assert mesh.materials[0].kd == pytest.approx((0.2, 0.2, 0.4))


def test_shader_inside_a_node_group(gather):
    obj = _quads(1)
    group = bpy.data.node_groups.new("leaf shader", "ShaderNodeTree")
    group.interface.new_socket("Shader", in_out="OUTPUT", socket_type="NodeSocketShader")
    gout = group.nodes.new("NodeGroupOutput")
    diff = group.nodes.new("ShaderNodeBsdfDiffuse")
    diff.inputs["Color"].default_value = (0.1, 0.3, 0.05, 1.0)
    group.links.new(diff.outputs["BSDF"], gout.inputs["Shader"])
    mat, nt, out = _material("grouped shader")
    node = nt.nodes.new("ShaderNodeGroup")
    node.node_tree = group
    nt.links.new(node.outputs["Shader"], out.inputs["Surface"])
    obj.data.materials.append(mat)
    mesh, warnings = _gather(gather, obj)
    assert warnings == [] and mesh.materials[0].kd == pytest.approx((0.1, 0.3, 0.05))


# -- what is not read ----------------------------------------------------------------------------

def test_what_is_not_read_gives_one_warning_naming_the_material(gather):
    obj = _quads(1)
    mat, nt, out = _material("fancy leaf")
    a, b = _principled(nt, (1, 0, 0)), _principled(nt, (0, 1, 0))
    b.inputs["Alpha"].default_value = 0.5
    fresnel = nt.nodes.new("ShaderNodeFresnel")
    noise = nt.nodes.new("ShaderNodeTexNoise")
    nt.links.new(noise.outputs["Color"], a.inputs["Base Color"])
    _mix_shader(nt, out, a, b, fresnel.outputs["Fac"])
    obj.data.materials.append(mat)
    mesh, warnings = _gather(gather, obj)
    assert len(warnings) == 1, warnings
    w = warnings[0]
    assert w.startswith("material 'fancy leaf':")
    assert "factor from ShaderNodeFresnel" in w and "0.5" in w
    assert "ShaderNodeTexNoise" in w and "Alpha" not in w  # a constant Alpha is read
    # what was used: the noise socket's own value blended half-half with green
    value = np.array(a.inputs["Base Color"].default_value[:3])
    assert mesh.materials[0].kd == pytest.approx(tuple(0.5 * value + 0.5 * np.array([0, 1, 0])))
    assert mesh.materials[0].image[..., 3] == pytest.approx(0.75)  # half opaque, half at 0.5


def test_bake_operator_reports_the_material_warning(gather, tmp_path):
    obj = _quads(1)
    mat, nt, out = _material("glowing")
    em = nt.nodes.new("ShaderNodeEmission")
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    obj.data.materials.append(mat)
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    s = bpy.context.scene.aniso3dtex
    s.output_folder, s.resolution = str(tmp_path) + os.sep, 4
    bpy.context.view_layer.update()
    mesh, warnings = gather.gather([obj], bpy.context.evaluated_depsgraph_get())
    assert len(warnings) == 1 and "'glowing'" in warnings[0] and "ShaderNodeEmission" in warnings[0]
    assert bpy.ops.aniso3dtex.bake() == {"FINISHED"}


# -- against Cycles: leaf cards cut out by an opacity map, a constant Alpha ------------------------

def _cards(n=60, size=0.3, seed=3):
    """``n`` random square cards (UV-mapped each to [0, 1]^2) in a 1 m box."""
    rng = np.random.default_rng(seed)
    verts, faces = [], []
    for i in range(n):
        c = rng.uniform(-0.5, 0.5, 3)
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        corners = [c + size / 2 * (sx * q[:, 0] + sy * q[:, 1]) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        verts += [tuple(p) for p in corners]
        faces.append(tuple(range(4 * i, 4 * i + 4)))
    me = bpy.data.meshes.new("cards")
    me.from_pydata(verts, [], faces)
    uv = me.uv_layers.new(name="UVMap")
    uv.uv.foreach_set("vector", np.tile([0, 0, 1, 0, 1, 1, 0, 1], n).astype(np.float32))
    me.update()
    cards = bpy.data.objects.new("cards", me)
    bpy.context.scene.collection.objects.link(cards)
    return cards


def _camera_from_minus_y(scene, ortho_scale, sun_rotation):
    """An orthographic camera at -5 Y looking along +Y, and a sun of that rotation."""
    cam = bpy.data.cameras.new("camera")
    cam.type, cam.ortho_scale = "ORTHO", ortho_scale
    cam_obj = bpy.data.objects.new("camera", cam)
    scene.collection.objects.link(cam_obj)
    cam_obj.location, cam_obj.rotation_euler = (0.0, -5.0, 0.0), (np.pi / 2, 0.0, 0.0)
    scene.camera = cam_obj
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.rotation_euler = sun_rotation
    scene.collection.objects.link(sun)


def _card_scene(cards, tmp_path):
    """An orthographic camera from -Y framing the cards' box, a sun; the add-on's settings
    for a bake at 32 and a 64^2 preview. Returns ``coverages()``: (preview, Cycles) mean alpha."""
    from bench.cycles_reference import render_blender_scene

    scene = bpy.context.scene
    _camera_from_minus_y(scene, 1.6, sun_rotation=(0.0, 0.0, 0.0))  # the sun from above
    scene.render.resolution_x = scene.render.resolution_y = 64
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    cards.select_set(True)
    bpy.context.view_layer.objects.active = cards
    s = scene.aniso3dtex
    s.output_folder, s.resolution = str(tmp_path) + os.sep, 32
    s.preview_mode, s.preview_width, s.preview_height, s.preview_samples = "SIZE", 64, 64, 4
    bpy.context.view_layer.update()

    def coverages():
        assert bpy.ops.aniso3dtex.bake() == {"FINISHED"}, s.last_message
        assert bpy.ops.aniso3dtex.preview() == {"FINISHED"}, s.last_message
        px = np.empty(64 * 64 * 4, np.float32)
        bpy.data.images["Aniso3DTex Preview"].pixels.foreach_get(px)
        return (float(px.reshape(-1, 4)[:, 3].mean()),
                float(render_blender_scene(scene, 64, 64, spp=16)[..., 3].mean()))

    return coverages


#: The preview's coverage against Cycles' (relative), the issue's bound.
COVERAGE_REL = 0.15


def test_opacity_map_cuts_the_preview_as_it_cuts_cycles(gather, tmp_path):
    """Cards cut out by an opacity map of their own (a disc, through Color): the preview
    covers what Cycles' render of the scene covers, and the map takes from the preview the
    share it takes from Cycles."""
    cards = _cards()
    yy, xx = np.mgrid[0:32, 0:32]
    disc = (((xx + 0.5) / 32 - 0.5) ** 2 + ((yy + 0.5) / 32 - 0.5) ** 2 < 0.45 ** 2).astype(np.float32)
    omap = np.ones((32, 32, 4), np.float32)
    omap[..., :3] = disc[..., None]
    mat, nt, out = _material("disc cards")
    p = _principled(nt, (1, 1, 1))
    nt.links.new(_tex(nt, _image("green", np.full((8, 8, 4), [0.1, 0.5, 0.1, 1.0]))).outputs["Color"],
                 p.inputs["Base Color"])
    nt.links.new(_tex(nt, _image("disc", omap, non_color=True)).outputs["Color"], p.inputs["Alpha"])
    nt.links.new(p.outputs["BSDF"], out.inputs["Surface"])
    cards.data.materials.append(mat)
    coverages = _card_scene(cards, tmp_path)
    preview, cycles = coverages()
    assert abs(preview - cycles) <= COVERAGE_REL * cycles, (preview, cycles)
    p.inputs["Alpha"].links[0].is_muted = True  # the map ignored: whole cards
    preview_full, cycles_full = coverages()
    assert cycles_full > 1.15 * cycles  # the scene can tell an ignored map apart (ratio 1 vs < 0.87)
    # the map removes from the preview the share of coverage it removes in Cycles
    assert preview / preview_full == pytest.approx(cycles / cycles_full, rel=0.1), \
        (preview, preview_full, cycles, cycles_full)


def test_constant_alpha_thins_the_preview_as_it_thins_cycles(gather, tmp_path):
    """Principled Alpha 0.4, unlinked: Cycles lets 60 % through each card; the bake scales
    the cards' area by 0.4 (a 1 x 1 image on the plain colour), and the preview covers what
    Cycles covers -- and clearly less than the opaque cards."""
    cards = _cards()
    mat, nt, out = _material("thin cards")
    p = _principled(nt, (0.2, 0.5, 0.1))
    p.inputs["Alpha"].default_value = 0.4
    nt.links.new(p.outputs["BSDF"], out.inputs["Surface"])
    cards.data.materials.append(mat)
    mesh, warnings = _gather(gather, cards)
    m = mesh.materials[0]
    assert warnings == [] and m.kd == pytest.approx((0.2, 0.5, 0.1))
    assert m.image.shape == (1, 1, 4) and m.image[0, 0] == pytest.approx([1, 1, 1, 0.4])
    coverages = _card_scene(cards, tmp_path)
    preview, cycles = coverages()
    assert abs(preview - cycles) <= COVERAGE_REL * cycles, (preview, cycles)
    p.inputs["Alpha"].default_value = 1.0
    preview_full, cycles_full = coverages()
    assert cycles < 0.8 * cycles_full and preview < 0.8 * preview_full, \
        (preview, preview_full, cycles, cycles_full)


def test_constant_opacity_scales_an_image_alpha_and_a_transparent_mix(gather):
    """A constant Alpha multiplies a texture's cut-out; a Mix with Transparent at a constant
    factor is an opacity too (1 - factor with Transparent on the bottom), on a mesh without
    UVs (Cycles reads its images at (0, 0); the 1 x 1 image is the same everywhere)."""
    obj = _quads(1)
    mat, nt, out = _material("scaled cut-out")
    alpha = np.ones((4, 4, 4), np.float32)
    alpha[:, :2, 3] = 0.0
    p = _principled(nt, (1, 1, 1))
    tex = _tex(nt, _image("card", alpha))
    nt.links.new(tex.outputs["Color"], p.inputs["Base Color"])
    nt.links.new(tex.outputs["Alpha"], p.inputs["Alpha"])
    tr = nt.nodes.new("ShaderNodeBsdfTransparent")
    _mix_shader(nt, out, p, tr, 0.3)  # 30 % Transparent on the bottom: opacity 0.7
    obj.data.materials.append(mat)
    mesh, warnings = _gather(gather, obj)
    assert warnings == []
    np.testing.assert_allclose(mesh.materials[0].image[..., 3], 0.7 * alpha[..., 3], rtol=1e-6)
    plain = _quads(1, name="no uv")
    plain.data.uv_layers.remove(plain.data.uv_layers[0])
    mat2, nt2, out2 = _material("half")
    p2 = _principled(nt2, (0.3, 0.3, 0.3))
    p2.inputs["Alpha"].default_value = 0.5
    nt2.links.new(p2.outputs["BSDF"], out2.inputs["Surface"])
    plain.data.materials.append(mat2)
    mesh, warnings = _gather(gather, plain)
    assert warnings == [] and mesh.uvs is not None and not mesh.uvs.any()
    assert _opaque_share(mesh) == pytest.approx(0.5, rel=1e-6)


# -- image colour and alpha as Cycles' Image Texture node gives them -------------------------------

def _facing_quad(name):
    """A 2 x 2 quad facing the camera (from -Y) and a sun along the view; its material."""
    obj = _quads(1, name)
    obj.rotation_euler = (np.pi / 2, 0.0, 0.0)
    obj.location = (-0.5, 0.0, -0.5)
    scene = bpy.context.scene
    if scene.camera is None:  # the sun shining along +Y, onto the quad's front
        _camera_from_minus_y(scene, 1.0, sun_rotation=(np.pi / 2, 0.0, 0.0))
    mat, nt, out = _material(f"{name} material")
    p = _principled(nt, (1, 1, 1))
    p.inputs["Specular IOR Level"].default_value = 0.0
    p.inputs["Roughness"].default_value = 1.0
    nt.links.new(p.outputs["BSDF"], out.inputs["Surface"])
    obj.data.materials.append(mat)
    return obj, nt, p


def _cycles_colour_and_coverage(obj):
    """(straight mean colour, coverage) of Cycles' render of ``obj`` alone (32^2, 16 spp)."""
    from bench.cycles_reference import render_blender_scene

    for o in bpy.context.scene.objects:
        o.hide_render = o.type == "MESH" and o is not obj
    bpy.context.view_layer.update()
    img = render_blender_scene(bpy.context.scene, 32, 32, spp=16)
    cov = float(img[..., 3].mean())
    return float(img[..., :3].mean()) / max(cov, 1e-9), cov


@pytest.mark.parametrize("kind, space, mode, linked, out", [
    ("float", "Linear Rec.709", "STRAIGHT", True, "Color"),
    ("float", "Linear Rec.709", "STRAIGHT", False, "Color"),
    ("byte", "sRGB", "STRAIGHT", True, "Color"),
    ("byte", "sRGB", "STRAIGHT", False, "Color"),
    ("byte", "Linear Rec.709", "STRAIGHT", False, "Color"),
    ("byte", "Non-Color", "STRAIGHT", False, "Color"),
    ("byte", "sRGB", "CHANNEL_PACKED", False, "Color"),
    ("byte", "sRGB", "CHANNEL_PACKED", True, "Color"),
    ("byte", "sRGB", "NONE", True, "Color"),
    ("byte", "sRGB", "NONE", False, "Color"),
    ("float", "Linear Rec.709", "NONE", True, "Color"),
    ("byte", "sRGB", "STRAIGHT", False, "Color-and-dangling-Alpha"),
    ("byte", "sRGB", "PREMUL", True, "Color"),
    ("byte", "sRGB", "PREMUL", False, "Color"),
    ("packed", "sRGB", "PREMUL", True, "Color"),
    ("packed", "sRGB", "PREMUL", False, "Color"),
    ("packed", "sRGB", "STRAIGHT", False, "Color"),
    ("float", "Non-Color", "STRAIGHT", True, "Color"),
    ("float", "Linear Rec.709", "CHANNEL_PACKED", True, "Color"),
    ("float", "Linear Rec.709", "STRAIGHT", False, "Color-and-dangling-Alpha"),
    ("byte", "sRGB", "STRAIGHT", False, "Alpha-from-Color"),
    ("byte", "Non-Color", "STRAIGHT", False, "Alpha-from-Color"),
])
def test_image_colour_and_alpha_are_what_cycles_renders(gather, tmp_path, kind, space, mode, linked, out):
    """A texel (0.8, 0.8, 0.8, 0.5) through an Image Texture node: Cycles gives its Color
    premultiplied unless the node's Alpha output is linked (then straight; a float image,
    held premultiplied, divided by alpha), a byte image premultiplied in its encoded values,
    Non-Color and Channel Packed never changed, alpha mode None opaque, a Premultiplied byte
    file on disk taken as straight (packed: through Blender's buffer), an Alpha output into a
    node that reaches no output unused. The gathered colour and alpha (the mean the
    bake weights) match Cycles' render of a lit quad, against a white reference quad."""
    white, _, _ = _facing_quad("white")
    ref, _ = _cycles_colour_and_coverage(white)
    obj, nt, p = _facing_quad("textured")
    c = 0.4 if mode == "PREMUL" else 0.8  # a premultiplied file's colour is at most its alpha
    texel = np.full((4, 4, 4), [c, c, c, 0.5], np.float32)
    img = bpy.data.images.new("texel", 4, 4, alpha=True, float_buffer=kind == "float")
    if kind == "float":
        img.colorspace_settings.name, img.alpha_mode = space, mode
        img.pixels.foreach_set(texel.ravel())
    else:  # a PNG on disk, as byte textures come
        img.pixels.foreach_set(texel.ravel())
        img.filepath_raw, img.file_format = str(tmp_path / "texel.png"), "PNG"
        img.save()
        bpy.data.images.remove(img)
        img = bpy.data.images.load(str(tmp_path / "texel.png"))
        img.colorspace_settings.name, img.alpha_mode = space, mode
        if kind == "packed":  # Cycles reads it through Blender, not from the file
            img.pack()
    node = _tex(nt, img)
    if out == "Alpha-from-Color":  # an opacity map through Color (its own alpha unlinked)
        nt.links.new(node.outputs["Color"], p.inputs["Alpha"])
    else:
        nt.links.new(node.outputs["Color"], p.inputs["Base Color"])
        if linked:
            nt.links.new(node.outputs["Alpha"], p.inputs["Alpha"])
        if out == "Color-and-dangling-Alpha":  # Alpha into a node that reaches no output
            nt.links.new(node.outputs["Alpha"], nt.nodes.new("ShaderNodeMath").inputs[0])
    colour, coverage = _cycles_colour_and_coverage(obj)
    mesh, warnings = _gather(gather, obj)
    m = next(m for m in mesh.materials if m.name == "textured material")
    assert warnings == []
    assert float(m.image[..., 3].mean()) == pytest.approx(coverage, abs=0.02)
    if out != "Alpha-from-Color":
        assert float(m.image[..., :3].mean()) == pytest.approx(colour / ref, rel=0.03)


def test_preview_materials_hold_images_premultiplied_and_faces_flat(gather, addon):
    """blender_mesh (the add-on's own objects and materials): a straight texel (0.8, 0.4, 0.2,
    0.5) goes into Blender premultiplied, so Cycles renders its straight colour on half the
    area (straight pixels came out twice as bright) and the gatherer reads the texel back;
    faces are flat-shaded."""
    from core.mesh import Material, Mesh

    bm = addon["blender_mesh"]
    white, _, _ = _facing_quad("white")
    ref, _ = _cycles_colour_and_coverage(white)
    texel = np.full((4, 4, 4), [0.8, 0.4, 0.2, 0.5], np.float32)
    quad = Mesh(np.array([[-0.5, 0, -0.5], [0.5, 0, -0.5], [0.5, 0, 0.5], [-0.5, 0, 0.5]], float),
                np.array([[0, 1, 2], [0, 2, 3]]), np.zeros(2, int),
                np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float),
                [Material("card", (1.0, 1.0, 1.0), image=texel)])
    obj = bm.mesh_to_object(quad, "card")
    smooth = np.empty(2, bool)
    obj.data.polygons.foreach_get("use_smooth", smooth)
    assert not smooth.any()
    from bench.cycles_reference import render_blender_scene

    for o in bpy.context.scene.objects:
        o.hide_render = o.type == "MESH" and o is not obj
    img = render_blender_scene(bpy.context.scene, 32, 32, spp=16)
    coverage = float(img[..., 3].mean())
    colour = img[..., :3].reshape(-1, 3).mean(axis=0) / coverage
    assert coverage == pytest.approx(0.5, abs=0.02)
    np.testing.assert_allclose(colour / ref, [0.8, 0.4, 0.2], rtol=0.03)
    mesh, warnings = _gather(gather, obj)
    assert warnings == []
    np.testing.assert_allclose(mesh.materials[0].image, texel, atol=1e-6)


@pytest.mark.parametrize("fac", [0.5, 0.25])
def test_cut_out_mixed_with_an_opaque_shader_keeps_the_opaque_share(gather, fac):
    """Mix Shader of a Principled cut out by its texture's alpha (half the texels clear) and a
    Translucent BSDF (opaque): Cycles covers (1 - fac) of the cut-out plus all of fac, so the
    gathered alpha is (1 - fac) alpha + fac, as measured in Cycles, not the bare cut-out."""
    obj, nt, p = _facing_quad("cut and opaque")
    texel = np.ones((4, 4, 4), np.float32)
    texel[:, :2, 3] = 0.0
    node = _tex(nt, _image("half clear", texel))
    node.interpolation = "Closest"
    nt.links.new(node.outputs["Color"], p.inputs["Base Color"])
    nt.links.new(node.outputs["Alpha"], p.inputs["Alpha"])
    tr = nt.nodes.new("ShaderNodeBsdfTranslucent")
    nt.links.new(node.outputs["Color"], tr.inputs["Color"])
    out = next(n for n in nt.nodes if n.type == "OUTPUT_MATERIAL")
    _mix_shader(nt, out, p, tr, fac)
    _, coverage = _cycles_colour_and_coverage(obj)
    assert coverage == pytest.approx((1 - fac) * 0.5 + fac, abs=0.03)
    mesh, warnings = _gather(gather, obj)
    m = next(m for m in mesh.materials if m.name == "cut and opaque material")
    assert warnings == []
    assert float(m.image[..., 3].mean()) == pytest.approx(coverage, abs=0.03)


def test_image_is_read_through_the_uv_map_cycles_renders(gather):
    """Two UV maps: Cycles reads an Image Texture (Vector unlinked) through the one active for
    render, not the one active for editing; the gathered UVs are that map's (measured: the
    quad renders the texel the render map points at)."""
    obj, nt, p = _facing_quad("two maps")
    texel = np.zeros((1, 2, 4), np.float32)
    texel[0, 0] = (1.0, 0.0, 0.0, 1.0)  # left half red, right half green
    texel[0, 1] = (0.0, 1.0, 0.0, 1.0)
    node = _tex(nt, _image("red green", texel))
    node.interpolation = "Closest"
    nt.links.new(node.outputs["Color"], p.inputs["Base Color"])
    uvs = obj.data.uv_layers
    left = uvs.new(name="left")
    left.uv.foreach_set("vector", np.full(8, 0.25, np.float32))
    right = uvs.new(name="right")
    right.uv.foreach_set("vector", np.tile([0.75, 0.5], 4).astype(np.float32))
    left.active_render = True
    uvs.active = right
    from bench.cycles_reference import render_blender_scene

    for o in bpy.context.scene.objects:
        o.hide_render = o.type == "MESH" and o is not obj
    bpy.context.view_layer.update()
    img = render_blender_scene(bpy.context.scene, 16, 16, spp=4)
    lit = img[img[..., 3] > 0.5][:, :3].mean(axis=0)
    assert lit[0] > 10 * lit[1]  # Cycles: red, the render map's texel
    mesh, warnings = _gather(gather, obj)
    assert warnings == []
    np.testing.assert_allclose(mesh.uvs, 0.25)


def test_texture_coordinates_other_than_the_uv_map_give_one_note(gather):
    """A Mapping node (tiling) on the Vector of the colour and of the opacity texture: the bake
    reads both through the UV map, and one note says so; a UV Map node gives none."""
    obj = _quads(1, "tiled")
    mat, nt, out = _material("tiled")
    p = _principled(nt, (1, 1, 1))
    colour = _tex(nt, _image("c", np.full((2, 2, 4), 0.5, np.float32)))
    alpha = _tex(nt, _image("a", np.full((2, 2, 4), 1.0, np.float32), non_color=True))
    nt.links.new(colour.outputs["Color"], p.inputs["Base Color"])
    nt.links.new(alpha.outputs["Color"], p.inputs["Alpha"])
    nt.links.new(p.outputs["BSDF"], out.inputs["Surface"])
    uv = nt.nodes.new("ShaderNodeUVMap")
    nt.links.new(uv.outputs["UV"], colour.inputs["Vector"])
    nt.links.new(uv.outputs["UV"], alpha.inputs["Vector"])
    obj.data.materials.append(mat)
    assert _gather(gather, obj)[1] == []
    mapping = nt.nodes.new("ShaderNodeMapping")
    nt.links.new(mapping.outputs["Vector"], colour.inputs["Vector"])
    nt.links.new(mapping.outputs["Vector"], alpha.inputs["Vector"])
    bpy.data.materials["tiled"].name = "tiled 2"  # a fresh read (the cache is by name)
    warnings = _gather(gather, obj)[1]
    assert warnings == ["material 'tiled 2': texture coordinates from ShaderNodeMapping not read, "
                        "using the UV map"], warnings


def test_image_alpha_feeding_the_base_colour_is_a_grey_colour(gather):
    """An Image Texture's Alpha output linked into Base Color: Cycles shades the alpha as a
    grey colour (the surface stays opaque); the gathered texture is that grey, measured against
    Cycles' render of the lit quad."""
    white, _, _ = _facing_quad("white")
    ref, _ = _cycles_colour_and_coverage(white)
    obj, nt, p = _facing_quad("alpha as colour")
    texel = np.full((4, 4, 4), [0.9, 0.2, 0.1, 0.25], np.float32)
    nt.links.new(_tex(nt, _image("quarter", texel)).outputs["Alpha"], p.inputs["Base Color"])
    colour, coverage = _cycles_colour_and_coverage(obj)
    mesh, warnings = _gather(gather, obj)
    m = next(m for m in mesh.materials if m.name == "alpha as colour material")
    assert warnings == []
    assert coverage == pytest.approx(1.0, abs=0.02)
    np.testing.assert_allclose(m.image[..., :3], 0.25, atol=1e-6)
    np.testing.assert_allclose(m.image[..., 3], 1.0)
    assert 0.25 == pytest.approx(colour / ref, rel=0.03)


def _red_green_quad(name, uv_map):
    """A facing quad textured left red / right green (Closest) through a UV Map node naming
    ``uv_map``; its render map points at red, a layer 'right' at green."""
    obj, nt, p = _facing_quad(name)
    texel = np.zeros((1, 2, 4), np.float32)
    texel[0, 0] = (1.0, 0.0, 0.0, 1.0)
    texel[0, 1] = (0.0, 1.0, 0.0, 1.0)
    node = _tex(nt, _image(f"{name} red green", texel))
    node.interpolation = "Closest"
    nt.links.new(node.outputs["Color"], p.inputs["Base Color"])
    uv = nt.nodes.new("ShaderNodeUVMap")
    uv.uv_map = uv_map
    nt.links.new(uv.outputs["UV"], node.inputs["Vector"])
    uvs = obj.data.uv_layers
    uvs["UVMap"].uv.foreach_set("vector", np.full(8, 0.25, np.float32))
    uvs["UVMap"].active_render = True
    right = uvs.new(name="right")
    right.uv.foreach_set("vector", np.tile([0.75, 0.5], 4).astype(np.float32))
    return obj


def _cycles_lit_rgb(obj):
    from bench.cycles_reference import render_blender_scene

    for o in bpy.context.scene.objects:
        o.hide_render = o.type == "MESH" and o is not obj
    bpy.context.view_layer.update()
    img = render_blender_scene(bpy.context.scene, 16, 16, spp=4)
    return img[img[..., 3] > 0.5][:, :3].mean(axis=0)


def test_uv_map_node_naming_a_layer_reads_that_layer(gather):
    """A UV Map node naming a layer other than the render map: Cycles looks the texture up
    through that layer (green here), and so do the gathered UVs."""
    obj = _red_green_quad("named map", "right")
    lit = _cycles_lit_rgb(obj)
    assert lit[1] > 10 * lit[0]  # Cycles: green, the named layer's texel
    mesh, warnings = _gather(gather, obj)
    assert warnings == []
    np.testing.assert_allclose(mesh.uvs, np.broadcast_to([0.75, 0.5], mesh.uvs.shape))


def test_uv_map_node_naming_a_missing_layer_reads_zero_with_one_note(gather):
    """A UV Map node naming a layer the mesh lacks: Cycles reads UV (0, 0) (red here, as the
    render map would also give: the measured texel is checked against the gathered UVs) and
    the gatherer says so once."""
    obj = _red_green_quad("missing map", "nope")
    obj.data.uv_layers["UVMap"].uv.foreach_set("vector", np.tile([0.75, 0.5], 4).astype(np.float32))
    lit = _cycles_lit_rgb(obj)
    assert lit[0] > 10 * lit[1]  # Cycles: red at (0, 0), not the render map's green
    mesh, warnings = _gather(gather, obj)
    np.testing.assert_allclose(mesh.uvs, 0.0)
    assert warnings == ["material 'missing map material': UV map 'nope' not on 'missing map', "
                        "read as (0, 0) as Cycles does"], warnings


@pytest.mark.parametrize("mode", ["CLIP", "EXTEND", "MIRROR"])
def test_image_extension_is_the_materials(gather, mode):
    """An Image Texture's extension is the gathered material's (the lookup reads the image
    outside [0, 1] as it says): no note, inside [0, 1] or leaving it."""
    obj = _quads(1, f"ext {mode}")
    mat, nt, out = _material(f"ext {mode}")
    p = _principled(nt, (1, 1, 1))
    node = _tex(nt, _image(f"ext {mode}", np.full((2, 2, 4), 0.5, np.float32)))
    node.extension = mode
    nt.links.new(node.outputs["Color"], p.inputs["Base Color"])
    nt.links.new(p.outputs["BSDF"], out.inputs["Surface"])
    obj.data.materials.append(mat)
    mesh, warnings = _gather(gather, obj)
    assert warnings == [] and mesh.materials[0].extension == mode
    obj.data.uv_layers[0].uv.foreach_set("vector", np.tile([0, 0, 2, 0, 2, 2, 0, 2], 1).astype(np.float32))
    bpy.data.materials[f"ext {mode}"].name = f"ext {mode} 2"  # a fresh read
    mesh, warnings = _gather(gather, obj)
    assert warnings == [] and mesh.materials[0].extension == mode


@pytest.mark.parametrize("node_type", ["ShaderNodeUVMap", "ShaderNodeTexCoord"])
def test_uv_from_the_instancer_is_noted(gather, node_type):
    """A UV Map node (or Texture Coordinate's UV) with From Instancer: Cycles reads the
    instancer's UV (geom:dupli_uv, (0, 0) on an object that is no instance: red here, where
    the render map points at green), not the mesh's map the bake reads: one note says so."""
    name = f"from instancer {node_type[10:]}"
    obj = _red_green_quad(name, "")
    obj.data.uv_layers["UVMap"].uv.foreach_set("vector", np.tile([0.75, 0.5], 4).astype(np.float32))
    nt = obj.data.materials[0].node_tree
    tex = next(n for n in nt.nodes if n.type == "TEX_IMAGE")
    if node_type == "ShaderNodeUVMap":
        src = next(n for n in nt.nodes if n.type == "UVMAP")
    else:
        src = nt.nodes.new(node_type)
        nt.links.new(src.outputs["UV"], tex.inputs["Vector"])
    src.from_instancer = True
    lit = _cycles_lit_rgb(obj)
    assert lit[0] > 10 * lit[1]  # Cycles: red at the instancer's (0, 0), not the map's green
    warnings = _gather(gather, obj)[1]
    assert warnings == [f"material '{name} material': UV from the instancer not read, "
                        f"using the UV map"], warnings


def test_texture_in_a_group_whose_vector_input_is_unlinked_is_noted(gather):
    """An Image Texture inside a node group, its Vector from the Group Input, the group node's
    Vector socket unlinked: Cycles looks the texture up at that socket's value ((0, 0, 0):
    red here), not through the UV map the bake reads (green): one note says so."""
    obj = _red_green_quad("grouped", "right")
    obj.data.uv_layers["UVMap"].uv.foreach_set("vector", np.tile([0.75, 0.5], 4).astype(np.float32))
    nt = obj.data.materials[0].node_tree
    tex = next(n for n in nt.nodes if n.type == "TEX_IMAGE")
    p = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    g = bpy.data.node_groups.new("grouped texture", "ShaderNodeTree")
    g.interface.new_socket("Vector", in_out="INPUT", socket_type="NodeSocketVector")
    g.interface.new_socket("Color", in_out="OUTPUT", socket_type="NodeSocketColor")
    gi, go = g.nodes.new("NodeGroupInput"), g.nodes.new("NodeGroupOutput")
    inner = g.nodes.new("ShaderNodeTexImage")
    inner.image, inner.interpolation = tex.image, "Closest"
    g.links.new(gi.outputs[0], inner.inputs["Vector"])
    g.links.new(inner.outputs["Color"], go.inputs[0])
    group = nt.nodes.new("ShaderNodeGroup")
    group.node_tree = g
    nt.nodes.remove(tex)
    nt.links.new(group.outputs[0], p.inputs["Base Color"])
    lit = _cycles_lit_rgb(obj)
    assert lit[0] > 10 * lit[1]  # Cycles: red at the socket's (0, 0), not the map's green
    warnings = _gather(gather, obj)[1]
    assert warnings == ["material 'grouped material': texture coordinates from the unlinked "
                        "Vector of node group 'Group' not read, using the UV map"], warnings


@pytest.mark.parametrize("data_type, domain", [("FLOAT_VECTOR", "POINT"), ("FLOAT_VECTOR", "CORNER"),
                                               ("FLOAT2", "POINT"), ("FLOAT_VECTOR", "FACE")])
def test_uv_map_node_naming_a_vector_attribute_reads_it(gather, data_type, domain):
    """A UV Map node naming a generic vector attribute (not a UV map): Cycles looks any
    attribute up by that name and reads it as the UV (green here), so the gathered UVs are
    the attribute's first two components, without the "missing map" note."""
    obj = _red_green_quad(f"attr {data_type} {domain}", "vec")
    a = obj.data.attributes.new("vec", data_type, domain)
    width = 3 if data_type == "FLOAT_VECTOR" else 2
    a.data.foreach_set("vector", np.tile([0.75, 0.5, 0.0][:width], len(a.data)).astype(np.float32))
    lit = _cycles_lit_rgb(obj)
    assert lit[1] > 10 * lit[0]  # Cycles: green, the attribute's (0.75, 0.5)
    mesh, warnings = _gather(gather, obj)
    assert warnings == []
    np.testing.assert_allclose(mesh.uvs, np.broadcast_to([0.75, 0.5], mesh.uvs.shape))


def test_uv_map_node_naming_another_attribute_is_noted(gather):
    """A UV Map node naming an attribute that is no vector (a float here): not read, (0, 0),
    one note naming it."""
    obj = _red_green_quad("float attr", "f")
    obj.data.attributes.new("f", "FLOAT", "POINT")
    mesh, warnings = _gather(gather, obj)
    np.testing.assert_allclose(mesh.uvs, 0.0)
    assert warnings == ["material 'float attr material': UV map 'f' is a point FLOAT attribute, "
                        "not read, (0, 0)"], warnings


@pytest.mark.parametrize("mode", ["REPEAT", "EXTEND", "CLIP", "MIRROR"])
def test_image_extension_bakes_as_cycles_renders_it(gather, mode):
    """The red | green texture read at UV (1.3, 0.5), outside the image: Cycles renders red
    (Repeat: 0.3), green (Extend: the right border; Mirror: 0.7) or black (Clip); the
    gathered material's baked tint is the same colour."""
    from core.clip import clip_mesh
    from core.surfels import surfels_from

    obj = _red_green_quad(f"ext cycles {mode}", "")
    obj.data.uv_layers["UVMap"].uv.foreach_set("vector", np.tile([1.3, 0.5], 4).astype(np.float32))
    next(n for n in obj.data.materials[0].node_tree.nodes if n.type == "TEX_IMAGE").extension = mode
    lit = _cycles_lit_rgb(obj)
    mesh, warnings = _gather(gather, obj)
    assert warnings == []
    sub = clip_mesh(mesh, Grid.from_bounds(*mesh.bounds(), 2), with_vertices=False, with_centroids=True)
    tint = surfels_from(sub, mesh).tint.mean(axis=0)
    if mode == "CLIP":
        assert lit.max() < 0.02 and tint.max() < 0.02, (lit, tint)
    else:
        assert lit.max() > 0.05
        want = 0 if mode == "REPEAT" else 1  # red or green
        assert lit[want] > 10 * lit[1 - want], lit  # (Cycles' Closest texel)
        assert tint[want] > 0.85 and tint[1 - want] < 0.15, tint  # (the bake's bilinear)


def test_image_extension_through_a_named_uv_map_is_read(gather):
    """The extension is read whichever UV map the texture is looked up through (a named
    layer leaving [0, 1], the render map inside it): no note."""
    obj = _red_green_quad("ext named", "right")
    obj.data.uv_layers["right"].uv.foreach_set("vector", np.tile([1.5, 0.5], 4).astype(np.float32))
    next(n for n in obj.data.materials[0].node_tree.nodes if n.type == "TEX_IMAGE").extension = "EXTEND"
    mesh, warnings = _gather(gather, obj)
    np.testing.assert_allclose(mesh.uvs, np.broadcast_to([1.5, 0.5], mesh.uvs.shape))
    assert warnings == [] and mesh.materials[0].extension == "EXTEND", warnings
