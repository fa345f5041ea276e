"""Show a baked texture in Blender: a Volume object linked to the ``.vdb`` render proxy.

The VDB's grid transform is in world units (``core.vdb``: voxel (i, j, k) centred at
``origin + h * (ijk + 0.5)``), so the object keeps the identity matrix and sits exactly where
the source mesh was baked (``tests/test_volume_blender.py`` checks the bounding box).

Units. The texture's densities are per voxel length (transmittance exp(-density * path length
in voxels), core.shading); Cycles' volume density is an extinction per scene unit, so the
world-space extinction is density / h. The preview's gamma stays 1 here.

Two materials:

* **Isotropic** (any engine): Principled Volume with Density 1/h times its *Density Attribute*
  ``density`` (the direction-averaged density; linking the attribute into Density as well
  would apply it twice), Color <- Attribute ``color`` (albedo; Absorption Color black, so
  extinction = density and scattering = colour x density), Anisotropy ``ISOTROPIC_ANISOTROPY``.
* **Directional** (Cycles with OSL, CPU or OptiX): the OSL script ``shaders/aniso_volume.osl``
  reads the per-voxel SGGX matrix (core.sggx: six float grids ``sggx_xx`` ... ``sggx_yz``, in
  ``PREFIX.directional.vdb``, derived from the bake's ``.a3t`` on first use: core.directional_vdb,
  which holds each voxel as k^3 smaller ones and dilates the colours for Cycles' stochastic
  trilinear lookups) and
  the colour through Attribute nodes (an Attribute node is also what makes Cycles load a grid) and
  returns the direction-dependent extinction sqrt(w^T S w) / h. With a sun in the scene at
  import, drivers feed the script the direction toward it (``_link_sun``): its scattering is
  then the diffuse facets' phase function for that pair of directions, in the colour of the
  side the eye sees (core.side_color's grids ``side_*``), instead of a Henyey-Greenstein lobe
  in the mean colour (docs/fidelity.md: the tree's luminance -33 % -> within 10 % of the
  preview). The script is stored in the .blend as a text block, its bytecode in the node.
  The material has a second output for EEVEE (the isotropic Principled Volume), since EEVEE
  runs no OSL.

A Volume object records its source object (custom property ``SOURCE_PROP``), so baking the
same object again under a new name updates (and renames) the existing Volume.
"""
from __future__ import annotations

import os

import bpy

from ..core import bundled, sggx, side_color

MATERIAL_SUFFIX = " Material"
SOURCE_PROP = "aniso3dtex_source"
SCRIPT_NAME = "aniso_volume.osl"
SHADER_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "shaders", SCRIPT_NAME)
SCRIPT_NODE = "Aniso3DTex directional extinction"
#: The script's inputs fed by the grids ``core.sggx.GRIDS``, in that order.
SCRIPT_INPUTS = ("Sxx", "Syy", "Szz", "Sxy", "Sxz", "Syz")
#: The script's inputs fed by the grids ``core.side_color.GRIDS``, in that order.
SIDE_INPUTS = ("SideX", "SideY", "SideZ", "SideR", "SideG", "SideB")
PRINCIPLED_NODE = "Aniso3DTex isotropic volume"
#: Henyey-Greenstein mean cosine of both materials. Diffuse facets send light back toward it:
#: a Lambertian flake medium's mean cosine is -2/3 (sum S c^2 / sum S c) seen along a facet's
#: normal and -4/9 for uniformly spread normals (the Lambertian sphere's value).
ISOTROPIC_ANISOTROPY = -4.0 / 9.0
DIRECTIONAL_ANISOTROPY = -4.0 / 9.0
MATERIALS = ("AUTO", "DIRECTIONAL", "ISOTROPIC")


