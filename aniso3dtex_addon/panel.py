"""The "Aniso3DTex" tab of the 3D Viewport sidebar (N panel): bake settings, the three
buttons, preview settings and the last bake's results."""
from __future__ import annotations

import os

import bpy

from .. import core


def _size(n: float) -> str:
    if n >= 1e6:
        return f"{n / 1e6:.2f} MB"
    return f"{n / 1e3:.1f} kB"


class ANISO3DTEX_PT_main(bpy.types.Panel):
    """Aniso3DTex tab in the 3D Viewport sidebar (N panel)."""

    bl_idname = "ANISO3DTEX_PT_main"
    bl_label = "Aniso3DTex"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Aniso3DTex"

    def draw(self, context):
        layout = self.layout
        s = getattr(context.scene, "aniso3dtex", None)
        if s is None:
            layout.label(text=f"Aniso3DTex {core.__version__}: settings not registered")
            return
        layout.use_property_split = True
        layout.use_property_decorate = False

        col = layout.column(heading="Bake")
        col.prop(s, "size_mode")
        col.prop(s, "resolution" if s.size_mode == "RESOLUTION" else "voxel_size")
        col.prop(s, "texture_type")
        sub = col.column()
        sub.active = s.texture_type != "isotropic"
        sub.prop(s, "points")
        sub = col.column()
        sub.active = s.texture_type == "basic"
        sub.prop(s, "m")
        col.prop(s, "two_sided")
        col.prop(s, "sheets")
        col.prop(s, "thin_shells")
        col.prop(s, "model")
        col.prop(s, "output_folder")
        col.prop(s, "memory_budget")
        layout.operator("aniso3dtex.bake", icon="RENDER_STILL")

        col = layout.column(heading="Preview")
        col.prop(s, "preview_mode")
        if s.preview_mode == "PERCENT":
            col.prop(s, "preview_percent")
        else:
            col.prop(s, "preview_width")
            col.prop(s, "preview_height")
        col.prop(s, "preview_samples")
        col.prop(s, "gamma")
        col.prop(s, "hotspot")
        col.prop(s, "world_occlusion")
        row = layout.row(align=True)
        row.operator("aniso3dtex.preview", icon="IMAGE_DATA")
        row.operator("aniso3dtex.import_volume", icon="VOLUME_DATA")
        from .volume import resolve_material
        kind, why = resolve_material(s.volume_material, context.scene)
        layout.prop(s, "volume_material")
        layout.label(text=f"Volume: {kind.title()} ({why})")

        if s.last_prefix:
            box = layout.box()
            box.use_property_split = False
            box.label(text="Last Bake", icon="INFO")
            box.label(text=f"Prefix: {os.path.basename(s.last_prefix)}")
            box.label(text=f"Folder: {os.path.dirname(s.last_prefix)}")
            box.label(text=f"Polygons: {s.last_polygons:,}")
            if s.last_instances:
                box.label(text=f"Instances: {s.last_instances:,}")
            box.label(text=f"Active voxels: {s.last_active_voxels:,}")
            box.label(text=f"Points stored: {s.last_points:,}")
            box.label(text=f"Files: .vdb {_size(s.last_vdb_bytes)}, .a3t {_size(s.last_a3t_bytes)}")
            box.label(text=f"Time: {s.last_seconds:.2f} s")


classes = (ANISO3DTEX_PT_main,)
