"""Selected Blender objects -> the core's ``Mesh``, in bulk (bpy side).

Geometry: each object is evaluated (modifiers applied) with
``obj.evaluated_get(depsgraph).to_mesh()`` and released with ``to_mesh_clear()``. Triangles
come from ``calc_loop_triangles()``; vertex positions, triangle corners, loop indices,
material indices and UVs are read with ``foreach_get`` into NumPy arrays, and the object's
``matrix_world`` is applied in NumPy (no per-vertex Python loop anywhere). A mirrored object
(negative determinant) gets its triangle winding reversed so normals stay outward. The
objects are joined with ``Mesh.concatenate``.

Materials (one core ``Material`` per material slot; an empty slot or no slot at all gives a
neutral grey 0.8) invert the mapping of :mod:`.blender_mesh`:

* Principled BSDF (the one linked to the active Material Output's Surface, else the first in
  the tree): Base Color -> ``kd``; Specular IOR Level ``l`` -> ``ks = 0.08 * l``; Roughness
  ``r`` -> Phong ``n = 2 / r**2 - 2`` (Walter et al. 2007; r = 1 gives n = 0).
* Diffuse BSDF: Color -> ``kd``, ``ks = 0``.
* A colour socket may be fed by an Image Texture node (its pixels become ``image``), a Mix
  node (MULTIPLY of a colour and a texture -> ``kd`` times ``image``; MIX with a constant
  factor -> the blended colour), an RGB node, or a Mix whose Factor is the Geometry node's
  *Backfacing* output: A -> ``kd`` (front), B -> ``kd_back``. Anything else falls back to the
  socket's own value and adds a warning.
* Image pixels are read with ``image.pixels.foreach_get`` into (H, W, 4) float32, flipped to
  top row first. Float images hold linear values already; byte images hold the file's
  encoded values, so an sRGB-encoded byte image is decoded with the sRGB curve (other
  non-linear colour spaces are approximated as sRGB, with a warning); 'Non-Color' and linear
  spaces are taken as they are. Image alpha counts (as coverage) only when the texture's
  Alpha output is linked to the BSDF's Alpha, as in Blender's render; otherwise it is set
  to 1.
* ``two_sided`` is the caller's setting (Blender renders faces two-sided), and off for a
  material with Backface Culling on.
"""
from __future__ import annotations

import numpy as np

from ..core.colorspace import srgb_to_linear
from ..core.errors import InputError
from ..core.mesh import Material, Mesh
from .blender_mesh import ks_from_level, n_from_roughness

NEUTRAL = (0.8, 0.8, 0.8)
LINEAR_SPACES = ("Non-Color", "Raw", "Linear", "Linear Rec.709", "Linear Rec.2020",
                 "Linear CIE-XYZ E", "Linear CIE-XYZ D65", "Linear FilmLight E-Gamut",
                 "ACES2065-1", "ACEScg", "Generic Data", "Linear DCI-P3 D65")
SRGB_SPACES = ("sRGB", "sRGB 2.2", "Rec.1886", "Display P3")


def mesh_objects(objects) -> list:
    """The mesh objects among ``objects``, in a stable (name) order."""
    return sorted((o for o in objects if o is not None and o.type == "MESH"), key=lambda o: o.name)


def has_faces(obj) -> bool:
    return obj is not None and obj.type == "MESH" and len(obj.data.polygons) > 0


def gather(objects, depsgraph, two_sided: bool = True) -> tuple:
    """``(Mesh, warnings)`` of the mesh objects in ``objects``, joined, in world space.

    Raises InputError when there is no mesh object or none of them has a face.
    """
    objs = mesh_objects(objects)
    if not objs:
        raise InputError("no mesh object selected: select the meshes to bake")
    warnings: list = []
    cache: dict = {}
    meshes, empty = [], []
    for obj in objs:
        m = gather_object(obj, depsgraph, two_sided, cache, warnings)
        if m is None:
            empty.append(obj.name)
        else:
            meshes.append(m)
    if not meshes:
        raise InputError(f"the selected mesh objects have no faces: {', '.join(empty)}")
    if empty:
        warnings.append(f"skipped objects without faces: {', '.join(empty)}")
    return Mesh.concatenate(meshes), warnings