def resolve_material(choice: str, scene) -> tuple:
    """(``'DIRECTIONAL'`` or ``'ISOTROPIC'``, why) for the panel's choice ``choice``."""
    if choice not in MATERIALS:
        raise RuntimeError(f"unknown volume material {choice!r} (choose one of {', '.join(MATERIALS)})")
    engine = scene.render.engine
    if choice == "ISOTROPIC":
        return "ISOTROPIC", "as chosen: one density for all directions, any engine"
    if choice == "DIRECTIONAL":
        return "DIRECTIONAL", "as chosen: needs Cycles' OSL on the CPU; EEVEE shows the isotropic fallback"
    if engine != "CYCLES":
        return "ISOTROPIC", f"{engine.replace('BLENDER_', '').title()} runs no OSL"
    cycles = getattr(scene, "cycles", None)
    if cycles is not None and cycles.device != "CPU":
        return "ISOTROPIC", "Cycles on the GPU runs no OSL (set Device to CPU for Directional)"
    return "DIRECTIONAL", "Cycles on the CPU runs the OSL shader"


def _voxel_size(volume) -> float:
    """Voxel edge from the ``density`` grid's index-to-object matrix (works for any VDB)."""
    grids = volume.grids
    if not grids.load():
        raise RuntimeError(f"Blender cannot load {volume.filepath}: {grids.error_message}")
    grid = grids.get("density")
    if grid is None:
        names = ", ".join(g.name for g in grids) or "none"
        raise RuntimeError(f"{volume.filepath} has no 'density' grid (grids: {names})")
    m = grid.matrix_object
    return float(sum(m[r][0] ** 2 for r in range(3)) ** 0.5)


def _attribute(nt, name, location):
    node = nt.nodes.new("ShaderNodeAttribute")
    node.attribute_name = name
    node.location = location
    return node


def _principled(nt, h, location):
    pv = nt.nodes.new("ShaderNodeVolumePrincipled")
    pv.name = pv.label = PRINCIPLED_NODE
    pv.location = location
    pv.inputs["Density"].default_value = 1.0 / h
    pv.inputs["Density Attribute"].default_value = "density"
    pv.inputs["Anisotropy"].default_value = ISOTROPIC_ANISOTROPY
    pv.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    col = _attribute(nt, "color", (location[0] - 300, location[1]))
    nt.links.new(col.outputs["Color"], pv.inputs["Color"])
    return pv


def _script_text():
    text = bpy.data.texts.get(SCRIPT_NAME) or bpy.data.texts.new(SCRIPT_NAME)
    with open(SHADER_PATH, encoding="utf-8") as f:
        source = f.read()
    if text.as_string() != source:
        text.from_string(source)
    return text


def compile_script(node) -> None:
    """Compile ``node``'s OSL text with Cycles' compiler and make its sockets (oslquery).
    RuntimeError with Cycles' messages if it does not compile."""
    bundled.import_bundled("oslquery")  # the bpy wheel hides it until exposed
    import cycles.osl

    messages = []
    ok = cycles.osl.update_script_node(node, lambda kind, msg: messages.append(msg))
    if not ok or not node.bytecode:
        raise RuntimeError(f"the OSL shader {SCRIPT_NAME} does not compile: {'; '.join(messages)}")


