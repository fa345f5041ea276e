"""The Blender side of aniso3dtex: UI, gathering Blender data, and turning the core's files
back into Blender datablocks. Only this package imports bpy; the geometry and shading maths
live in the sibling ``core`` package, always imported relatively (``from ..core import X``)
so the extension works under whatever package name Blender installs it as.

Modules: ``properties`` (settings on ``Scene.aniso3dtex``), ``operators`` (bake, preview,
import volume), ``panel`` (sidebar tab), ``gather`` (Blender meshes/materials -> core Mesh),
``jobs`` (modal and synchronous drivers of the core's generators), ``scene_export`` (camera
and lights -> scene dict), ``image`` and ``volume`` (results -> datablocks),
``blender_mesh`` (core Mesh -> Blender objects).

Every bpy class is listed in :data:`classes` (property groups first, then operators, then
panels) and registered from here in order; unregistered in reverse, after the Scene pointer
property is removed, so unregistering leaves no class and no Scene property behind.
"""
import bpy

from .. import core
from . import operators, panel, properties

classes = properties.classes + operators.classes + panel.classes


def register():
    done = []
    try:
        for cls in classes:
            bpy.utils.register_class(cls)
            done.append(cls)
        properties.register()
    except Exception:
        properties.unregister()
        for cls in reversed(done):
            bpy.utils.unregister_class(cls)
        raise


def unregister():
    from . import jobs

    jobs.RUNNING.clear()
    operators.clear_preview_cache()
    properties.unregister()
    for cls in reversed(classes):
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)


__all__ = ("classes", "core", "register", "unregister")
