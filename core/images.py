"""Writing rendered images: ``.npy``, ``.png``, ``.exr``, chosen by the file's suffix.

Images are (H, W, 4) float32, linear RGB with premultiplied alpha, top row first.

* ``.npy``: the array as is (float32).
* ``.png``: 8-bit sRGB, straight alpha (PNG's convention): colour is un-premultiplied
  (divided by alpha where alpha > 0), encoded with the sRGB transfer curve, rounded (pillow).
* ``.exr``: float32 (half would lose dim radiance) linear RGBA, premultiplied as OpenEXR
  expects, through Blender's bundled OpenImageIO (core.bundled; no bpy import needed).

Every write goes to a temporary file in the target folder and is moved into place with
``os.replace``: a reader never sees half a file, and a failed write leaves none behind.
"""
from __future__ import annotations

import os

import numpy as np

from .errors import InputError
from .files import check_target, write_atomic
from .colorspace import linear_to_srgb

SUFFIXES = (".npy", ".png", ".exr")


def check_image_path(path) -> str:
    """``path`` as a str if it names an image file of a known type (``out/x.png``); a missing
    or unknown suffix, or a bare suffix (``.png``: a hidden file), raises InputError."""
    path = os.fspath(path)
    stem, suffix = os.path.splitext(os.path.basename(path))
    if suffix.lower() not in _WRITERS or path.endswith(("/", os.sep)):
        raise InputError(f"unknown image type {suffix or '(none)'!r} for {path!r}; use "
                         f"{', '.join(SUFFIXES)} (e.g. out/render.png)")
    if not stem or stem.startswith("."):
        raise InputError(f"the image path {path!r} has no file name before its suffix; "
                         f"give one, e.g. {os.path.join(os.path.dirname(path), 'render' + suffix)!r}")
    check_target(path, "image")
    return path


def check_image(img) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim != 3 or img.shape[2] != 4 or min(img.shape[:2]) < 1:
        raise InputError(f"an image must be (H, W, 4), got shape {img.shape}")
    return np.ascontiguousarray(img, dtype=np.float32)


def to_png_bytes_array(img: np.ndarray) -> np.ndarray:
    """(H, W, 4) premultiplied linear float -> (H, W, 4) uint8 sRGB straight alpha."""
    img = check_image(img)
    a = np.clip(img[..., 3:4], 0.0, 1.0)
    rgb = np.where(a > 0, img[..., :3] / np.where(a > 0, a, 1.0), 0.0)
    out = np.concatenate([linear_to_srgb(rgb), a], axis=-1)
    return np.rint(out * 255.0).astype(np.uint8)


def _atomic(path: str, write) -> str:
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise InputError(f"output folder does not exist: {folder}")
    # temp file (umask's mode, the image's suffix for OpenImageIO) + rename; stale temps removed
    write_atomic(path, write, keep_suffix=True)
    return path


def _write_npy(img, tmp):
    with open(tmp, "wb") as f:
        np.save(f, img)


def _write_png(img, tmp):
    from PIL import Image

    Image.fromarray(to_png_bytes_array(img), mode="RGBA").save(tmp, format="PNG")


def _write_exr(img, tmp):
    from .bundled import import_bundled

    oiio = import_bundled("OpenImageIO")
    H, W, _ = img.shape
    out = oiio.ImageOutput.create(tmp)
    if out is None:
        raise InputError(f"OpenImageIO cannot write EXR: {oiio.geterror()}")
    spec = oiio.ImageSpec(W, H, 4, oiio.FLOAT)
    spec.channelnames = ("R", "G", "B", "A")
    spec.alpha_channel = 3
    spec.attribute("compression", "zip")
    try:
        if not out.open(tmp, spec):
            raise InputError(f"cannot write EXR {tmp}: {out.geterror()}")
        if not out.write_image(img):
            raise InputError(f"cannot write EXR {tmp}: {out.geterror()}")
    finally:
        out.close()


_WRITERS = {".npy": _write_npy, ".png": _write_png, ".exr": _write_exr}


def save_image(path, img) -> str:
    """Write ``img`` (H, W, 4) to ``path``; the suffix (.npy, .png, .exr) picks the format."""
    path = check_image_path(path)
    suffix = os.path.splitext(path)[1].lower()
    img = check_image(img)
    return _atomic(path, lambda tmp: _WRITERS[suffix](img, tmp))


def load_exr(path) -> np.ndarray:
    """(H, W, C) float32 from an EXR (for tests and comparisons)."""
    from .bundled import import_bundled

    oiio = import_bundled("OpenImageIO")
    inp = oiio.ImageInput.open(os.fspath(path))
    if inp is None:
        raise InputError(f"cannot read EXR {path}: {oiio.geterror()}")
    try:
        return np.asarray(inp.read_image(oiio.FLOAT), dtype=np.float32)
    finally:
        inp.close()
