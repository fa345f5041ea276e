"""Show a baked texture in Blender: a Volume object linked to the ``.vdb`` render proxy.

The VDB's grid transform is in world units (``core.vdb``: voxel (i, j, k) centred at
``origin + h * (ijk + 0.5)``), so the object keeps the identity matrix and sits exactly where
the source mesh was baked (``tests/test_volume_blender.py`` checks the bounding box).

Material: Principled Volume, Density <- Attribute ``density`` * (1 / h), Color <- Attribute
``color``. The texture's density is an attenuation per voxel length (transmittance
exp(-density * path length in voxels)); Principled Volume's Density is per world unit, so the
world-space extinction is density / h.
"""
from __future__ import annotations

import os

import bpy

MATERIAL_SUFFIX = " Material"
_SCALE_NODE = "Aniso3DTex density per metre"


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


def _material(name: str, h: float):
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    out.location = (400, 0)
    pv = nt.nodes.new("ShaderNodeVolumePrincipled")
    pv.location = (150, 0)
    dens = nt.nodes.new("ShaderNodeAttribute")
    dens.attribute_name = "density"
    dens.location = (-400, 100)
    col = nt.nodes.new("ShaderNodeAttribute")
    col.attribute_name = "color"
    col.location = (-400, -150)
    scale = nt.nodes.new("ShaderNodeMath")
    scale.name = scale.label = _SCALE_NODE
    scale.operation = "MULTIPLY"
    scale.inputs[1].default_value = 1.0 / h
    scale.location = (-150, 100)
    nt.links.new(dens.outputs["Fac"], scale.inputs[0])
    nt.links.new(scale.outputs["Value"], pv.inputs["Density"])
    nt.links.new(col.outputs["Color"], pv.inputs["Color"])
    nt.links.new(pv.outputs["Volume"], out.inputs["Volume"])
    return mat


def volume_from_vdb(vdb_path, name: str = "Aniso3DTex Volume", collection=None, *,
                    relative: bool = False):
    """Create (or update, if an object ``name`` exists) a Volume object showing ``vdb_path``.

    relative : store the path relative to the .blend (only if the .blend is saved).
    Returns the object. Raises RuntimeError if Blender cannot read the file.
    """
    path = os.path.abspath(os.fspath(vdb_path))
    if relative and bpy.data.filepath:
        stored = bpy.path.relpath(path)
    else:
        stored = path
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
    volume.filepath = stored
    volume.grids.unload()  # re-read the (possibly rebaked) file
    h = _voxel_size(volume)
    mat = _material(name + MATERIAL_SUFFIX, h)
    if mat.name not in volume.materials:
        volume.materials.clear()
        volume.materials.append(mat)
    obj.matrix_world.identity()  # the VDB transform is already in world space
    return obj