def gather_object(obj, depsgraph, two_sided=True, cache=None, warnings=None):
    """One evaluated object as a world-space ``Mesh``; None when it has no faces."""
    cache = {} if cache is None else cache
    warnings = [] if warnings is None else warnings
    ev = obj.evaluated_get(depsgraph)
    me = ev.to_mesh()
    try:
        if me is None:
            return None
        me.calc_loop_triangles()
        nt = len(me.loop_triangles)
        if nt == 0:
            return None
        nv = len(me.vertices)
        co = np.empty(nv * 3, dtype=np.float32)
        me.vertices.foreach_get("co", co)
        tris = np.empty(nt * 3, dtype=np.int32)
        me.loop_triangles.foreach_get("vertices", tris)
        loops = np.empty(nt * 3, dtype=np.int32)
        me.loop_triangles.foreach_get("loops", loops)
        mat_index = np.empty(nt, dtype=np.int32)
        me.loop_triangles.foreach_get("material_index", mat_index)
        uvs = None
        layer = me.uv_layers.active
        if layer is not None and len(me.loops):
            uv = np.empty(len(me.loops) * 2, dtype=np.float32)
            layer.uv.foreach_get("vector", uv)
            uvs = uv.reshape(-1, 2)[loops].reshape(nt, 3, 2)
        mw = np.array(ev.matrix_world, dtype=np.float64)  # (4, 4), row-major like mathutils
        verts = co.reshape(-1, 3).astype(np.float64) @ mw[:3, :3].T + mw[:3, 3]
        faces = tris.reshape(nt, 3)
        if np.linalg.det(mw[:3, :3]) < 0:  # mirrored: keep normals pointing the same way
            faces = faces[:, ::-1]
            if uvs is not None:
                uvs = uvs[:, ::-1]
        materials = [material_from_blender(slot.material, two_sided, cache, warnings)
                     for slot in ev.material_slots] or [Material("default", NEUTRAL, two_sided=two_sided)]
        mat_index = np.clip(mat_index, 0, len(materials) - 1)
        return Mesh(verts, faces, mat_index, uvs, materials)
    finally:
        ev.to_mesh_clear()


# -- materials --------------------------------------------------------------------------------

def material_from_blender(bmat, two_sided=True, cache=None, warnings=None) -> Material:
    """A core Material from a Blender material (see the module docstring); cached by name."""
    cache = {} if cache is None else cache
    warnings = [] if warnings is None else warnings
    if bmat is None:
        return Material("default", NEUTRAL, two_sided=two_sided)
    key = (bmat.name, two_sided)
    if key in cache:
        return cache[key]
    sided = bool(two_sided and not getattr(bmat, "use_backface_culling", False))
    mat = Material(bmat.name, tuple(float(c) for c in bmat.diffuse_color[:3]), 0.0, 1.0, sided)
    nt = bmat.node_tree
    shader = _surface_shader(nt) if nt is not None else None
    if shader is None:
        if nt is not None:
            warnings.append(f"material {bmat.name!r}: no Principled or Diffuse BSDF, using its viewport colour")
    else:
        color_input = "Base Color" if shader.type == "BSDF_PRINCIPLED" else "Color"
        front, back = _front_back(shader.inputs[color_input], bmat.name, warnings)
        mat.kd = front.rgb
        if back is not None and back.rgb != front.rgb:
            mat.kd_back = back.rgb
        image = front.image if front.image is not None else (back.image if back is not None else None)
        if image is not None:
            px = image_pixels(image, warnings)
            if px is not None:
                alpha = shader.inputs.get("Alpha")
                if not (alpha is not None and alpha.is_linked and _upstream_image(alpha) is image):
                    px[..., 3] = 1.0
                mat.image = px
        if shader.type == "BSDF_PRINCIPLED":
            mat.ks = ks_from_level(_value(shader.inputs["Specular IOR Level"]))
            mat.n = n_from_roughness(_value(shader.inputs["Roughness"]))
    cache[key] = mat
    return mat


class _Colour:
    __slots__ = ("rgb", "image")

    def __init__(self, rgb, image=None):
        self.rgb = tuple(float(c) for c in rgb[:3])
        self.image = image


def _surface_shader(nt):
    outs = [n for n in nt.nodes if n.type == "OUTPUT_MATERIAL"]
    outs.sort(key=lambda n: not n.is_active_output)
    for out in outs:
        surf = out.inputs.get("Surface")
        if surf is not None and surf.is_linked:
            node = _from(surf)
            if node is not None and node.type in ("BSDF_PRINCIPLED", "BSDF_DIFFUSE"):
                return node
    for kind in ("BSDF_PRINCIPLED", "BSDF_DIFFUSE"):
        for n in nt.nodes:
            if n.type == kind:
                return n
    return None


def _link(socket):
    for link in socket.links:
        if not link.is_muted and link.is_valid:
            return link
    return None


def _from(socket):
    """The node feeding ``socket`` (through reroutes), or None."""
    link = _link(socket)
    node = None if link is None else link.from_node
    while node is not None and node.type == "REROUTE":
        link = _link(node.inputs[0])
        node = None if link is None else link.from_node
    return node


def _value(socket) -> float:
    """A float input's value (its default when linked: the link is not evaluated)."""
    return float(socket.default_value)