def _material(name: str, h: float, kind: str, side: bool = True):
    if kind == "DIRECTIONAL":
        bundled.import_bundled("oslquery")  # before the script is set: Cycles compiles on set
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    nt = mat.node_tree
    nt.nodes.clear()
    nt.animation_data_clear()  # the drivers of the sockets just removed
    if kind == "ISOTROPIC":
        out = nt.nodes.new("ShaderNodeOutputMaterial")
        out.location = (400, 0)
        pv = _principled(nt, h, (150, 0))
        nt.links.new(pv.outputs["Volume"], out.inputs["Volume"])
        return mat
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    out.target = "CYCLES"
    out.location = (400, 0)
    script = nt.nodes.new("ShaderNodeScript")
    script.name = script.label = SCRIPT_NODE
    script.mode = "INTERNAL"
    script.script = _script_text()
    script.location = (150, 0)
    compile_script(script)
    for k, (sock, grid) in enumerate(zip(SCRIPT_INPUTS, sggx.GRIDS)):
        a = _attribute(nt, grid, (-200, 400 - 120 * k))
        nt.links.new(a.outputs["Fac"], script.inputs[sock])
    for k, (sock, grid) in enumerate(zip(SIDE_INPUTS, side_color.GRIDS) if side else ()):
        a = _attribute(nt, grid, (-200, -320 - 120 * k))
        nt.links.new(a.outputs["Fac"], script.inputs[sock])
    col = _attribute(nt, "color", (-200, -1100))
    nt.links.new(col.outputs["Color"], script.inputs["Albedo"])
    script.inputs["Scale"].default_value = 1.0 / h
    script.inputs["Anisotropy"].default_value = DIRECTIONAL_ANISOTROPY
    _link_sun(script, bpy.context.scene)
    nt.links.new(script.outputs["Volume"], out.inputs["Volume"])
    eevee = nt.nodes.new("ShaderNodeOutputMaterial")
    eevee.target = "EEVEE"
    eevee.location = (400, -350)
    pv = _principled(nt, h, (150, -350))
    nt.links.new(pv.outputs["Volume"], eevee.inputs["Volume"])
    return mat


def scene_sun(scene):
    """The scene's first sun lamp that renders (by name), or None."""
    suns = [o for o in scene.objects if o.type == "LIGHT" and o.data.type == "SUN" and not o.hide_render]
    return min(suns, key=lambda o: o.name) if suns else None


def _link_sun(script, scene) -> None:
    """Give the script the direction toward ``scene``'s sun: drivers on its Light input read
    the sun's local Z axis (world space; a sun shines along its local -Z), so rotating the
    sun keeps the shading right. No sun: UseLight off, the lobe alone (any light).
    SINGLE_PROP drivers, no Python expression: they run with auto-run scripts off."""
    light = script.inputs["Light"]
    light.driver_remove("default_value")
    sun = scene_sun(scene)
    script.inputs["UseLight"].default_value = int(sun is not None)
    if sun is None:
        return
    z = sun.matrix_world.col[2].xyz.normalized()
    light.default_value = z  # what the drivers give, before the first depsgraph update
    for r in range(3):
        fc = light.driver_add("default_value", r)
        drv = fc.driver
        drv.type = "SUM"
        var = drv.variables.new()
        var.type = "SINGLE_PROP"
        var.targets[0].id_type = "OBJECT"
        var.targets[0].id = sun
        # an RNA path indexes a matrix column first: [2][r] is row r of the local Z column
        var.targets[0].data_path = f"matrix_world[2][{r}]"


def material_kind(obj) -> str | None:
    """'DIRECTIONAL', 'ISOTROPIC' or None: the material a Volume object made here uses."""
    mat = obj.data.materials[0] if obj.data.materials else None
    if mat is None or mat.node_tree is None:
        return None
    if SCRIPT_NODE in mat.node_tree.nodes:
        return "DIRECTIONAL"
    return "ISOTROPIC" if PRINCIPLED_NODE in mat.node_tree.nodes else None


def directional_file(vdb_path) -> str:
    """The file a Directional Volume of the bake ``vdb_path`` (its ``PREFIX.vdb``) shows:
    that file if it carries the directional grids (an older bake, or a VDB written with
    them), else ``PREFIX.directional.vdb``, derived from ``PREFIX.a3t`` now unless it is
    current (core.directional_vdb). RuntimeError naming the problem if neither can be."""
    from ..core import directional_vdb
    from ..core.errors import FormatError, InputError

    path = os.path.abspath(os.fspath(vdb_path))
    prefix = directional_vdb.prefix_of(path)
    try:
        if prefix is None:
            if not directional_vdb.has_grids(path, sggx.GRIDS):
                raise InputError(f"{path} lacks the directional grids (and is not a bake's .vdb "
                                 f"with its .a3t beside it): use the Isotropic material")
            return path
        return directional_vdb.ensure(prefix)
    except (InputError, FormatError, OSError) as e:
        raise RuntimeError(str(e)) from None


