"""The Blender side of aniso3dtex: UI, gathering Blender data, and turning the core's files
back into Blender datablocks. Only this package imports bpy; the geometry and shading maths
live in the sibling ``core`` package, always imported relatively (``from ..core import X``)
so the extension works under whatever package name Blender installs it as.

Every bpy class is listed in ``classes`` and registered from here, in order; unregistered in
reverse. Later modules (properties, operators, panel) contribute their own ``classes``
tuples, joined below.
"""
import bpy

from .. import core


class ANISO3DTEX_PT_main(bpy.types.Panel):
    """Aniso3DTex tab in the 3D Viewport sidebar (N panel)."""

    bl_idname = "ANISO3DTEX_PT_main"
    bl_label = "Aniso3DTex"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Aniso3DTex"

    def draw(self, context):
        self.layout.label(text=f"Aniso3DTex {core.__version__} loaded")


classes = (
    ANISO3DTEX_PT_main,
)


def register():
    done = []
    try:
        for cls in classes:
            bpy.utils.register_class(cls)
            done.append(cls)
    except Exception:
        for cls in reversed(done):
            bpy.utils.unregister_class(cls)
        raise


def unregister():
    for cls in reversed(classes):
        if getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)
