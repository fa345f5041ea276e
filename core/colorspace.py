"""sRGB <-> linear (IEC 61966-2-1), the one implementation the core and the add-on use.

Linear is the working space everywhere; sRGB appears only in 8-bit image files and in the
8-bit colour encoding of stored textures (``encode8`` / ``decode8``), whose error is at most
half a code step in sRGB: <= 0.2 % of the value for mid-tones, <= 2.5 % for the darkest
greens of foliage (linear 0.03) -- below what 8-bit source textures hold.
"""
from __future__ import annotations

import numpy as np

from .quantize import clip


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, dtype=np.float32)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    c = clip(np.asarray(c, dtype=np.float32), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055).astype(np.float32)


def encode8(linear: np.ndarray) -> np.ndarray:
    """Linear colours in [0, 1] -> uint8 sRGB codes."""
    return np.rint(linear_to_srgb(linear) * 255.0).astype(np.uint8)


def decode8(codes: np.ndarray, dtype=np.float64) -> np.ndarray:
    return srgb_to_linear(np.asarray(codes, dtype=np.float32) / 255.0).astype(dtype)