def _mix_sockets(node):
    """(factor, A, B) colour sockets of a Mix node (new ShaderNodeMix or legacy MixRGB)."""
    if node.bl_idname == "ShaderNodeMix":
        ins = [s for s in node.inputs if s.type == "RGBA"]
        fac = next(s for s in node.inputs if s.name == "Factor" and s.type == "VALUE" and s.enabled)
        return fac, ins[0], ins[1]
    return node.inputs["Fac"], node.inputs["Color1"], node.inputs["Color2"]


def _is_mix(node) -> bool:
    return (node.bl_idname == "ShaderNodeMix" and node.data_type == "RGBA") or node.bl_idname == "ShaderNodeMixRGB"


def _is_backfacing(fac) -> bool:
    link = _link(fac)
    return link is not None and link.from_node.type == "NEW_GEOMETRY" and link.from_socket.name == "Backfacing"


def _front_back(socket, mat_name, warnings):
    """(front, back or None) colours feeding a BSDF colour input."""
    node = _from(socket)
    if node is not None and _is_mix(node):
        fac, a, b = _mix_sockets(node)
        if _is_backfacing(fac) and node.blend_type == "MIX":
            return _colour(a, mat_name, warnings), _colour(b, mat_name, warnings)
    return _colour(socket, mat_name, warnings), None


def _colour(socket, mat_name, warnings, depth=0) -> _Colour:
    node = _from(socket)
    if node is None or depth > 8:
        return _Colour(socket.default_value)
    if node.type == "TEX_IMAGE":
        if node.image is None:
            warnings.append(f"material {mat_name!r}: Image Texture node without an image")
            return _Colour((1.0, 0.0, 1.0))  # Blender renders a missing image magenta
        return _Colour((1.0, 1.0, 1.0), node.image)
    if node.type == "RGB":
        return _Colour(node.outputs[0].default_value)
    if _is_mix(node):
        fac, a, b = _mix_sockets(node)
        ca, cb = _colour(a, mat_name, warnings, depth + 1), _colour(b, mat_name, warnings, depth + 1)
        image = ca.image if ca.image is not None else cb.image
        if ca.image is not None and cb.image is not None and ca.image is not cb.image:
            warnings.append(f"material {mat_name!r}: two image textures mixed, using {ca.image.name!r}")
        t = 1.0 if fac.is_linked else float(fac.default_value)
        if node.blend_type == "MULTIPLY":
            rgb = tuple(x * ((1 - t) + t * y) for x, y in zip(ca.rgb, cb.rgb))
            return _Colour(rgb, image)
        if node.blend_type == "MIX" and not fac.is_linked:
            if image is not None and 0.0 < t < 1.0:
                warnings.append(f"material {mat_name!r}: texture mixed with a colour, taking the texture")
                return _Colour(ca.rgb if ca.image is not None else cb.rgb, image)
            side = cb if t >= 0.5 else ca
            rgb = tuple((1 - t) * x + t * y for x, y in zip(ca.rgb, cb.rgb))
            return _Colour(rgb if image is None else side.rgb, side.image)
    warnings.append(f"material {mat_name!r}: unsupported {node.bl_idname} feeding "
                    f"{socket.name}, using the socket's value")
    return _Colour(socket.default_value)


def _upstream_image(socket):
    node = _from(socket)
    return node.image if node is not None and node.type == "TEX_IMAGE" else None


# -- images -----------------------------------------------------------------------------------

def image_pixels(image, warnings=None):
    """(H, W, 4) float32 linear RGBA, top row first, of a Blender image; None if it has no
    pixels (missing file)."""
    warnings = [] if warnings is None else warnings
    w, h = (int(v) for v in image.size)
    if w == 0 or h == 0:
        warnings.append(f"image {image.name!r} has no pixels (missing file?); ignored")
        return None
    ch = int(image.channels)
    flat = np.empty(w * h * ch, dtype=np.float32)
    image.pixels.foreach_get(flat)
    px = flat.reshape(h, w, ch)
    if ch < 4:
        rgb = np.repeat(px[..., :1], 3, axis=2) if ch < 3 else px[..., :3]
        alpha = px[..., 1:2] if ch == 2 else np.ones((h, w, 1), np.float32)
        px = np.concatenate([rgb, alpha], axis=2)
    px = np.ascontiguousarray(px[::-1])  # Blender stores the bottom row first
    space = image.colorspace_settings.name
    if not image.is_float and not image.colorspace_settings.is_data and space not in LINEAR_SPACES:
        if space not in SRGB_SPACES:
            warnings.append(f"image {image.name!r}: colour space {space!r} decoded as sRGB")
        px[..., :3] = srgb_to_linear(px[..., :3])
    return px
