"""Build Blender objects and materials from a core ``Mesh`` (bpy side, imports nothing from core).

The mesh is duck-typed: anything with ``vertices`` (V, 3), ``faces`` (F, 3), ``material``
(F,), ``uvs`` (F, 3, 2) or None, and ``materials`` (objects with ``name``, ``kd``, ``ks``,
``n``, ``kd_back``, ``image``, optionally ``two_sided``) will do.

Phong -> Principled BSDF mapping (and back, for the gatherer):

* Base Color = ``kd`` (times the ``image`` texture through the UV map when there is one).
  A two-sided material whose ``kd_back`` differs mixes ``kd`` and ``kd_back`` with the
  Geometry node's *Backfacing* output as factor.
* Roughness = sqrt(2 / (n + 2)); inverse n = 2 / roughness**2 - 2 (the Beckmann/Phong
  equivalence of Walter et al. 2007: n=1 -> 0.816, n=20 -> 0.302, n=2000 -> 0.032).
* Specular IOR Level = clamp(ks / 0.08, 0, 1); inverse ks = 0.08 * level. With the default
  IOR 1.5 Principled's normal-incidence reflectance is F0 = 0.08 * level, so F0 = ks for
  ks <= 0.08 (ks = 0 gives no specular lobe; ks above 0.08 saturates at level 1).
* Images (linear float RGBA, straight alpha, top row first) become packed float images in
  'Linear Rec.709', stored premultiplied as Blender holds float images (alpha mode
  Premultiplied); image alpha drives Principled Alpha, so Cycles' Image Texture node gives
  the straight colour back (it divides the alpha out when its Alpha output is linked).
* Faces are flat-shaded (geometric normals, as the references and the bake use): faces
  built in bulk would otherwise be smooth, interpolating normals across shared vertices.
"""
from __future__ import annotations

import math

import bpy
import numpy as np

#: Principled F0 at Specular IOR Level 1 with IOR 1.5.
F0_AT_LEVEL_1 = 0.08
LINEAR_COLORSPACE = "Linear Rec.709"


def roughness_from_n(n: float) -> float:
    return math.sqrt(2.0 / (max(float(n), 0.0) + 2.0))


def n_from_roughness(r: float) -> float:
    r = max(float(r), 1e-3)
    return max(2.0 / (r * r) - 2.0, 0.0)


def level_from_ks(ks: float) -> float:
    return min(max(float(ks) / F0_AT_LEVEL_1, 0.0), 1.0)


def ks_from_level(level: float) -> float:
    return F0_AT_LEVEL_1 * float(level)


def image_to_blender(pixels: np.ndarray, name: str) -> "bpy.types.Image":
    """A packed float image from (H, W, 4) (or (H, W, 3)) linear straight RGBA, top row
    first, held premultiplied (Blender's float convention: straight pixels in a float buffer
    render 1 / alpha too bright where Cycles divides the alpha out)."""
    px = np.array(pixels, dtype=np.float32)  # a copy: premultiplied below
    if px.ndim != 3 or px.shape[2] not in (3, 4):
        raise ValueError(f"image {name!r} must be (H, W, 3|4), got {px.shape}")
    if px.shape[2] == 3:
        px = np.concatenate([px, np.ones(px.shape[:2] + (1,), np.float32)], axis=2)
    px[..., :3] *= px[..., 3:4]
    h, w = px.shape[:2]
    img = bpy.data.images.new(name, width=w, height=h, alpha=True, float_buffer=True)
    img.colorspace_settings.name = LINEAR_COLORSPACE  # before the pixels: it reloads a generated buffer
    img.alpha_mode = "PREMUL"
    img.pixels.foreach_set(np.ascontiguousarray(px[::-1]).ravel())  # Blender: bottom row first
    img.pack()
    return img


def _socket(sockets, name: str, kind: str | None = None):
    for s in sockets:
        if s.name == name and (kind is None or s.type == kind) and s.enabled:
            return s
    for s in sockets:
        if s.name == name and (kind is None or s.type == kind):
            return s
    raise KeyError(name)


def _mix_rgb(nodes, blend: str, location):
    node = nodes.new("ShaderNodeMix")
    node.data_type = "RGBA"
    node.blend_type = blend
    node.location = location
    return node, _socket(node.inputs, "A", "RGBA"), _socket(node.inputs, "B", "RGBA"), \
        _socket(node.outputs, "Result", "RGBA")


