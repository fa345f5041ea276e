"""Selected Blender objects -> the core's ``Mesh``, in bulk (bpy side), as Cycles renders them.

Geometry is what the evaluated depsgraph draws (``depsgraph.object_instances``): each
selected object's own evaluated geometry, and every instance it makes -- particle systems,
Geometry Nodes instances that are not realized, an Empty instancing a collection, nested
ones too (an instance belongs to the selection when its top-level instancer, the
``parent`` of the depsgraph instance, is selected). An instancer whose own geometry is not
rendered (particle emitter or instancer with *Show Instancer: Render* off,
``show_instancer_for_render``, at the top or nested) is left out as Cycles leaves it out,
and so is an object hidden from render inside an instanced collection (at its own place
there; its particle or Geometry Nodes instances stay), and a selected object disabled in
renders (itself, or every view-layer collection holding it) with its instances (a warning
names it). The depsgraph is the viewport's: what
differs between viewport and render (particle amounts, modifiers, objects of an instanced
collection hidden only in the viewport) gives a warning.

Hair curves (Curves objects, and Curves instances) are read through their points and baked
as one-sided prisms of the points' radius (Cycles draws them as tubes or ribbons 2 r wide),
point clouds as icosahedra of theirs (Cycles draws spheres; :mod:`.strands`). What Cycles
draws but the bake leaves out -- hair particles rendered as paths -- is named in one
warning (or in the error when nothing else is left).
Curves made by Geometry Nodes on a mesh object come as legacy curves, which neither Cycles
nor the bake draws without a bevel.

Each distinct instanced geometry (keyed by its original object and its evaluated data) is
read once -- ``to_mesh()``, ``calc_loop_triangles()``, ``foreach_get`` into NumPy -- and its
instances are placed in blocks: the stacked (n, 4, 4) instance matrices times the (V, 4)
homogeneous positions. A mirrored instance (negative determinant) gets its winding reversed.
No Python loop runs over vertices or faces; the one Python loop is over the depsgraph's
instances (a matrix each).

Materials (one core ``Material`` per material slot of each distinct geometry; an empty slot or
no slot at all gives a neutral grey 0.8) invert the mapping of :mod:`.blender_mesh`, starting
at the active Material Output's Surface:

* Principled BSDF: Base Color -> ``kd``; Specular IOR Level ``l`` -> ``ks = 0.08 * l``;
  Roughness ``r`` -> Phong ``n = 2 / r**2 - 2`` (Walter et al. 2007; r = 1 gives n = 0).
  Diffuse and Translucent BSDF: Color -> ``kd``, ``ks = 0``.
* Mix Shader: the factor-weighted blend of the two shaders (colour, ks; n of the heavier
  side). The factor is its value, or, when an Image Texture feeds it, the mean of that image
  (its alpha, or its luminance for the Color output) -- one blend for the whole material, not
  a per-texel one. Two colours sharing one texture blend exactly; a textured and a plain
  colour keep the texture, scaled to the blend's mean colour (a warning). A Transparent BSDF
  on one side makes the factor an opacity: an image feeding the factor becomes the cut-out
  alpha (one minus it when the Transparent is on the bottom socket).
* A node group is followed through its output into the group, and back out through its
  inputs (nested up to :data:`MAX_DEPTH` links).
* A colour socket may be fed by an Image Texture (its pixels become ``image``), a Mix node
  (MULTIPLY of colours, textures or colour attributes; MIX with a constant factor; MIX by the
  Geometry node's *Backfacing*: A -> ``kd`` front, B -> ``kd_back``), an RGB node, or a
  Color Attribute / Attribute node: the mesh's colour attribute becomes the per-corner
  ``Mesh.colors`` of that material's faces (point or corner domain, linear colour).
* Alpha: Principled Alpha fed by the base-colour texture's Alpha keeps the image alpha; fed
  by another image (a separate opacity map; its Alpha, or its luminance through Color) the
  two are resampled (bilinear, Repeat: ``core.meshio``'s) onto the finer texel grid of the
  two, the map in A (with a plain colour the map becomes a white texture carrying it). A
  constant Alpha below 1 (or the constant factor of a Mix with Transparent) scales the
  alpha, as Cycles lets that share through (a 1 x 1 white image carries it on a plain
  colour). A Mix Shader of a cut-out shader and one without keeps the latter's share
  covered everywhere (alpha (1 - t) a + t), as Cycles renders it. Otherwise the image alpha
  is set to 1. A mesh without a UV map reads its images
  at UV (0, 0), as Cycles does.
* Image pixels are read with ``image.pixels.foreach_get`` into (H, W, 4) float32, flipped to
  top row first. Float images hold linear values already; byte images hold the file's
  encoded values, so an sRGB-encoded byte image is decoded with the sRGB curve (other
  non-linear colour spaces are approximated as sRGB, with a warning); 'Non-Color' and linear
  spaces are taken as they are. The colour is what the Image Texture node's Color output
  gives in Cycles: premultiplied by the alpha when the node's Alpha output feeds nothing
  (a byte image in its encoded values), straight when it does (a float image, which Blender
  holds premultiplied, divided by its alpha); Non-Color images and the alpha modes Channel
  Packed and None are taken as they are, and alpha mode None reads alpha 1 as Cycles
  ignores it (:func:`image_pixels`).
* Textures are read through the mesh's UV map active for render (Cycles' default) or the
  layer a UV Map node names (or a vector attribute of that name, as Cycles looks it up; a
  missing one reads (0, 0), noted); a Vector fed by anything but a UV Map or the UV of
  Texture Coordinate (a Mapping; either From Instancer) is noted. The colour texture's
  Extension (Repeat, Extend, Clip, Mirror) is the material's: the lookup reads the image
  outside [0, 1] as it says. An Image Texture's Alpha output feeding a colour is read as
  that grey.
* Whatever is not read gives ONE warning per material naming it and what was used instead.
* ``two_sided`` is the caller's setting (Blender renders faces two-sided), and off for a
  material with Backface Culling on.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from ..core.colorspace import srgb_to_linear
from ..core.errors import InputError
from ..core.mesh import Material, Mesh
from ..core.texture_lookup import EXTENSIONS
from ..core.meshio import _on_grid as on_grid  # one resampling (bilinear, Repeat) for both
from . import strands
from .blender_mesh import ks_from_level, n_from_roughness

NEUTRAL = (0.8, 0.8, 0.8)
LINEAR_SPACES = ("Non-Color", "Raw", "Linear", "Linear Rec.709", "Linear Rec.2020",
                 "Linear CIE-XYZ E", "Linear CIE-XYZ D65", "Linear FilmLight E-Gamut",
                 "ACES2065-1", "ACEScg", "Generic Data", "Linear DCI-P3 D65")
SRGB_SPACES = ("sRGB", "sRGB 2.2", "Rec.1886", "Display P3")
#: Object types whose evaluated geometry Cycles renders as triangles.
GEOMETRY_TYPES = ("MESH", "CURVE", "SURFACE", "FONT", "META")
#: Hair curves and point clouds: baked as prisms and icosahedra of the points' radius
#: (:mod:`.strands`).
CURVES_TYPE, POINTS_TYPE = "CURVES", "POINTCLOUD"
#: What the bake reads: triangles, hair curves, point clouds.
BAKED_TYPES = GEOMETRY_TYPES + (CURVES_TYPE, POINTS_TYPE)
#: Cycles' radius for a curve point without a ``radius`` attribute (measured: a 1 m curve
#: covers 1 m x 0.0106 m in Cycles, tests/test_addon_instances.py).
DEFAULT_CURVE_RADIUS = 0.005
#: Cycles' radius for a point-cloud point without a ``radius`` attribute (measured: one point
#: covers pi 0.00997^2 in Cycles).
DEFAULT_POINT_RADIUS = 0.01
#: Blender's curve types (the ``curve_type`` attribute) and how they are read.
CURVE_TYPE_NAMES = {0: "Catmull Rom", 1: "Poly", 2: "Bezier", 3: "NURBS"}
#: Node links followed from a BSDF input before giving up (reroutes and groups count).
MAX_DEPTH = 16
#: Blender's colour -> float conversion (scene-linear Rec.709 luminance).
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
#: Vertices transformed per block when placing instances (bounds the temporaries).
PLACE_BLOCK = 1 << 20


# -- what can be baked ---------------------------------------------------------------------------

def _makes_instances(obj) -> bool:
    if obj.instance_type == "COLLECTION":
        return obj.instance_collection is not None
    if obj.instance_type in ("VERTS", "FACES"):
        return True
    if any(m.type == "NODES" and m.show_render for m in getattr(obj, "modifiers", ())):
        return True
    return any(p.settings.render_type in ("OBJECT", "COLLECTION")
               for p in getattr(obj, "particle_systems", ()))


def bakeable(obj) -> bool:
    """Whether ``obj`` can contribute geometry: a mesh with faces, or an object that may make
    instances (collection instance, particles, Geometry Nodes), or a curve/text/metaball."""
    if obj is None:
        return False
    if obj.type == "MESH" and len(obj.data.polygons) > 0:
        return True
    if obj.type in BAKED_TYPES and obj.type != "MESH":
        return True
    return obj.type in ("MESH", "EMPTY") and _makes_instances(obj)


def bake_objects(objects) -> list:
    """The objects of ``objects`` that can be baked (:func:`bakeable`), in name order."""
    return sorted((o for o in objects if bakeable(o)), key=lambda o: o.name)


# -- gathering -----------------------------------------------------------------------------------

@dataclass
class _Source:
    """One distinct geometry read from Blender, in its object space."""

    co: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64
    material: np.ndarray  # (F,) int32
    uvs: np.ndarray | None  # (F, 3, 2)
    colors: np.ndarray | None  # (F, 3, 3)
    materials: list


def _hides_self(ob) -> bool:
    """An instancer whose own geometry Cycles does not render (Show Instancer: Render off).

    As Blender decides it (BKE_object_visibility): the setting counts for an object with a
    particle system, an instancing type, or Geometry Nodes output holding instances."""
    original = ob.original
    if original.show_instancer_for_render:
        return False
    if len(getattr(original, "particle_systems", ())) or original.instance_type != "NONE":
        return True
    geometry = getattr(ob, "evaluated_geometry", None)  # Blender 4.3+
    if geometry is None:
        return _makes_instances(original)
    return geometry().instances_pointcloud() is not None


def gather(objects, depsgraph, two_sided: bool = True, stats: dict | None = None) -> tuple:
    """``(Mesh, warnings)`` of what ``objects`` render as (their geometry and instances),
    joined, in world space. ``stats`` (a dict) receives ``instances`` (placed instanced
    geometries), ``sources`` (distinct geometries read) and ``objects``.

    Raises InputError when nothing selected has faces.
    """
    objs = bake_objects(objects)
    if not objs:
        raise InputError("no mesh object selected: select the meshes (or their instancers) to bake")
    objs, left_out = _rendered(objs, depsgraph)
    if not objs:
        raise InputError(f"nothing to bake: {'; '.join(left_out)}")
    # evaluated pointers: the depsgraph's instances name their top-level instancer evaluated
    selected = {o.evaluated_get(depsgraph).as_pointer() for o in objs}
    warnings: list = []
    cache: dict = {"notes": {}}
    sources: dict = {}
    matrices: dict = {}
    hidden, n_instances, contributed = [], 0, {}
    skip, unseen = _collection_visibility(objs, depsgraph)
    suspects: dict = {}  # key -> [(row, top)]: instances of objects hidden in a collection
    read: list = []  # the original objects whose geometry was read
    for inst in depsgraph.object_instances:  # the one loop over instances: keep it lean
        is_instance = inst.is_instance
        if is_instance:
            top = inst.parent
            top_ptr = 0 if top is None else top.as_pointer()
            if top_ptr not in selected:
                continue
            ob = inst.object
            if ob.type not in BAKED_TYPES:
                continue
        else:
            ob = inst.object
            top_ptr = ob.as_pointer()
            if top_ptr not in selected or ob.type not in BAKED_TYPES:
                continue
            if _hides_self(ob):
                hidden.append(ob.original.name)
                continue
        data = ob.data
        if data is None:
            continue
        key = (ob.original.as_pointer(), data.as_pointer())
        placed = matrices.get(key)
        if placed is None:
            placed = matrices[key] = []
            if is_instance and _hides_own_geometry(ob, data, depsgraph):
                sources[key] = None  # a nested instancer's own geometry, not rendered
            else:
                read_source = _READERS.get(ob.type, _read_geometry)
                sources[key] = read_source(ob, two_sided, cache)
                read.append(ob.original)
        if sources[key] is not None:
            if is_instance and top_ptr in skip and key[0] in skip[top_ptr]:
                suspects.setdefault(key, []).append((len(placed), top_ptr))
            placed.append(np.array(inst.matrix_world, dtype=np.float64))
            contributed[top_ptr] = contributed.get(top_ptr, 0) + 1
            n_instances += is_instance
    for key, rows in suspects.items():  # once per geometry, vectorised over its instances
        drop, top_of = _members_hidden(matrices[key], rows, skip, key[0]), dict(rows)
        for row in sorted(drop, reverse=True):
            del matrices[key][row]
            top_ptr = top_of[row]
            contributed[top_ptr] -= 1
            if not contributed[top_ptr]:
                del contributed[top_ptr]
        n_instances -= len(drop)
    warnings.extend(f"skipped {note}" for note in left_out)
    unbaked = _hair_particles(objs)
    if unbaked:
        warnings.append(f"Cycles renders {_strand_list(unbaked)}, which the "
                        f"bake leaves out (convert them to a mesh to bake them)")
    warnings.extend(_particle_warnings(objs))
    warnings.extend(_modifier_warnings(objs, read))
    if unseen:
        warnings.append(f"objects hidden in the viewport inside an instanced collection are "
                        f"rendered by Cycles but not baked: {', '.join(sorted(unseen))} (show "
                        f"them in the viewport to bake them)")
    meshes = [_place(sources[k], np.stack(m)) for k, m in matrices.items() if m]
    empty = sorted(o.name for o in objs if o.name not in hidden and
                   o.evaluated_get(depsgraph).as_pointer() not in contributed)
    if not meshes:
        also = f"; {_strand_list(unbaked)} not baked (no faces)" if unbaked else ""
        if hidden:
            raise InputError(f"nothing to bake: {', '.join(sorted(set(hidden)))} is not rendered "
                             f"(Show Instancer for Render off) and makes no instance with faces{also}")
        raise InputError(f"nothing to bake: {', '.join(empty)} render{'s' if len(empty) == 1 else ''} "
                         f"no faces (no mesh with faces, nor instances of one){also}")
    if empty:
        warnings.append(f"skipped {', '.join(empty)}: no faces, nor instances with faces")
    idle = sorted({o.name for o in objs if o.name in hidden and
                   o.evaluated_get(depsgraph).as_pointer() not in contributed})
    if idle:
        warnings.append(f"skipped {', '.join(idle)}: not rendered (Show Instancer for Render "
                        f"off) and no instance with faces")
    for name, notes in cache["notes"].items():
        warnings.append(f"material {name!r}: {'; '.join(dict.fromkeys(notes))}")
    if stats is not None:
        stats.update(instances=int(n_instances), sources=len(meshes), objects=len(objs))
    return Mesh.concatenate(meshes), warnings


def _rendered(objs, depsgraph) -> tuple:
    """``(the objects of objs Cycles renders, notes naming those it does not and why)``.

    Left out: objects disabled in renders, and children of a vertex/face instancer -- Blender
    hides such an original in renders (``deg_object_hide_original``; the viewport's depsgraph
    shows it), rendering it only where its parent instances it, which counts when the parent
    is selected."""
    off = _disabled_in_renders(objs, depsgraph)
    child = [o for o in objs if o not in off and o.type != "META" and o.parent is not None
             and o.parent.instance_type in ("VERTS", "FACES")]
    notes = []
    if off:
        names = ", ".join(o.name for o in off)
        notes.append(f"{names}: disabled in renders (Cycles does not render "
                     f"{'it' if len(off) == 1 else 'them'})")
    kept = [o for o in objs if o not in off and o not in child]
    lone = [o for o in child if o.parent not in kept]
    if lone:
        parents = ", ".join(sorted({o.parent.name for o in lone}))
        notes.append(f"{', '.join(o.name for o in lone)}: rendered only where {parents} "
                     f"instances it on its vertices/faces (select {parents} to bake those)")
    return kept, notes


def _disabled_in_renders(objs, depsgraph) -> list:
    """The objects of ``objs`` Cycles does not render: *Disable in Renders* on the object, or
    on every collection of the view layer that holds it (the viewport's depsgraph keeps them)."""
    rendered: set = set()  # the view layer's collections that render (a few, not objects)

    def walk(lc):
        if lc.exclude or lc.collection.hide_render:
            return
        rendered.add(lc.collection.as_pointer())
        for child in lc.children:
            walk(child)

    walk(depsgraph.view_layer.layer_collection)
    return [o for o in objs if o.hide_render or not any(
        c.as_pointer() in rendered for c in o.original.users_collection)]


def _hides_own_geometry(ob, data, depsgraph) -> bool:
    """Whether the depsgraph instance ``ob`` (with ``data``) is the own geometry of a nested
    instancer that Cycles does not render (Show Instancer for Render off) -- not one of the
    instances it makes, which share its original object under Geometry Nodes."""
    ev = ob.original.evaluated_get(depsgraph)
    own = ev.data
    return own is not None and own.as_pointer() == data.as_pointer() and _hides_self(ev)


def _members_hidden(placed, rows, skip, original) -> list:
    """The rows of ``placed`` (matrices) that are a hidden object's own place in an instanced
    collection -- the viewport's depsgraph draws it, renders do not -- and not its particle
    or Geometry Nodes instances: those matching a predicted member matrix."""
    idx = np.array([r for r, _ in rows])
    tops = np.array([t for _, t in rows])
    got = np.stack([placed[r] for r in idx])
    drop = np.zeros(len(idx), bool)
    for top in np.unique(tops):
        sel = tops == top
        want = np.stack(skip[int(top)][original])  # (k, 4, 4)
        tol = 1e-5 * max(1.0, float(np.abs(want).max()))
        diff = np.abs(got[sel][:, None] - want[None]).max(axis=(2, 3))  # (n, k)
        drop[sel] = (diff <= tol).any(axis=1)
    return [int(r) for r in idx[drop]]


def _collection_visibility(objs, depsgraph) -> tuple:
    """What the viewport's depsgraph gets wrong about instanced collections, as Blender
    decides render visibility there: ``({top instancer: {original object to skip: its
    matrices as a member}}, names of objects rendered but absent from the viewport)``. Inside
    an instanced collection an object is rendered unless it or a collection above it (up to
    the instanced one) is hidden from render; the viewport depsgraph instead drops those
    hidden in the viewport. Only the hidden object's own place goes: a leaf source hidden in
    its tree's collection still renders where a particle system or Geometry Nodes put it."""
    from mathutils import Matrix

    skip, unseen = {}, set()

    def walk(coll, space, out, hide_r, hide_v, depth):
        if depth > MAX_DEPTH:
            return
        hide_r, hide_v = hide_r or coll.hide_render, hide_v or coll.hide_viewport
        for o in coll.objects:
            r, v = hide_r or o.hide_render, hide_v or o.hide_viewport
            world = space @ o.evaluated_get(depsgraph).matrix_world
            if r:
                out.setdefault(o.as_pointer(), []).append(np.array(world, dtype=np.float64))
            elif v:
                unseen.add(o.name)
            if o.instance_type == "COLLECTION" and o.instance_collection is not None:
                inner = o.instance_collection
                walk(inner, world @ Matrix.Translation(-inner.instance_offset), out, r, v,
                     depth + 1)
        for child in coll.children:
            walk(child, space, out, hide_r, hide_v, depth + 1)

    for o in objs:
        if o.instance_type == "COLLECTION" and o.instance_collection is not None:
            out: dict = {}
            coll = o.instance_collection
            space = (o.evaluated_get(depsgraph).matrix_world
                     @ Matrix.Translation(-coll.instance_offset))
            walk(coll, space, out, False, False, 0)
            if out:
                skip[o.evaluated_get(depsgraph).as_pointer()] = out
    return skip, unseen


def _modifier_warnings(objs, read) -> list:
    """Modifiers that differ between viewport and render on what was baked (the depsgraph is
    the viewport's): one warning naming them."""
    names, seen = [], set()
    for o in list(objs) + list(read):
        if o.name in seen:
            continue
        seen.add(o.name)
        for m in getattr(o, "modifiers", ()):
            levels = getattr(m, "levels", None), getattr(m, "render_levels", None)
            if m.show_viewport != m.show_render or (None not in levels and levels[0] != levels[1]):
                names.append(f"{o.name}: {m.name}")
    if not names:
        return []
    return [f"modifiers differ between viewport and render, the bake takes the viewport's: "
            f"{', '.join(names)}"]


def _strand_list(strands: dict) -> str:
    """'Hair (hair curves), Points (point cloud)' from {name: what}."""
    return ", ".join(f"{name} ({what})" for name, what in sorted(strands.items()))


def _hair_particles(objs) -> dict:
    """{object name: 'hair particles ...'} for hair particle systems rendered as strands
    (Render As Path), which Cycles draws as curves."""
    out = {}
    for o in objs:
        names = [p.name for p, m in _particle_modifiers(o)
                 if p.settings.type == "HAIR" and p.settings.render_type == "PATH" and m.show_render]
        if names:
            out[o.name] = f"hair particles {', '.join(repr(n) for n in names)}"
    return out


def _particle_modifiers(o) -> list:
    """(particle system, its modifier) of ``o``."""
    return [(m.particle_system, m) for m in getattr(o, "modifiers", ()) if m.type == "PARTICLE_SYSTEM"]


def _particle_warnings(objs) -> list:
    out = []
    for o in objs:
        for p in getattr(o, "particle_systems", ()):
            s = p.settings
            if s.render_type not in ("OBJECT", "COLLECTION"):
                continue
            fewer = s.display_percentage < 100 or (
                s.child_type != "NONE" and s.child_percent != s.rendered_child_count)
            if fewer:
                out.append(f"particle system {p.name!r} of {o.name!r} shows fewer particles in the "
                           f"viewport than in renders: the bake takes the viewport's (set its "
                           f"Viewport Display Amount to 100% and children to the render count)")
    return out


def _read_geometry(ob, two_sided, cache):
    """The evaluated object ``ob``'s geometry as a :class:`_Source`; None without faces."""
    me = ob.to_mesh()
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
        slots = [s.material for s in ob.material_slots] or list(me.materials)
        reads = [_read_material(m, two_sided, cache) for m in slots]
        if not reads:
            reads = [_Read(Material("default", NEUTRAL, two_sided=two_sided))]
        mat_index = np.clip(mat_index, 0, len(reads) - 1)
        uvs = _face_uvs(me, ob, reads, mat_index, loops, cache)
        colors = _corner_colours(me, ob, reads, mat_index, tris.reshape(nt, 3),
                                 loops.reshape(nt, 3), cache)
        return _Source(co.reshape(-1, 3).astype(np.float64), tris.reshape(nt, 3).astype(np.int64),
                       mat_index, uvs, colors, [r.material for r in reads])
    finally:
        ob.to_mesh_clear()


def _face_uvs(me, ob, reads, mat_index, loops, cache):
    """(F, 3, 2) UVs of the triangles, each through the UV map its material's textures read:
    the map active for render (Cycles' default, not the one active for editing), or the layer
    a UV Map node names; None when no material is textured. A missing map reads (0, 0), as
    Cycles reads it."""
    if not any(r.material.image is not None for r in reads):
        return None
    nt = len(mat_index)
    render = next((u for u in me.uv_layers if u.active_render), me.uv_layers.active)

    def through(layer, sel=slice(None)):
        uv = np.empty(len(me.loops) * 2, dtype=np.float32)
        layer.uv.foreach_get("vector", uv)
        return uv.reshape(-1, 2)[loops.reshape(nt, 3)[sel]].astype(np.float64)

    uvs = through(render) if render is not None and len(me.loops) else np.zeros((nt, 3, 2))
    for i, r in enumerate(reads):
        if r.material.image is None:
            continue
        sel = mat_index == i
        if r.uv_map and (render is None or r.uv_map != render.name) and sel.any():
            named = me.uv_layers.get(r.uv_map)
            # Cycles looks the name up among all attributes: a vector one is read as the UV
            attr = me.attributes.get(r.uv_map) if named is None else None
            read = _attribute_uvs(me, attr, loops.reshape(nt, 3)[sel]) if attr is not None else None
            if named is not None:
                uvs[sel] = through(named, sel)
            elif read is not None:
                uvs[sel] = read
            elif attr is not None:
                _note(cache, r.material.name, f"UV map {r.uv_map!r} is a {attr.domain.lower()} "
                                              f"{attr.data_type} attribute, not read, (0, 0)")
                uvs[sel] = 0.0
            else:
                _note(cache, r.material.name, f"UV map {r.uv_map!r} not on "
                                              f"{ob.original.name!r}, read as (0, 0) as Cycles does")
                uvs[sel] = 0.0
    return uvs


def _attribute_uvs(me, attr, corners):
    """(n, 3, 2) UVs of the triangles whose loops are ``corners`` (n, 3) from a generic 2D or
    3D vector attribute on points, corners or faces (its first two components, as Cycles'
    UV Map node reads an attribute it names); None for any other attribute."""
    width = {"FLOAT2": 2, "FLOAT_VECTOR": 3}.get(attr.data_type)
    if width is None or attr.domain not in ("POINT", "CORNER", "FACE") or attr.is_internal:
        return None
    values = np.empty(len(attr.data) * width, dtype=np.float32)
    attr.data.foreach_get("vector", values)
    values = values.reshape(-1, width)[:, :2]
    if attr.domain == "CORNER":
        index = corners
    else:
        per_loop = np.empty(len(me.loops), dtype=np.int32)
        if attr.domain == "POINT":
            me.loops.foreach_get("vertex_index", per_loop)
        else:  # the face of each loop (a face's loops follow the previous face's since 4.0)
            size = np.empty(len(me.polygons), dtype=np.int32)
            me.polygons.foreach_get("loop_total", size)
            per_loop = np.repeat(np.arange(len(me.polygons), dtype=np.int32), size)
        index = per_loop[corners]
    return values[index].astype(np.float64)


def _read_curves(ob, two_sided, cache):
    """The evaluated hair curves ``ob`` as prisms around their segments (:mod:`.strands`),
    one-sided (closed tubes), radius from the ``radius`` point attribute (Cycles' 0.005
    without one); None without a segment. Curves are followed through their points (exact
    for Poly, and Catmull Rom passes through them; Bezier and NURBS control points give a
    note)."""
    cv = ob.data
    n_points, n_curves = len(cv.points), len(cv.curves)
    if n_points < 2 or n_curves == 0:
        return None
    pos = np.empty(3 * n_points, dtype=np.float32)
    cv.position_data.foreach_get("vector", pos)
    offsets = np.empty(n_curves + 1, dtype=np.int32)
    cv.curve_offset_data.foreach_get("value", offsets)
    radius = _attribute(cv, "radius", "POINT", "FLOAT", n_points)
    radius = np.full(n_points, DEFAULT_CURVE_RADIUS) if radius is None else np.maximum(radius, 0.0)
    start, end, curve = strands.segments(offsets)  # open: Cycles ignores ``cyclic`` on hair
    if not len(start):
        return None
    verts, faces = strands.tubes(pos.reshape(-1, 3), radius, start, end)
    materials, constant = _strand_materials(ob, cv, two_sided, cache, "hair curves")
    index = _attribute(cv, "material_index", "CURVE", "INT", n_curves)
    per_curve = np.zeros(n_curves, np.int32) if index is None else np.clip(index, 0, len(materials) - 1)
    kinds = _attribute(cv, "curve_type", "CURVE", "INT8", n_curves)
    if kinds is not None:
        odd = sorted({CURVE_TYPE_NAMES.get(int(k), str(k)) for k in np.unique(kinds) if k in (2, 3)})
        if odd:
            slots = [s.material for s in ob.material_slots] or list(cv.materials)
            for bm in slots or [None]:
                _note(cache, bm.name if bm is not None else ob.original.name,
                      f"{' and '.join(odd)} curves baked along their control points")
    uvs = np.zeros((len(faces), 3, 2)) if constant else None
    return _Source(verts, faces, np.repeat(per_curve[curve], 2 * strands.SIDES).astype(np.int32),
                   uvs, None, materials)


def _read_points(ob, two_sided, cache):
    """The evaluated point cloud ``ob`` as icosahedra (:func:`.strands.spheres`), one-sided,
    radius from the ``radius`` attribute (Cycles' 0.01 without one); None without points."""
    pc = ob.data
    n = len(pc.points)
    if n == 0:
        return None
    pos = _attribute(pc, "position", "POINT", "FLOAT_VECTOR", n)
    if pos is None:
        return None
    radius = _attribute(pc, "radius", "POINT", "FLOAT", n)
    radius = np.full(n, DEFAULT_POINT_RADIUS) if radius is None else np.maximum(radius, 0.0)
    verts, faces = strands.spheres(pos.reshape(-1, 3), radius)
    materials, constant = _strand_materials(ob, pc, two_sided, cache, "point clouds")
    index = _attribute(pc, "material_index", "POINT", "INT", n)
    per_point = np.zeros(n, np.int32) if index is None else np.clip(index, 0, len(materials) - 1)
    uvs = np.zeros((len(faces), 3, 2)) if constant else None
    return _Source(verts, faces, np.repeat(per_point, len(strands.ICO_FACES)).astype(np.int32),
                   uvs, None, materials)


def _strand_materials(ob, data, two_sided, cache, what) -> tuple:
    """(one-sided core materials of ``ob``'s slots, whether any keeps a constant alpha) for
    curves and points: a 1 x 1 image (a constant Alpha) is the same at any UV and is kept;
    textures and colour attributes are not read (a note)."""
    slots = [s.material for s in ob.material_slots] or list(data.materials)
    reads = [_read_material(m, two_sided, cache) for m in slots] or [
        _Read(Material("default", NEUTRAL, two_sided=two_sided))]
    keep = [r.material.image is not None and r.material.image.shape[:2] == (1, 1) for r in reads]
    materials = [replace(r.material, two_sided=False, image=r.material.image if k else None)
                 for r, k in zip(reads, keep)]
    for (m, attribute, *_), bm, k in zip(reads, slots, keep):
        if bm is not None and ((m.image is not None and not k) or attribute is not None):
            _note(cache, bm.name, f"{what} take the material's colour (textures and colour "
                                  f"attributes are not read on {what})")
    return materials, any(keep)


def _attribute(data, name, domain, kind, n):
    """(n,) values (3 n for vectors) of an attribute, or None when it is missing or not that kind."""
    attr = data.attributes.get(name)
    if attr is None or attr.domain != domain or attr.data_type != kind or len(attr.data) != n:
        return None
    if kind == "FLOAT_VECTOR":
        out = np.empty(3 * n, dtype=np.float32)
        attr.data.foreach_get("vector", out)
        return out
    dtype = {"FLOAT": np.float32, "INT": np.int32, "INT8": np.int32, "BOOLEAN": bool}[kind]
    out = np.empty(n, dtype=dtype)
    attr.data.foreach_get("value", out)
    return out


#: How an evaluated object of each type other than a mesh-like one is read.
_READERS = {CURVES_TYPE: _read_curves, POINTS_TYPE: _read_points}


def _corner_colours(me, ob, reads, mat_index, tris, loops, cache):
    """(F, 3, 3) per-corner colours of the faces whose material reads a colour attribute
    (1 elsewhere), or None when no material does."""
    wanted = [(i, r.attribute) for i, r in enumerate(reads) if r.attribute is not None]
    if not wanted:
        return None
    out = np.ones((len(tris), 3, 3))
    for i, name in wanted:
        mat = reads[i].material.name
        attrs = me.color_attributes
        attr = attrs.get(name) if name else (attrs.get(attrs.default_color_name)
                                             if attrs.default_color_name else attrs.active_color)
        sel = mat_index == i
        if attr is None:
            what = f"colour attribute {name!r}" if name else "a colour attribute"
            _note(cache, mat, f"{what} not found on {ob.original.name!r}, using black as Cycles does")
            out[sel] = 0.0
            continue
        if attr.domain not in ("POINT", "CORNER"):
            _note(cache, mat, f"colour attribute {attr.name!r} on the {attr.domain.lower()} "
                              f"domain not read, using white")
            continue
        flat = np.empty(len(attr.data) * 4, dtype=np.float32)
        attr.data.foreach_get("color", flat)  # scene-linear whatever the storage
        rgba = flat.reshape(-1, 4)
        idx = tris if attr.domain == "POINT" else loops
        out[sel] = rgba[idx[sel], :3]
    return out


def _place(src: _Source, mats: np.ndarray) -> Mesh:
    """The mesh of ``src`` placed by each (4, 4) matrix of ``mats`` (n, 4, 4), in blocks."""
    n, nv, nf = len(mats), len(src.co), len(src.faces)
    verts = np.empty((n, nv, 3))
    homo = np.concatenate([src.co, np.ones((nv, 1))], axis=1)  # (V, 4)
    step = max(1, PLACE_BLOCK // max(nv, 1))
    for a in range(0, n, step):
        b = min(n, a + step)
        # (k, 4, 4) x (V, 4)^T -> (k, 4, V): every instance of the block in one matmul
        verts[a:b] = np.matmul(mats[a:b, :3, :], homo.T).transpose(0, 2, 1)
    mirrored = np.linalg.det(mats[:, :3, :3]) < 0
    faces = np.broadcast_to(src.faces, (n, nf, 3)).copy()
    if mirrored.any():  # keep normals pointing the same way
        faces[mirrored] = faces[mirrored][:, :, ::-1]
    faces += (np.arange(n, dtype=np.int64) * nv)[:, None, None]
    uvs = colors = None
    if src.uvs is not None:
        uvs = np.broadcast_to(src.uvs, (n, nf, 3, 2)).copy()
        if mirrored.any():
            uvs[mirrored] = uvs[mirrored][:, :, ::-1]
        uvs = uvs.reshape(-1, 3, 2)
    if src.colors is not None:
        colors = np.broadcast_to(src.colors, (n, nf, 3, 3)).copy()
        if mirrored.any():
            colors[mirrored] = colors[mirrored][:, :, ::-1]
        colors = colors.reshape(-1, 3, 3)
    return Mesh(verts.reshape(-1, 3), faces.reshape(-1, 3), np.tile(src.material, n), uvs,
                src.materials, colors)


# -- materials --------------------------------------------------------------------------------

def _note(cache, mat_name, text) -> None:
    cache.setdefault("notes", {}).setdefault(mat_name, []).append(text)


def material_from_blender(bmat, two_sided=True, cache=None, warnings=None) -> Material:
    """A core Material from a Blender material (see the module docstring); cached by name.
    What is not read is appended to ``warnings`` as one line for the material."""
    cache = {} if cache is None else cache
    before = {k: list(v) for k, v in cache.get("notes", {}).items()}
    mat = _read_material(bmat, two_sided, cache).material
    if warnings is not None:
        for name, notes in cache.get("notes", {}).items():
            new = notes[len(before.get(name, [])):]
            if new:
                warnings.append(f"material {name!r}: {'; '.join(dict.fromkeys(new))}")
    return mat


@dataclass
class _Colour:
    """rgb x image x colour attribute (each factor optional)."""

    rgb: tuple
    image: "_Tex | None" = None
    attribute: str | None = None  # colour attribute name ('' = the mesh's default)

    def __post_init__(self):
        self.rgb = tuple(float(c) for c in tuple(self.rgb)[:3])


@dataclass
class _Shader:
    front: _Colour
    back: _Colour | None = None
    ks: float = 0.0
    n: float = 1.0
    # (_Tex, 'ALPHA' | 'COLOR'[, inverted]): the cut-out source
    alpha: tuple | None = None
    opacity: float = 1.0  # a constant Alpha (or Mix with Transparent): scales the alpha
    # the share a mixed-in shader without a cut-out covers everywhere: with ``alpha`` the
    # coverage is opacity x cut-out + floor (Cycles: the opaque shader's share stays opaque)
    floor: float = 0.0


class _Read(NamedTuple):
    """What a Blender material gives the bake: the core Material, the colour attribute it
    reads (None: none, '' the mesh's default) and how its textures are looked up."""

    material: Material
    attribute: str | None = None
    uv_map: str = ""  # '' = the UV map active for render


def _read_material(bmat, two_sided, cache) -> _Read:
    """The :class:`_Read` of ``bmat``, cached by (name, two_sided)."""
    if bmat is None:
        return _Read(Material("default", NEUTRAL, two_sided=two_sided))
    key = ("material", bmat.name, two_sided)
    if key in cache:
        return cache[key]
    sided = bool(two_sided and not getattr(bmat, "use_backface_culling", False))
    viewport = tuple(float(c) for c in bmat.diffuse_color[:3])
    mat = Material(bmat.name, viewport, 0.0, 1.0, sided)
    attribute, textures = None, []
    nt = bmat.node_tree
    surface = _surface_socket(nt) if nt is not None else None
    if surface is None:
        if nt is not None:
            _note(cache, bmat.name, "no shader linked to the Material Output, using its viewport colour")
    else:
        sh = _shader(surface, (), bmat.name, cache, viewport, 0)
        mat.kd, mat.ks, mat.n = sh.front.rgb, sh.ks, sh.n
        if sh.back is not None and (sh.back.rgb != sh.front.rgb or sh.back.image != sh.front.image):
            mat.kd_back = sh.back.rgb
            if sh.back.image != sh.front.image:
                _note(cache, bmat.name, "front and back textures differ, using the front's")
        attribute = sh.front.attribute
        image = sh.front.image if sh.front.image is not None else (
            sh.back.image if sh.back is not None else None)
        mat.image = _rgba(image, sh.alpha, bmat.name, cache)
        textures = [t for t in (image, sh.alpha[0] if sh.alpha else None) if t is not None]
        if sh.opacity < 1.0 or sh.floor > 0.0:  # a constant opacity scales the cut-out (a 1 x 1
            mat.image = (np.array([[[1.0, 1.0, 1.0, 1.0]]], np.float32) if mat.image is None
                         else mat.image.copy())  # image without one), a floor lifts it
            a = mat.image[..., 3] * np.float32(sh.opacity) + np.float32(sh.floor)
            mat.image[..., 3] = np.minimum(a, 1.0)
    uv_map = textures[0].uv_map if textures else ""
    if any(t.uv_map != uv_map for t in textures):
        _note(cache, bmat.name, f"colour and opacity textures on different UV maps, using "
                                f"{repr(uv_map) if uv_map else 'the render UV map'}")
    if textures:  # the lookup reads the material's one image as its colour texture's extension
        mat.extension = textures[0].extension if textures[0].extension in EXTENSIONS else "REPEAT"
        if mat.extension != textures[0].extension:
            _note(cache, bmat.name, f"Image Texture extension {textures[0].extension.title()} "
                                    f"not read, repeated")
        if any(t.extension != textures[0].extension for t in textures):
            _note(cache, bmat.name, f"colour and opacity textures with different extensions, "
                                    f"using the colour's ({mat.extension.title()})")
    cache[key] = _Read(mat, attribute, uv_map)
    return cache[key]


def _surface_socket(nt):
    outs = [n for n in nt.nodes if n.type == "OUTPUT_MATERIAL" and n.target in ("ALL", "CYCLES")]
    outs.sort(key=lambda n: not n.is_active_output)
    for out in outs:
        surf = out.inputs.get("Surface")
        if surf is not None and _link(surf) is not None:
            return surf
    return None


def _link(socket):
    for link in socket.links:
        if not link.is_muted and link.is_valid:
            return link
    return None


def _from(socket, stack=()):
    """``(node, output socket, stack)`` feeding ``socket`` through reroutes and node groups
    (``stack``: the group nodes entered). When nothing feeds it: ``(None, the unlinked input
    the chain ended at -- whose value counts --, stack)``; ``(None, None, stack)`` when the
    chain cannot be followed."""
    for _ in range(MAX_DEPTH):
        link = _link(socket)
        if link is None:
            return None, socket, stack
        node, out = link.from_node, link.from_socket
        if node.type == "REROUTE":
            socket = node.inputs[0]
        elif node.type == "GROUP" and node.node_tree is not None:
            inner = [n for n in node.node_tree.nodes if n.type == "GROUP_OUTPUT"]
            inner.sort(key=lambda n: not n.is_active_output)
            if not inner:
                return None, None, stack
            target = next((s for s in inner[0].inputs if s.identifier == out.identifier), None)
            if target is None:
                return None, None, stack
            socket, stack = target, stack + (node,)
        elif node.type == "GROUP_INPUT" and stack:
            group = stack[-1]
            socket = next((s for s in group.inputs if s.identifier == out.identifier), None)
            stack = stack[:-1]
            if socket is None:
                return None, None, stack
        else:
            return node, out, stack
    return None, None, stack


def _constant(socket, stack):
    """The value reaching a float input when no node feeds it (through groups), else None."""
    node, out, _ = _from(socket, stack)
    return float(out.default_value) if node is None and out is not None else None


def _value(socket) -> float:
    """A float input's value (its default when linked: the link is not evaluated)."""
    return float(socket.default_value)


def _shader(socket, stack, mat, cache, viewport, depth) -> _Shader:
    """What the shader feeding ``socket`` reflects (see the module docstring)."""
    node, out, stack = _from(socket, stack)
    if node is None:
        _note(cache, mat, "no shader node found, using the viewport colour")
        return _Shader(_Colour(viewport))
    kind = node.type
    if kind == "BSDF_PRINCIPLED":
        front, back = _front_back(node.inputs["Base Color"], stack, mat, cache)
        sh = _Shader(front, back, ks_from_level(_value(node.inputs["Specular IOR Level"])),
                     n_from_roughness(_value(node.inputs["Roughness"])))
        constant = _constant(node.inputs["Alpha"], stack)
        if constant is not None:  # Cycles: that share of the surface is transparent
            sh.opacity = min(max(constant, 0.0), 1.0)
        else:
            sh.alpha = _alpha_source(node.inputs["Alpha"], stack, mat, cache)
        return sh
    if kind in ("BSDF_DIFFUSE", "BSDF_TRANSLUCENT"):
        front, back = _front_back(node.inputs["Color"], stack, mat, cache)
        return _Shader(front, back)
    if kind == "MIX_SHADER" and depth < MAX_DEPTH:
        a_sock, b_sock = node.inputs[1], node.inputs[2]
        na = _from(a_sock, stack)[0]
        nb = _from(b_sock, stack)[0]
        fac = node.inputs[0]
        if (na is not None and na.type == "BSDF_TRANSPARENT") != (nb is not None and nb.type == "BSDF_TRANSPARENT"):
            # transparent on one side: the factor is the opacity of the other shader
            opaque = b_sock if na is not None and na.type == "BSDF_TRANSPARENT" else a_sock
            sh = _shader(opaque, stack, mat, cache, viewport, depth + 1)
            src = _alpha_source(fac, stack, mat, cache)
            if src is not None:
                if opaque is a_sock:  # fac 1 = transparent: the opacity is 1 - fac
                    src = (*src[:2], True)
                if sh.alpha is not None and sh.alpha != src:
                    _note(cache, mat, "a cut-out Mix over a shader with its own Alpha map, "
                                      "using the Mix's")
                sh.alpha = src
            elif _constant(fac, stack) is not None:
                t = min(max(_constant(fac, stack), 0.0), 1.0)
                k = t if opaque is b_sock else 1.0 - t
                sh.opacity, sh.floor = sh.opacity * k, sh.floor * k
            return sh
        t = _factor(fac, stack, mat, cache)
        sa = _shader(a_sock, stack, mat, cache, viewport, depth + 1)
        sb = _shader(b_sock, stack, mat, cache, viewport, depth + 1)
        return _blend_shaders(sa, sb, t, mat, cache)
    if kind == "BSDF_TRANSPARENT":
        _note(cache, mat, "a Transparent BSDF alone renders nothing; baked opaque in its colour")
        return _Shader(_Colour(node.inputs["Color"].default_value))
    colour = node.inputs.get("Base Color") or node.inputs.get("Color")
    if colour is not None and colour.type == "RGBA":
        _note(cache, mat, f"{node.bl_idname} read as a diffuse surface of its {colour.name}")
        front, back = _front_back(colour, stack, mat, cache)
        return _Shader(front, back)
    _note(cache, mat, f"{node.bl_idname} not read, using the viewport colour")
    return _Shader(_Colour(viewport))


def _factor(fac, stack, mat, cache) -> float:
    """A Mix Shader's factor: its value, or the mean of the image feeding it."""
    node, out, _ = _from(fac, stack)
    if node is None and out is not None:
        return min(max(float(out.default_value), 0.0), 1.0)
    if node is not None and node.type == "TEX_IMAGE" and node.image is not None:
        px = _texels(_Tex.of(node, stack), cache, mat)
        if px is not None:
            v = px[..., 3] if out.name == "Alpha" else px[..., :3] @ LUMINANCE
            return float(np.clip(v, 0.0, 1.0).mean())
    what = node.bl_idname if node is not None else "a link"
    _note(cache, mat, f"Mix Shader factor from {what} not read, using 0.5")
    return 0.5


def _blend_shaders(a: _Shader, b: _Shader, t: float, mat, cache) -> _Shader:
    if t <= 0.0:
        return a
    if t >= 1.0:
        return b
    front = _blend(a.front, b.front, t, mat, cache)
    back = None
    if a.back is not None or b.back is not None:
        back = _blend(a.back or a.front, b.back or b.front, t, mat, cache)
    alpha = a.alpha or b.alpha
    if a.alpha is not None and b.alpha is not None and a.alpha != b.alpha:
        _note(cache, mat, "two shaders with different opacity maps mixed, using the first's")
    # coverage of each side: opacity x its cut-out + floor, or its opacity without a cut-out
    # (then a share of the other side's cut-out that is covered everywhere: a floor)
    gain_a, gain_b = (a.opacity if a.alpha is not None or alpha is None else 0.0,
                      b.opacity if b.alpha is not None or alpha is None else 0.0)
    floor_a = a.floor + (a.opacity - gain_a)
    floor_b = b.floor + (b.opacity - gain_b)
    return _Shader(front, back, (1 - t) * a.ks + t * b.ks, a.n if t < 0.5 else b.n, alpha,
                   (1 - t) * gain_a + t * gain_b,
                   (1 - t) * floor_a + t * floor_b if alpha is not None else 0.0)


def _blend(a: _Colour, b: _Colour, t: float, mat, cache) -> _Colour:
    rgb = tuple((1 - t) * x + t * y for x, y in zip(a.rgb, b.rgb))
    if a.image == b.image and a.attribute == b.attribute:
        return _Colour(rgb, a.image, a.attribute)  # exact: the shared factor comes out
    if a.attribute != b.attribute:
        keep = a if a.attribute is not None else b
        _note(cache, mat, "a colour attribute mixed with another colour, using the attribute's side")
        return keep
    # one texture, or two different ones: keep one texture, scaled to the blend's mean colour
    keep = a if a.image is not None else b
    ma, mb = (_mean_rgb(c.image, cache, mat) for c in (a, b))
    mk = _mean_rgb(keep.image, cache, mat)
    mean = (1 - t) * np.asarray(a.rgb) * ma + t * np.asarray(b.rgb) * mb
    scaled = np.where(mk > 0, mean / np.maximum(mk, 1e-12), mean)
    _note(cache, mat, f"Mix Shader of {'two textures' if a.image is not None and b.image is not None else 'a texture and a colour'} "
                      f"approximated by {keep.image.name!r} scaled to the mix's mean colour")
    return _Colour(tuple(scaled), keep.image, keep.attribute)


def _mean_rgb(tex, cache, mat) -> np.ndarray:
    if tex is None:
        return np.ones(3)
    px = _texels(tex, cache, mat)
    if px is None:
        return np.ones(3)
    return px[..., :3].reshape(-1, 3).mean(axis=0).astype(np.float64)


def _alpha_source(socket, stack, mat, cache):
    """(_Tex, 'ALPHA' | 'COLOR') feeding an alpha/opacity input, or None (a constant, read by
    the caller, or not read)."""
    node, out, inner = _from(socket, stack)
    if node is None and out is not None:
        return None
    if node is not None and node.type == "TEX_IMAGE" and node.image is not None:
        _coordinates_note(node, inner, cache, mat)
        return _Tex.of(node, inner), ("ALPHA" if out.name == "Alpha" else "COLOR")
    what = node.bl_idname if node is not None else "a link"
    _note(cache, mat, f"Alpha fed by {what} not read, opaque")
    return None


def _rgba(image, alpha, mat, cache):
    """The Material image: the colour texture's pixels with the cut-out ``alpha`` in A."""
    px = None if image is None else _texels(image, cache, mat)
    if alpha is None:
        if px is None:
            return None
        px = px.copy()
        px[..., 3] = 1.0
        return px
    a_img, channel, *inverted = alpha
    apx = _texels(a_img, cache, mat)
    if apx is None:
        return px
    a = apx[..., 3] if channel == "ALPHA" else np.clip(apx[..., :3] @ LUMINANCE, 0.0, 1.0)
    if inverted and inverted[0]:  # a Mix with Transparent on its bottom socket
        a = 1.0 - a
    if px is None:  # a plain colour with an opacity map: a white texture carrying the alpha
        out = np.ones(apx.shape[:2] + (4,), np.float32)
        out[..., 3] = a
        return out
    if a_img == image or a.shape == px.shape[:2]:
        out = px.copy()
        out[..., 3] = a
        return out
    # both on the finer texel grid of the two (same UVs): neither map loses detail
    h, w = max(px.shape[0], a.shape[0]), max(px.shape[1], a.shape[1])
    out = np.empty((h, w, 4), np.float32)
    out[..., :3] = on_grid(px[..., :3], h, w)
    out[..., 3] = on_grid(a[..., None], h, w)[..., 0]
    return out


def _front_back(socket, stack, mat, cache):
    """(front, back or None) colours feeding a BSDF colour input."""
    node, _, inner = _from(socket, stack)
    if node is not None and _is_mix(node):
        fac, a, b = _mix_sockets(node)
        if _is_backfacing(fac, inner) and node.blend_type == "MIX":
            return _colour(a, inner, mat, cache), _colour(b, inner, mat, cache)
    return _colour(socket, stack, mat, cache), None


def _mix_sockets(node):
    """(factor, A, B) colour sockets of a Mix node (new ShaderNodeMix or legacy MixRGB)."""
    if node.bl_idname == "ShaderNodeMix":
        ins = [s for s in node.inputs if s.type == "RGBA"]
        fac = next(s for s in node.inputs if s.name == "Factor" and s.type == "VALUE" and s.enabled)
        return fac, ins[0], ins[1]
    return node.inputs["Fac"], node.inputs["Color1"], node.inputs["Color2"]


def _is_mix(node) -> bool:
    return (node.bl_idname == "ShaderNodeMix" and node.data_type == "RGBA") or node.bl_idname == "ShaderNodeMixRGB"


def _is_backfacing(fac, stack) -> bool:
    node, out, _ = _from(fac, stack)
    return node is not None and node.type == "NEW_GEOMETRY" and out.name == "Backfacing"


def _colour(socket, stack, mat, cache, depth=0) -> _Colour:
    node, out, inner = _from(socket, stack)
    if node is None or depth > MAX_DEPTH:
        return _Colour((out or socket).default_value)
    if node.type == "TEX_IMAGE":
        if node.image is None:
            _note(cache, mat, "Image Texture node without an image, magenta as Blender renders it")
            return _Colour((1.0, 0.0, 1.0))
        tex = _Tex.of(node, inner, out.name)
        _coordinates_note(node, inner, cache, mat)
        if _texels(tex, cache, mat) is None:
            return _Colour((1.0, 0.0, 1.0))  # Blender renders a missing image magenta
        return _Colour((1.0, 1.0, 1.0), tex)
    if node.type == "RGB":
        return _Colour(node.outputs[0].default_value)
    if node.type == "VERTEX_COLOR" and out.name == "Color":
        return _Colour((1.0, 1.0, 1.0), attribute=node.layer_name)
    if node.type == "ATTRIBUTE" and node.attribute_type == "GEOMETRY" and out.name == "Color":
        return _Colour((1.0, 1.0, 1.0), attribute=node.attribute_name)
    if _is_mix(node):
        fac, a, b = _mix_sockets(node)
        ca, cb = _colour(a, inner, mat, cache, depth + 1), _colour(b, inner, mat, cache, depth + 1)
        t = _constant(fac, inner)
        linked = t is None
        t = 1.0 if linked else t
        if node.blend_type == "MULTIPLY":
            if linked:
                _note(cache, mat, "a Multiply with a linked factor read at factor 1")
            image, attribute = ca.image or cb.image, ca.attribute if ca.attribute is not None else cb.attribute
            if ca.image is not None and cb.image is not None and ca.image != cb.image:
                _note(cache, mat, f"two image textures multiplied, using {ca.image.name!r}")
            if ca.attribute is not None and cb.attribute is not None and ca.attribute != cb.attribute:
                _note(cache, mat, f"two colour attributes multiplied, using {ca.attribute!r}")
            textured = cb.image is not None or cb.attribute is not None
            if textured and t < 1.0:
                _note(cache, mat, f"a Multiply by a texture at factor {t:.2f} read at factor 1")
                t = 1.0
            rgb = tuple(x * ((1 - t) + t * y) for x, y in zip(ca.rgb, cb.rgb))
            return _Colour(rgb, image, attribute)
        if node.blend_type == "MIX" and not linked:
            if t <= 0.0:
                return ca
            if t >= 1.0:
                return cb
            if ca.image == cb.image and ca.attribute == cb.attribute:
                return _Colour(tuple((1 - t) * x + t * y for x, y in zip(ca.rgb, cb.rgb)),
                               ca.image, ca.attribute)
            side = cb if t >= 0.5 else ca
            _note(cache, mat, f"a texture mixed with a colour at {t:.2f}, using the "
                              f"{'B' if side is cb else 'A'} input")
            return side
    _note(cache, mat, f"{node.bl_idname} feeding {socket.name} not read, using the socket's value")
    return _Colour(socket.default_value)


# -- images -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Tex:
    """An Image Texture node's image and how Cycles gives its Color output: ``associated``
    (colour times alpha) unless the node's Alpha output feeds a node that reaches the output --
    Cycles divides the alpha out only then, after dropping the nodes that reach nothing (svm_image: NODE_IMAGE_ALPHA_UNASSOCIATE)."""

    image: object  # bpy Image
    associated: bool
    grey_alpha: bool = False  # the node's Alpha output feeding a colour: (a, a, a)
    uv_map: str = ""  # the layer a UV Map node names ('' = the map active for render)
    extension: str = "REPEAT"

    @classmethod
    def of(cls, node, stack=(), output: str = "Color") -> "_Tex":
        alpha = node.outputs.get("Alpha")
        used = _feeding_output(node.id_data)  # Cycles drops the rest, links and all
        src = _from(node.inputs["Vector"], stack)[0]
        return cls(node.image, not (alpha is not None and any(
            not l.is_muted and l.is_valid and l.to_node.name in used for l in alpha.links)),
            grey_alpha=output == "Alpha",
            uv_map=src.uv_map if src is not None and src.type == "UVMAP" else "",
            extension=node.extension)

    @property
    def name(self) -> str:
        return self.image.name


def _feeding_output(tree) -> set:
    """Names of the nodes of ``tree`` (a material's or a group's) that reach its output: the
    Material Output Cycles renders, or the active Group Output."""
    outs = [n for n in tree.nodes if n.type == "GROUP_OUTPUT"]
    outs.sort(key=lambda n: not n.is_active_output)
    surface = _surface_socket(tree)
    todo = [surface.node] if surface is not None else outs[:1]
    seen = set()
    while todo:
        n = todo.pop()
        if n.name in seen:
            continue
        seen.add(n.name)
        todo.extend(l.from_node for s in n.inputs for l in s.links if not l.is_muted and l.is_valid)
    return seen


def _coordinates_note(node, stack, cache, mat) -> None:
    """One note when an Image Texture's Vector comes from anything but the UV map (a Mapping,
    another coordinate): the bake reads every texture through the mesh's render UV map."""
    src, out, _ = _from(node.inputs["Vector"], stack)
    if src is None:
        # the chain ended at a node group's unlinked input: Cycles reads that socket's value
        # there, not the UV map an unlinked Image Texture Vector reads
        if out is None or out.node.type != "GROUP":
            return
        text = (f"texture coordinates from the unlinked {out.name} of node group "
                f"{out.node.name!r} not read, using the UV map")
    elif src.type == "UVMAP" or (src.type == "TEX_COORD" and out.name == "UV"):
        if not getattr(src, "from_instancer", False):
            return
        # Cycles reads geom:dupli_uv then, one UV per instance ((0, 0) on no instance)
        text = "UV from the instancer not read, using the UV map"
    else:
        text = f"texture coordinates from {src.bl_idname} not read, using the UV map"
    if text not in cache.get("notes", {}).get(mat, []):
        _note(cache, mat, text)


def _texels(tex, cache, mat):
    """(H, W, 4) of ``tex`` (a :class:`_Tex`) as its node's Color and Alpha outputs give them
    (the Alpha output read as a colour: the alpha in every channel)."""
    px = image_pixels(tex.image, cache=cache, mat=mat, associated=tex.associated)
    if px is None or not tex.grey_alpha:
        return px
    return np.repeat(px[..., 3:4], 4, axis=-1)


def image_pixels(image, warnings=None, cache=None, mat=None, associated=None):
    """(H, W, 4) float32 linear RGBA, top row first, of a Blender image; None if it has no
    pixels (missing file). ``cache`` keeps one read per image; problems go to ``warnings``
    or, with ``mat``, to that material's one warning.

    ``associated`` None: the pixels as Blender holds them, decoded to linear (straight for a
    byte image, premultiplied for a float one). True / False: the colour as an Image Texture
    node outputs it in Cycles with its Alpha output unlinked / linked (measured in Cycles,
    tests/test_addon_materials.py): a colour image's straight colour times alpha (a byte
    image premultiplied in its encoded values, then decoded) / a float image's colour divided
    by alpha. Non-Color images and alpha modes Channel Packed and None are never changed;
    alpha mode None gives alpha 1 (Cycles ignores the alpha; Blender already drops a byte
    image's, not a float one's); a byte file on disk in alpha mode Premultiplied is read as
    Cycles reads it, its values straight (Blender's pixels are them divided by alpha)."""
    key = ("image", image.name, associated)
    if cache is not None and key in cache:
        return cache[key]
    problems: list = []
    px = _read_pixels(image, problems, associated)
    for p in problems:
        if mat is not None and cache is not None:
            _note(cache, mat, p)
        elif warnings is not None:
            warnings.append(p)
    if cache is not None:
        cache[key] = px
    return px


def _read_pixels(image, problems, associated=None):
    w, h = (int(v) for v in image.size)
    if w == 0 or h == 0:
        problems.append(f"image {image.name!r} has no pixels (missing file?); ignored")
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
    data = image.colorspace_settings.is_data
    # the alpha is an alpha (Cycles associates and un-associates it) unless said otherwise
    is_alpha = not data and image.alpha_mode not in ("CHANNEL_PACKED", "NONE")
    if image.alpha_mode == "NONE":  # Cycles ignores the alpha (byte images come opaque already)
        px[..., 3] = 1.0
    a = px[..., 3:4]
    if image.is_float:
        if associated is False and is_alpha:  # Blender holds float images premultiplied
            px[..., :3] = np.where((a > 0) & (a < 1), px[..., :3] / np.where(a > 0, a, 1), px[..., :3])
        return px
    if is_alpha and image.alpha_mode == "PREMUL" and image.source == "FILE" and not image.packed_file:
        # Blender divides a premultiplied byte file by its alpha; Cycles reads the file itself
        # and takes its values as straight (measured): back to the file's values
        px[..., :3] *= a
    if associated and is_alpha:  # premultiplied in the byte image's own (encoded) values
        px[..., :3] *= a
    if not data and space not in LINEAR_SPACES:
        if space not in SRGB_SPACES:
            problems.append(f"image {image.name!r}: colour space {space!r} decoded as sRGB")
        px[..., :3] = srgb_to_linear(px[..., :3])
    return px
