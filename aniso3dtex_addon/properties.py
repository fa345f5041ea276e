"""The add-on's settings: one PropertyGroup on every Scene, ``scene.aniso3dtex``.

Bake settings (grid size, texture type, points, m, two-sided, sheet-aware shadows, output
folder, memory budget), preview settings (size, samples, gamma, hot-spot correction, world shadows) and the
last bake's results. The results (``last_*``) are
written by the operators and shown as plain labels in the panel (read-only for the user);
they are saved with the .blend so Render Preview and Import as Volume find the last bake
after reopening the file.
"""
from __future__ import annotations

import os
import re

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty,
                       StringProperty)

from ..core.errors import InputError

TYPES = (
    ("improved", "Improved", "Registered normals per voxel, K points kept (most accurate)"),
    ("basic", "Basic", "Density and colour on a fixed sphere of N directions"),
    ("isotropic", "Isotropic", "One density and colour per voxel (no direction dependence)"),
)


#: Blender 4.5+ warns unless a path property declares that it may be '//'-relative.
_REL_PATH = ({"options": {"PATH_SUPPORTS_BLEND_RELATIVE"}}
             if bpy.app.version >= (4, 5, 0) else {})


class Aniso3DTexSettings(bpy.types.PropertyGroup):
    # -- grid ---------------------------------------------------------------------------
    size_mode: EnumProperty(
        name="Grid Size", default="RESOLUTION",
        description="How the voxel grid is sized: by a resolution or by a voxel edge length",
        items=(("RESOLUTION", "Resolution", "Voxels along the longest axis of the selection"),
               ("VOXEL_SIZE", "Voxel Size", "Edge of one voxel in scene units")))
    resolution: IntProperty(
        name="Resolution", default=50, min=1, max=1024, soft_max=256,
        description="Voxels along the longest axis of the selected objects' bounding box")
    voxel_size: FloatProperty(
        name="Voxel Size", default=0.1, min=1e-6, soft_min=1e-3, subtype="DISTANCE", unit="LENGTH",
        precision=4, description="Edge of one cubic voxel")
    # -- texture ------------------------------------------------------------------------
    texture_type: EnumProperty(name="Type", items=TYPES, default="improved",
                               description="Kind of 3D texture to bake")
    points: IntProperty(
        name="Points", default=24, min=0, soft_max=256,
        description="Improved: normals kept per voxel (0 keeps all). "
                    "Basic: sphere directions (at least 6)")
    m: FloatProperty(
        name="m", default=0.0, min=0.0, soft_max=64.0,
        description="Basic: interpolation exponent between sphere directions (0 = measured default)")
    two_sided: BoolProperty(
        name="Two-sided", default=True,
        description="Faces reflect and block light on both sides, as Blender renders them. "
                    "Turn off for closed meshes (one-sided: back faces are ignored)")
    sheets: BoolProperty(
        name="Sheet-Aware Shadows", default=False,
        description="Store which share of each voxel belongs to one continuous surface, so that "
                    "previews do not let a solid wall, pot or trunk shadow itself (off: the "
                    "method's independent scatterers, which darken opaque surfaces)")
    thin_shells: BoolProperty(
        name="Thin Shells Once", default=True,
        description="Two opposite-facing layers less than a tenth of a voxel apart (a leaf "
                    "modelled as front and back sheets) count as one two-sided surface, as "
                    "Cycles shows them (off: every layer counts, the density doubles there)")
    model: EnumProperty(
        name="Shadow Model", default="CORRELATED",
        items=(("CORRELATED", "Correlated", "Store each voxel's measured clumping: opaque sheets "
                "cover once and are not shadowed by themselves, finite leaves share shadows "
                "with the view (the default)"),
               ("PLAIN", "Plain", "The method's independent exp(-rho) attenuations")),
        description="How baked voxels attenuate light and view")
    output_folder: StringProperty(
        name="Output Folder", default="//aniso3dtex/", subtype="DIR_PATH", **_REL_PATH,
        description="Folder for the baked PREFIX.vdb and PREFIX.a3t ('//' = beside the .blend)")
    memory_budget: FloatProperty(
        name="Memory Budget", default=0.0, min=0.0, soft_max=256.0, precision=1,
        description="Most memory a bake may use, in GiB (0: half the physical memory). A bake "
                    "whose estimated peak exceeds it is refused before it starts")
    # -- preview ------------------------------------------------------------------------
    preview_mode: EnumProperty(
        name="Preview Size", default="PERCENT",
        description="How the preview image is sized: a percentage of the render resolution or "
                    "an explicit size",
        items=(("PERCENT", "Percent", "A percentage of the scene's render resolution"),
               ("SIZE", "Size", "An explicit width and height")))
    preview_percent: IntProperty(name="Preview %", default=25, min=1, max=100, subtype="PERCENTAGE",
                                 description="Preview size as a percentage of the render resolution")
    preview_width: IntProperty(name="Width", default=256, min=1, max=8192,
                               description="Preview image width in pixels")
    preview_height: IntProperty(name="Height", default=256, min=1, max=8192,
                                description="Preview image height in pixels")
    preview_samples: IntProperty(name="Samples", default=1, min=1, max=64,
                                 description="Jittered rays per pixel")
    gamma: FloatProperty(name="Gamma", default=1.0, min=0.01, soft_max=4.0,
                         description="Density correction of the render (1 = none)")
    hotspot: BoolProperty(name="Hot-Spot Correction", default=False,
                          description="Brighten where leaves seen by the camera are lit through the same "
                                      "gaps (finite-leaf eye/shadow correlation; uses the leaf size the "
                                      "bake measured) -- for bakes of the Plain shadow model; the "
                                      "Correlated model always includes it, per voxel")
    world_occlusion: IntProperty(
        name="World Shadows", default=0, min=0, max=256,
        description="Directions through which the world (background) light is shadowed by the "
                    "texture itself (14 is a good choice; each costs about one sun's shadow). "
                    "0: the world lights every voxel fully, the method's uniform ambient term "
                    "(fast, too bright inside dense foliage)")
    volume_material: EnumProperty(
        name="Volume Material", default="AUTO",
        items=(("AUTO", "Automatic", "Directional when the scene renders with Cycles on the CPU, "
                                     "else Isotropic"),
               ("DIRECTIONAL", "Directional", "Direction-dependent density and backward scattering "
                                              "(an OSL shader: Cycles on the CPU or OptiX only; "
                                              "EEVEE shows the isotropic fallback)"),
               ("ISOTROPIC", "Isotropic", "One density for every direction (Principled Volume: "
                                          "every engine and device)")),
        description="Material of the Volume object Import as Volume makes")
    # -- last bake (written by the operators) -------------------------------------------
    last_prefix: StringProperty(
        name="Last Prefix", subtype="FILE_PATH", **_REL_PATH,
        description="PREFIX of the last bake (PREFIX.vdb, PREFIX.a3t); relative to the .blend "
                    "('//') when the Relative Paths preference is on and the .blend is saved")
    last_object: PointerProperty(
        name="Last Object", type=bpy.types.Object,
        description="The object the last bake was named after (its source)")
    last_polygons: IntProperty(name="Polygons", description="Polygons the last bake read")
    last_instances: IntProperty(
        name="Instances", description="Instanced geometries (particles, Geometry Nodes, "
                                      "collection instances) the last bake read")
    last_active_voxels: IntProperty(name="Active Voxels",
                                    description="Voxels holding geometry in the last bake")
    last_points: IntProperty(name="Points Stored",
                             description="Registered normals stored by the last bake")
    # float: files may exceed 2 GiB
    last_vdb_bytes: FloatProperty(name="VDB Bytes", description="Size of the last bake's .vdb file")
    last_a3t_bytes: FloatProperty(name="Sidecar Bytes",
                                  description="Size of the last bake's .a3t sidecar file")
    last_seconds: FloatProperty(name="Seconds", description="Wall-clock time of the last bake")
    last_message: StringProperty(name="Last Message", description="The last operator's outcome")


