"""Ground truth: render a core Mesh with Cycles (bpy, CPU) from a scene.json camera and lights.

``render_polygons(mesh, scene_dict, spp=256, seed=0)`` -> (H, W, 4) float32, linear,
premultiplied RGBA, top row first -- the same layout as ``core.render.render``.

The Cycles setup follows the method's ground-truth note (docs/method.md#58-the-ground-truth):

* Materials: Diffuse BSDF only (colour = ``kd``, times the image through UV 'UVMap' when the
  material has one, image alpha mixes with a Transparent BSDF -- the image goes to Blender
  premultiplied, as Blender holds float images; two-sided materials with a
  paler ``kd_back`` pick the colour with Geometry.Backfacing). Specular terms are dropped:
  compare against textures baked from :func:`diffuse_only` copies of the mesh.
* Direct light only: ``max_bounces = 0`` (and every per-type bounce limit 0). With zero
  bounces Cycles still evaluates next-event estimation at the first hit, which is exactly
  direct lighting; transparent bounces stay allowed (``transparent_max_bounces``) so image
  alpha cut-outs let light and camera rays through.
* Geometry: flat-shaded (geometric normals; faces built in bulk would otherwise be
  smooth). Faces lying exactly on an earlier face (back-to-back twins of real assets) are
  dropped (:func:`merge_twin_faces`): Cycles would shadow each copy by its twin.
* World: the scene's ``world`` colour (default black) as a uniform Background.
* Film: transparent (alpha = coverage); pixel filter a 1-px box (the pixel's area average,
  centred where the ray marcher's centre ray goes) or, with ``pixel_filter='point'``, a
  Gaussian of width 0.01 px (every sample through the pixel centre); no denoising, no
  adaptive sampling, no light tree (exact point/sun sampling), no clamping.
* Colour: view transform 'Standard', look None, exposure 0, gamma 1; the render goes to a
  32-bit OpenEXR (linear, RGBA) in a temp dir which we read back with OpenImageIO bundled
  with bpy.

Camera: ``sensor_fit='VERTICAL'`` for both types: perspective ``angle_y = fov_y_deg``;
orthographic ``ortho_scale`` = the image height in world units (core.scene's convention).

Lights: sun with its local -Z axis along ``-direction`` (``direction`` points toward the
sun), ``angle = 0`` (sharp), ``strength`` = irradiance [W/m^2] on a surface facing it. Point
light with ``energy = power`` [W], ``shadow_soft_size = 0``. The measured radiometric
constants are in docs/fidelity.md#conventions-measured-in-cycles and checked by
tests/test_fidelity.py.
"""
from __future__ import annotations

import math
import os
import tempfile
import time

import numpy as np

_bpy = None


def _import_bpy():
    global _bpy
    if _bpy is None:
        import bpy  # noqa: F401

        _bpy = bpy
    return _bpy


def addon_module(name: str):
    """``aniso3dtex.aniso3dtex_addon.<name>`` (bench/extension.py: the repo root loaded as the
    package ``aniso3dtex``, as Blender loads the extension, its core the top-level one)."""
    from bench.extension import addon_module as load

    return load(name)


def _blender_mesh_module():
    """aniso3dtex_addon.blender_mesh, imported as a plain module (it imports nothing relative)."""
    import importlib.util
    import sys

    name = "_a3t_blender_mesh"
    if name in sys.modules:
        return sys.modules[name]
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                        "aniso3dtex_addon", "blender_mesh.py")
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


# -- materials ----------------------------------------------------------------------------

def diffuse_only(mesh):
    """A shallow copy of ``mesh`` whose materials have ks = 0 (what the Cycles side renders)."""
    import copy
    import dataclasses

    out = copy.copy(mesh)
    out.materials = [dataclasses.replace(m, ks=0.0) for m in mesh.materials]
    return out