def material_to_blender(mat, name: str | None = None) -> "bpy.types.Material":
    """One Principled BSDF material from a Phong material (see the module docstring)."""
    bm = bpy.data.materials.new(name or str(mat.name))
    if bm.node_tree is None:  # Blender < 5.0: materials start without nodes
        bm.use_nodes = True
    nt = bm.node_tree
    nodes, links = nt.nodes, nt.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    out.location = (400, 0)
    bsdf = nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.location = (100, 0)
    links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])

    kd = tuple(float(c) for c in mat.kd)[:3]
    kd_back = getattr(mat, "kd_back", None)
    two_sided = getattr(mat, "two_sided", True)
    bsdf.inputs["Base Color"].default_value = (*kd, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness_from_n(mat.n)
    bsdf.inputs["Specular IOR Level"].default_value = level_from_ks(mat.ks)
    bm.diffuse_color = (*kd, 1.0)
    bm.roughness = roughness_from_n(mat.n)

    image = getattr(mat, "image", None)
    tex_color = None
    if image is not None:
        tex = nodes.new("ShaderNodeTexImage")
        tex.location = (-600, 200)
        tex.image = image_to_blender(image, f"{bm.name}_kd")
        tex.interpolation = "Linear"
        tex_color = tex.outputs["Color"]
        if np.asarray(image).shape[-1] == 4 and float(np.min(np.asarray(image)[..., 3])) < 1.0:
            links.new(tex.outputs["Alpha"], bsdf.inputs["Alpha"])

    def coloured(rgb, y):
        """A socket giving rgb (times the texture if any), or None for a plain constant."""
        if tex_color is None:
            return None
        node, a, b, res = _mix_rgb(nodes, "MULTIPLY", (-300, y))
        _socket(node.inputs, "Factor", "VALUE").default_value = 1.0
        links.new(tex_color, a)
        b.default_value = (*rgb, 1.0)
        return res

    front = coloured(kd, 200)
    if two_sided and kd_back is not None and tuple(kd_back)[:3] != kd:
        kb = tuple(float(c) for c in kd_back)[:3]
        back = coloured(kb, -50)
        links.new(backfacing_mix(nodes, links, kd, front, kb, back), bsdf.inputs["Base Color"])
    elif front is not None:
        links.new(front, bsdf.inputs["Base Color"])
    if not two_sided:
        bm.use_backface_culling = True
    return bm


def mesh_to_object(mesh, name: str, collection=None) -> "bpy.types.Object":
    """A new Blender mesh object holding ``mesh`` (triangles), linked to ``collection``.

    ``collection`` defaults to the active scene's collection. Geometry goes in through
    ``foreach_set`` in bulk; every material of ``mesh.materials`` becomes one Principled
    material slot in order, faces keep their ``material`` index, UVs go to layer 'UVMap'.
    """
    verts = np.ascontiguousarray(mesh.vertices, dtype=np.float32)
    faces = np.ascontiguousarray(mesh.faces, dtype=np.int32)
    nf = len(faces)
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(verts))
    me.vertices.foreach_set("co", verts.ravel())
    me.loops.add(3 * nf)
    me.loops.foreach_set("vertex_index", faces.ravel())
    me.polygons.add(nf)
    me.polygons.foreach_set("loop_start", np.arange(0, 3 * nf, 3, dtype=np.int32))
    mat_index = getattr(mesh, "material", None)
    if mat_index is not None and nf:
        me.polygons.foreach_set("material_index", np.ascontiguousarray(mat_index, dtype=np.int32))
    uvs = getattr(mesh, "uvs", None)
    if uvs is not None:
        layer = me.uv_layers.new(name="UVMap")
        layer.uv.foreach_set("vector", np.ascontiguousarray(uvs, dtype=np.float32).ravel())
    me.polygons.foreach_set("use_smooth", np.zeros(nf, dtype=bool))  # flat: geometric normals
    # no me.validate(): it deletes duplicate polygons, and real assets model two-sided
    # leaves as back-to-back copies (same corners, reversed) that must survive
    me.update(calc_edges=True)
    for i, m in enumerate(mesh.materials):
        me.materials.append(material_to_blender(m, str(getattr(m, "name", f"material_{i}"))))
    obj = bpy.data.objects.new(name, me)
    if collection is None:
        collection = bpy.context.scene.collection
    collection.objects.link(obj)
    return obj


def backfacing_mix(nodes, links, kd, front, kb, back):
    """A Mix node choosing ``front`` (or the constant ``kd``) on front faces and ``back`` (or
    ``kb``) on back faces, driven by Geometry > Backfacing; returns its colour output."""
    geo = nodes.new("ShaderNodeNewGeometry")
    geo.location = (-300, -300)
    node, a, b, res = _mix_rgb(nodes, "MIX", (-100, 0))
    node.label = "front / back (Backfacing)"
    links.new(geo.outputs["Backfacing"], _socket(node.inputs, "Factor", "VALUE"))
    for colour, socket, constant in ((front, a, kd), (back, b, kb)):
        if colour is None:
            socket.default_value = (*constant, 1.0)
        else:
            links.new(colour, socket)
    return res