def _find_by_source(source):
    for o in bpy.data.objects:
        if o.type == "VOLUME" and source is not None and o.get(SOURCE_PROP) == source:
            return o
    return None


def volume_from_vdb(vdb_path, name: str = "Aniso3DTex Volume", collection=None, *,
                    relative: bool | None = None, source=None, material: str = "ISOTROPIC"):
    """Create (or update) a Volume object showing ``vdb_path``.

    relative : store the path relative to the .blend (only if the .blend is saved); None
        follows Blender's *Relative Paths* preference (on by default).
    source : the baked object; a Volume made from it before (under another name) is updated
        and renamed to ``name`` instead of adding a second one.
    material : 'ISOTROPIC' or 'DIRECTIONAL' (the Volume then shows :func:`directional_file`,
        the file with the sggx grids; needs Cycles' OSL: ``scene.cycles.shading_system`` is
        switched on).
    Returns the object. Raises RuntimeError if Blender cannot read the file.
    """
    if material not in ("ISOTROPIC", "DIRECTIONAL"):
        raise RuntimeError(f"unknown volume material {material!r}")
    if relative is None:
        relative = bool(bpy.context.preferences.filepaths.use_relative_paths)
    path = os.path.abspath(os.fspath(vdb_path))
    if material == "DIRECTIONAL":
        path = directional_file(path)
    stored = bpy.path.relpath(path) if relative and bpy.data.filepath else path
    obj = _find_by_source(source)
    if obj is not None and obj.name != name:
        if name in bpy.data.objects:
            raise RuntimeError(f"cannot rename {obj.name!r} to {name!r}: that name is taken")
        obj.name = name
        obj.data.name = name
    if obj is None:
        obj = bpy.data.objects.get(name)
    if obj is not None and obj.type != "VOLUME":
        raise RuntimeError(f"an object named {name!r} exists and is not a Volume")
    if obj is None:
        volume = bpy.data.volumes.new(name)
        obj = bpy.data.objects.new(name, volume)
        (collection or bpy.context.scene.collection).objects.link(obj)
    else:
        volume = obj.data
        if collection is not None and collection not in obj.users_collection:
            collection.objects.link(obj)
    if source is not None:
        obj[SOURCE_PROP] = source
    volume.filepath = stored
    volume.grids.unload()  # re-read the (possibly rebaked) file
    h = _voxel_size(volume)
    if material == "DIRECTIONAL":
        missing = set(sggx.GRIDS) - {g.name for g in volume.grids}
        if missing:  # (directional_file made sure they are there: a file changed meanwhile)
            raise RuntimeError(f"{path} lacks the directional grids {', '.join(sorted(missing))}: "
                               f"bake again with this version, or use the Isotropic material")
    old = volume.materials[0] if volume.materials else None
    mat_name = name + MATERIAL_SUFFIX
    if old is not None and old.name != mat_name and old.name.endswith(MATERIAL_SUFFIX):
        old.name = mat_name  # follows the object's rename
    # a .vdb written before the side grids: one colour for all directions
    mat = _material(mat_name, h, material, side=set(side_color.GRIDS) <= {g.name for g in volume.grids})
    if mat.name not in volume.materials:
        volume.materials.clear()
        volume.materials.append(mat)
    cycles = getattr(bpy.context.scene, "cycles", None)
    if material == "DIRECTIONAL" and cycles is not None:
        cycles.shading_system = True  # OSL: script nodes run only with it
    obj.matrix_world.identity()  # the VDB transform is already in world space
    return obj