def _diffuse_material(mat, name):
    """A Diffuse BSDF material (colour through image/UVs, front/back via Backfacing)."""
    bpy = _import_bpy()
    bm_mod = _blender_mesh_module()
    bm = bpy.data.materials.new(name)
    if bm.node_tree is None:
        bm.use_nodes = True
    nt = bm.node_tree
    nodes, links = nt.nodes, nt.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    bsdf = nodes.new("ShaderNodeBsdfDiffuse")
    bsdf.inputs["Roughness"].default_value = 0.0  # Lambert
    kd = tuple(float(c) for c in mat.kd)[:3]
    kd_back = getattr(mat, "kd_back", None)
    two_sided = bool(getattr(mat, "two_sided", True))
    image = getattr(mat, "image", None)
    tex = None
    if image is not None:
        tex = nodes.new("ShaderNodeTexImage")
        tex.image = bm_mod.image_to_blender(image, f"{name}_kd")  # held premultiplied
        tex.interpolation = "Linear"
        uv = nodes.new("ShaderNodeUVMap")
        uv.uv_map = "UVMap"
        links.new(uv.outputs["UV"], tex.inputs["Vector"])

    def coloured(rgb):
        if tex is None:
            return None
        node, a, b, res = bm_mod._mix_rgb(nodes, "MULTIPLY", (0, 0))
        bm_mod._socket(node.inputs, "Factor", "VALUE").default_value = 1.0
        links.new(tex.outputs["Color"], a)
        b.default_value = (*rgb, 1.0)
        return res

    bsdf.inputs["Color"].default_value = (*kd, 1.0)
    front = coloured(kd)
    if two_sided and kd_back is not None and tuple(kd_back)[:3] != kd:
        kb = tuple(float(c) for c in kd_back)[:3]
        back = coloured(kb)
        links.new(bm_mod.backfacing_mix(nodes, links, kd, front, kb, back), bsdf.inputs["Color"])
    elif front is not None:
        links.new(front, bsdf.inputs["Color"])

    shader = bsdf.outputs["BSDF"]
    has_alpha = image is not None and np.asarray(image).shape[-1] == 4 and \
        float(np.min(np.asarray(image)[..., 3])) < 1.0
    if has_alpha:
        mix = nodes.new("ShaderNodeMixShader")
        transp = nodes.new("ShaderNodeBsdfTransparent")
        links.new(tex.outputs["Alpha"], mix.inputs["Fac"])
        links.new(transp.outputs["BSDF"], mix.inputs[1])
        links.new(bsdf.outputs["BSDF"], mix.inputs[2])
        shader = mix.outputs["Shader"]
    if not two_sided:
        # one-sided: the back face shows nothing (a Transparent BSDF when Backfacing), the way
        # the textures register one-sided surfaces at +N only
        geo = nodes.new("ShaderNodeNewGeometry")
        mix = nodes.new("ShaderNodeMixShader")
        transp = nodes.new("ShaderNodeBsdfTransparent")
        links.new(geo.outputs["Backfacing"], mix.inputs["Fac"])
        links.new(shader, mix.inputs[1])
        links.new(transp.outputs["BSDF"], mix.inputs[2])
        shader = mix.outputs["Shader"]
        bm.use_backface_culling = True
    links.new(shader, out.inputs["Surface"])
    return bm


def _replace_materials(obj, mesh):
    """Swap each slot's Principled material for a Diffuse one, in place: ``materials.clear()``
    would also reset every polygon's material index to 0."""
    me = obj.data
    for i, m in enumerate(mesh.materials):
        me.materials[i] = _diffuse_material(m, f"diffuse_{i}_{getattr(m, 'name', '')}")


# -- coincident twin faces ----------------------------------------------------------------

# -- scene --------------------------------------------------------------------------------

