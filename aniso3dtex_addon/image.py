"""A rendered (H, W, 4) array -> a Blender image datablock (created or reused by name).

The renderer returns linear, premultiplied RGBA, top row first. The image is a float
buffer in 'Linear Rec.709' (scene linear: Blender applies the view transform only when
displaying), alpha mode Premultiplied, and the rows are flipped because Blender stores the
bottom row first. Pixels go in with ``pixels.foreach_set`` in one call.
"""
from __future__ import annotations

import bpy
import numpy as np

LINEAR = "Linear Rec.709"
PREVIEW_NAME = "Aniso3DTex Preview"


def array_to_image(pixels, name: str = PREVIEW_NAME) -> "bpy.types.Image":
    """Put ``pixels`` (H, W, 3|4) float into image ``name``; returns the image."""
    px = np.asarray(pixels, dtype=np.float32)
    if px.ndim != 3 or px.shape[2] not in (3, 4) or 0 in px.shape[:2]:
        raise ValueError(f"an image must be (H, W, 3|4), got shape {px.shape}")
    h, w = px.shape[:2]
    if px.shape[2] == 3:
        px = np.concatenate([px, np.ones((h, w, 1), np.float32)], axis=2)
    img = bpy.data.images.get(name)
    if img is not None and (img.source != "GENERATED" or not img.is_float
                            or img.packed_file is not None):
        bpy.data.images.remove(img)  # a loaded file or a byte image: not ours to overwrite
        img = None
    if img is not None and tuple(img.size) != (w, h):
        img.generated_width, img.generated_height = w, h  # regenerates the buffer at the new size
        if tuple(img.size) != (w, h) or len(img.pixels) != w * h * 4:
            bpy.data.images.remove(img)
            img = None
    if img is None:
        img = bpy.data.images.new(name, width=w, height=h, alpha=True, float_buffer=True)
    img.colorspace_settings.name = LINEAR
    img.alpha_mode = "PREMUL"
    img.pixels.foreach_set(np.ascontiguousarray(px[::-1]).ravel())
    img.update()
    return img


def show_in_image_editor(context, img) -> bool:
    """Show ``img`` in the first open Image Editor of the window; False if none is open."""
    screen = getattr(context, "screen", None)
    if screen is None:
        return False
    for area in screen.areas:
        if area.type == "IMAGE_EDITOR":
            area.spaces.active.image = img
            area.tag_redraw()
            return True
    return False