classes = (Aniso3DTexSettings,)


#: Per object: the files its last bake wrote (see :func:`..operators.forget_renamed_bake`).
OBJECT_RECORD = "aniso3dtex_last_bake"


def register():
    bpy.types.Scene.aniso3dtex = PointerProperty(type=Aniso3DTexSettings)
    setattr(bpy.types.Object, OBJECT_RECORD, StringProperty(
        name="Aniso3DTex Last Bake", options={"HIDDEN"},
        description="The files this object's last bake wrote, with their sizes and times (JSON), "
                    "so that baking it again under a new name replaces them"))


def unregister():
    if hasattr(bpy.types.Object, OBJECT_RECORD):
        delattr(bpy.types.Object, OBJECT_RECORD)
    if hasattr(bpy.types.Scene, "aniso3dtex"):
        del bpy.types.Scene.aniso3dtex


# -- helpers the operators share ------------------------------------------------------------

def safe_name(name: str) -> str:
    """A file-name-safe version of an object name."""
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._")
    return s or "bake"


def output_folder(settings) -> str:
    """The absolute output folder; InputError for a relative path in an unsaved .blend."""
    raw = settings.output_folder.strip()
    if not raw:
        raise InputError("set an output folder for the bake")
    if raw.startswith("//") and not bpy.data.filepath:
        raise InputError(f"the output folder {raw!r} is relative to the .blend file, which is not "
                         f"saved yet: save the .blend or choose an absolute folder")
    path = bpy.path.abspath(raw)
    if not os.path.isabs(path):
        if not bpy.data.filepath:
            raise InputError(f"the output folder {raw!r} is relative and the .blend is not saved: "
                             f"save the .blend or choose an absolute folder")
        path = os.path.join(os.path.dirname(bpy.data.filepath), path)
    return os.path.normpath(path)


def last_prefix(settings) -> str:
    """The last bake's absolute PREFIX ('' when nothing was baked)."""
    raw = settings.last_prefix
    return os.path.normpath(bpy.path.abspath(raw)) if raw else ""


def stored_path(path: str, context) -> str:
    """``path`` as the add-on stores it: relative to the .blend ('//') when Blender's Relative
    Paths preference is on and the .blend is saved (on the same drive), else absolute."""
    if bpy.data.filepath and context.preferences.filepaths.use_relative_paths:
        try:
            return bpy.path.relpath(path)
        except ValueError:  # another drive (Windows): no relative form
            pass
    return path


def memory_budget_bytes(settings) -> int | None:
    """The bake's memory budget in bytes; None: the core's default (half the physical memory)."""
    gib = float(settings.memory_budget)
    return int(gib * 2 ** 30) if 0 < gib < float("inf") else None


def preview_resolution(settings, scene) -> tuple:
    """(W, H) of the preview image."""
    if settings.preview_mode == "SIZE":
        return int(settings.preview_width), int(settings.preview_height)
    r = scene.render
    f = r.resolution_percentage / 100.0 * settings.preview_percent / 100.0
    return max(1, int(round(r.resolution_x * f))), max(1, int(round(r.resolution_y * f)))