def _look_rotation(location, look_at, up):
    """Rotation matrix (3x3) of a Blender camera at ``location`` looking at ``look_at``:
    local -Z toward the target, local +Y as close to ``up`` as possible."""
    f = np.asarray(look_at, float) - np.asarray(location, float)
    f /= np.linalg.norm(f)
    up = np.asarray(up, float)
    x = np.cross(f, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(f, [1.0, 0.0, 0.0] if abs(f[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    return np.stack([x, y, -f], axis=1)  # columns: local X, Y, Z in world


def _set_matrix(obj, rot3, location):
    from mathutils import Matrix

    m = Matrix.Identity(4)
    for i in range(3):
        for j in range(3):
            m[i][j] = float(rot3[i, j])
        m[i][3] = float(location[i])
    obj.matrix_world = m


def _reset():
    bpy = _import_bpy()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def _setup_render(scene, W, H, spp, seed):
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device = "CPU"
    c.samples = int(spp)
    c.seed = int(seed)
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.max_bounces = 0
    c.diffuse_bounces = 0
    c.glossy_bounces = 0
    c.transmission_bounces = 0
    c.volume_bounces = 0
    c.transparent_max_bounces = 64
    c.caustics_reflective = False
    c.caustics_refractive = False
    c.sample_clamp_direct = 0.0
    c.sample_clamp_indirect = 0.0
    c.pixel_filter_type = "BOX"
    c.filter_width = 1.0
    for attr, value in (("use_light_tree", False), ("blur_glossy", 0.0),
                        ("use_auto_tile", False)):
        if hasattr(c, attr):
            setattr(c, attr, value)
    scene.render.resolution_x = int(W)
    scene.render.resolution_y = int(H)
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    scene.render.film_transparent = True
    scene.render.use_compositing = False
    scene.render.use_sequencer = False
    scene.render.threads_mode = "AUTO"
    vs = scene.view_settings
    vs.view_transform = "Standard"
    vs.look = "None"
    vs.exposure = 0.0
    vs.gamma = 1.0
    scene.display_settings.display_device = "sRGB"
    s = scene.render.image_settings
    s.file_format = "OPEN_EXR"
    s.color_mode = "RGBA"
    s.color_depth = "32"
    s.exr_codec = "ZIP"


def _add_camera(scene, cam_d):
    bpy = _import_bpy()
    W, H = (int(v) for v in cam_d.get("resolution", (256, 256)))
    cam = bpy.data.cameras.new("camera")
    kind = cam_d.get("type", "perspective")
    cam.sensor_fit = "VERTICAL"
    cam.clip_start = float(cam_d.get("clip_start", 1e-3))
    cam.clip_end = float(cam_d.get("clip_end", 1e4))
    if kind == "perspective":
        cam.type = "PERSP"
        cam.angle_y = math.radians(float(cam_d["fov_y_deg"]))
    elif kind == "orthographic":
        cam.type = "ORTHO"
        cam.ortho_scale = _ortho_blender_scale(cam_d, W, H)
    else:
        raise ValueError(f"unknown camera type {kind!r}")
    obj = bpy.data.objects.new("camera", cam)
    scene.collection.objects.link(obj)
    loc = np.asarray(cam_d["location"], float)
    _set_matrix(obj, _look_rotation(loc, cam_d["look_at"], cam_d.get("up", (0, 0, 1))), loc)
    scene.camera = obj
    return W, H


def _ortho_blender_scale(cam_d, W, H):
    """scene.json's ``ortho_scale`` is the image *height* in world units (core.scene); with
    sensor_fit 'VERTICAL' Blender's ortho_scale is the vertical extent too."""
    return float(cam_d["ortho_scale"])


def _add_lights(scene, lights):
    bpy = _import_bpy()
    for i, ld in enumerate(lights):
        kind = ld.get("type", "sun")
        color = tuple(float(c) for c in ld.get("color", (1.0, 1.0, 1.0)))[:3]
        if kind == "sun":
            light = bpy.data.lights.new(f"sun{i}", "SUN")
            light.energy = float(ld.get("strength", 1.0))
            light.angle = 0.0
            d = np.asarray(ld["direction"], float)
            d /= np.linalg.norm(d)
            # local -Z must point along -d (the light travels away from the sun): local Z = d
            z = d
            helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
            x = np.cross(helper, z)
            x /= np.linalg.norm(x)
            y = np.cross(z, x)
            rot = np.stack([x, y, z], axis=1)
            loc = d * 10.0
        elif kind == "point":
            light = bpy.data.lights.new(f"point{i}", "POINT")
            light.energy = float(ld.get("power", 1.0))
            light.shadow_soft_size = 0.0
            rot = np.eye(3)
            loc = np.asarray(ld["location"], float)
        else:
            raise ValueError(f"unknown light type {kind!r}")
        light.color = color
        if hasattr(light, "use_shadow"):
            light.use_shadow = True
        if hasattr(light, "cycles"):
            for attr, value in (("max_bounces", 0), ("cast_shadow", True),
                                ("use_multiple_importance_sampling", False)):
                if hasattr(light.cycles, attr):
                    try:
                        setattr(light.cycles, attr, value)
                    except (AttributeError, TypeError):
                        pass
        obj = bpy.data.objects.new(light.name, light)
        scene.collection.objects.link(obj)
        _set_matrix(obj, rot, loc)


def _add_world(scene, rgb):
    bpy = _import_bpy()
    world = bpy.data.worlds.new("world")
    if world.node_tree is None:
        world.use_nodes = True
    nt = world.node_tree
    nt.nodes.clear()
    bg = nt.nodes.new("ShaderNodeBackground")
    out = nt.nodes.new("ShaderNodeOutputWorld")
    rgb = tuple(float(c) for c in (rgb if rgb is not None else (0.0, 0.0, 0.0)))[:3]
    bg.inputs["Color"].default_value = (*rgb, 1.0)
    bg.inputs["Strength"].default_value = 1.0 if any(rgb) else 0.0
    nt.links.new(bg.outputs["Background"], out.inputs["Surface"])
    scene.world = world


def _read_exr(path, W, H):
    bpy = _import_bpy()
    bpy.utils.expose_bundled_modules()
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise RuntimeError(f"cannot open {path}: {oiio.geterror()}")
    spec = inp.spec()
    px = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
    names = list(spec.channelnames)
    inp.close()
    px = np.asarray(px, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    order = [names.index(c) for c in ("R", "G", "B", "A")]
    return np.ascontiguousarray(px[..., order])  # OIIO: top row first


class _quiet:
    """Silence Cycles' progress lines (written to fd 1 by C code) while rendering."""

    def __init__(self, on=True):
        self.on = on

    def __enter__(self):
        if self.on:
            import sys

            sys.stdout.flush()
            self.saved = os.dup(1)
            self.null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(self.null, 1)
        return self

    def __exit__(self, *exc):
        if self.on:
            os.dup2(self.saved, 1)
            os.close(self.saved)
            os.close(self.null)
        return False


def render_polygons(mesh, scene_dict, spp: int = 256, seed: int = 0, stats: dict | None = None,
                    threads: int | None = None, pixel_filter: str = "box",
                    quiet: bool = True, merge_twins: bool = True) -> np.ndarray:
    """Render ``mesh`` (core Mesh) in Cycles; (H, W, 4) float32 linear premultiplied RGBA.

    Resets bpy to an empty factory scene first (the caller's bpy data is discarded).
    ``stats`` (a dict) receives 'seconds' (Cycles render time, without scene building).
    ``pixel_filter``: 'box' (default; width 1 px: the pixel's area average, centred on the
    pixel centre the ray marcher shoots through) or 'point' (Gaussian of width 0.01 px: every
    sample through the pixel centre, aliased exactly like one centre ray).
    ``merge_twins`` (default on): drop faces lying exactly on an earlier face
    (``Mesh.merge_twin_faces(all_twins=True)``). Real assets model two-sided leaves as
    back-to-back copies, and Cycles excludes only the hit primitive from a shadow ray, so the
    twin at distance ~0 shadows the point (a textured quad with a reversed twin renders at
    0.1% of E cos/pi). The materials here render both sides, so one copy is enough; ``stats``
    then also gets 'twin_faces_dropped'.
    """
    scene = _reset()
    W, H = _add_camera(scene, scene_dict["camera"])
    _setup_render(scene, W, H, spp, seed)
    if pixel_filter == "point":
        scene.cycles.pixel_filter_type = "GAUSSIAN"
        scene.cycles.filter_width = 0.01
    elif pixel_filter != "box":
        raise ValueError(f"pixel_filter must be 'box' or 'point', got {pixel_filter!r}")
    if threads:
        scene.render.threads_mode = "FIXED"
        scene.render.threads = int(threads)
    _add_lights(scene, scene_dict.get("lights", []))
    _add_world(scene, scene_dict.get("world"))
    bm_mod = _blender_mesh_module()
    if merge_twins:
        mesh, dropped = mesh.merge_twin_faces(all_twins=True)
        if stats is not None:
            stats["twin_faces_dropped"] = dropped
    obj = bm_mod.mesh_to_object(mesh, "polygons", collection=scene.collection)  # flat-shaded
    _replace_materials(obj, mesh)
    with tempfile.TemporaryDirectory(prefix="a3t_cycles_") as tmp:
        path = os.path.join(tmp, "render.exr")
        scene.render.filepath = path
        t0 = time.perf_counter()
        with _quiet(quiet):
            _import_bpy().ops.render.render(write_still=True)
        t1 = time.perf_counter()
        img = _read_exr(path, W, H)
    if stats is not None:
        stats["seconds"] = t1 - t0
    if img.shape[:2] != (H, W):
        raise RuntimeError(f"Cycles wrote {img.shape[:2]}, expected {(H, W)}")
    return img


def render_blender_scene(scene, W: int, H: int, spp: int = 16, seed: int = 0,
                         quiet: bool = True) -> np.ndarray:
    """Render the bpy ``scene`` as it is -- its own objects, instances and materials, camera
    and lights -- with this module's Cycles conventions (:func:`_setup_render`: direct light
    only, transparent film, box filter, Standard view); (H, W, 4) float32 linear premultiplied
    RGBA, top row first. The scene's render settings are changed."""
    _setup_render(scene, W, H, spp, seed)
    with tempfile.TemporaryDirectory(prefix="a3t_cycles_") as tmp:
        path = os.path.join(tmp, "render.exr")
        scene.render.filepath = path
        with _quiet(quiet):
            _import_bpy().ops.render.render(write_still=True, scene=scene.name)
        return _read_exr(path, W, H)
