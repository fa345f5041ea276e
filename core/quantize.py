"""Compact encodings for per-voxel payloads, with their measured error.

Octahedral unit-vector encoding (Meyer et al. 2010, "On floating-point normal vectors";
Cigolle et al. 2014): project the unit sphere onto the octahedron |x|+|y|+|z| = 1, unfold the
lower half over the upper, and store the two remaining coordinates as unsigned integers.

Measured maximum angular error over 10^6 random unit vectors plus the axes and octant
diagonals (``tests/test_quantize.py`` re-measures and asserts these bounds):

====================  ===============  =================
encoding              rounded          precise (4-way)
====================  ===============  =================
2 x uint16 (4 bytes)  0.0037 deg       0.0025 deg
2 x uint8  (2 bytes)  0.95 deg         0.63 deg
====================  ===============  =================

``precise=True`` tries the four neighbouring lattice points and keeps the one that decodes
closest to the input (about 3x the rounded encoding's work; ~0.2 CPU s per 10^6 vectors in
cache-sized blocks, down from ~1 s for whole-array passes).

float16 (``to_float16``) keeps 11 significant bits: relative error <= 2**-11 (0.049 %) for
normal numbers in [6.1e-5, 65504]; values beyond 65504 are clipped rather than becoming inf.
``unorm_encode`` stores values in [0, 1] as uint8/uint16 with absolute error <= 0.5 / (2**bits - 1).
"""
from __future__ import annotations

import numpy as np

from .errors import InputError

FLOAT16_MAX = float(np.finfo(np.float16).max)


def clip(a: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``np.clip(a, lo, hi)`` for float arrays and scalar bounds, NaN kept as NaN: NumPy 1.26's
    np.clip costs 2.5x np.maximum + np.minimum (4M float64: 70 vs 28 ms), and the write
    clips every per-point and per-voxel array it encodes."""
    return np.minimum(np.maximum(a, lo), hi)


def _dtype_for(bits: int):
    if bits == 16:
        return np.uint16
    if bits == 8:
        return np.uint8
    raise InputError(f"octahedral encoding supports 8 or 16 bits per component, got {bits}")


def _sign(v):
    return np.where(v >= 0, 1.0, -1.0)


def _to_oct(n: np.ndarray) -> np.ndarray:
    """(..., 3) vectors (any length > 0) -> (..., 2) float64 in [-1, 1]^2."""
    n = np.asarray(n, dtype=np.float64)
    s = np.abs(n).sum(axis=-1, keepdims=True)
    s = np.where(s > 0, s, 1.0)
    p = n[..., :2] / s
    z = n[..., 2:3] / s
    folded = (1.0 - np.abs(p[..., ::-1])) * _sign(p)
    return np.where(z < 0, folded, p)


def _from_oct(p: np.ndarray) -> np.ndarray:
    """(..., 2) float in [-1, 1]^2 -> (..., 3) unit float64 vectors."""
    p = np.asarray(p, dtype=np.float64)
    x, y = p[..., 0], p[..., 1]
    z = 1.0 - np.abs(x) - np.abs(y)
    t = np.clip(-z, 0.0, None)
    x = x - t * _sign(x)
    y = y - t * _sign(y)
    v = np.stack([x, y, z], axis=-1)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


#: Rows per block of :func:`oct_encode`: its ~60 float64 temporaries per row then stay in cache.
_OCT_BLOCK = 8192


def oct_encode(normals: np.ndarray, bits: int = 16, *, precise: bool = False) -> np.ndarray:
    """normals : (..., 3) float, non-zero (need not be unit) -> (..., 2) uint16 or uint8.

    A zero vector encodes as +z (no direction to keep). Runs in cache-sized row blocks on
    ``core.jobs.THREADS`` threads; each block repeats :func:`_to_oct` / :func:`_from_oct`'s
    float64 arithmetic operation for operation, so the codes equal theirs bit for bit
    (``tests/test_quantize.py`` compares them)."""
    from .jobs import map_blocks

    dt = _dtype_for(bits)
    scale = float(2**bits - 1)
    n = np.asarray(normals, dtype=np.float64)
    if n.shape[-1:] != (3,):
        raise InputError(f"normals must have shape (..., 3), got {n.shape}")
    flat = np.ascontiguousarray(n.reshape(-1, 3))
    out = np.empty((len(flat), 2), dtype=dt)

    def encode(a, b):
        out[a:b, 0], out[a:b, 1] = _encode_rows(flat[a:b], scale, precise)

    map_blocks(encode, len(flat), _OCT_BLOCK)
    return out.reshape(n.shape[:-1] + (2,))


def _encode_rows(n, scale, precise):
    """(x codes, y codes) as floats for a block of rows (see :func:`oct_encode`)."""
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    s = np.abs(x) + np.abs(y) + np.abs(z)
    s[~(s > 0)] = 1.0
    px, py = x / s, y / s
    neg = (z / s) < 0
    ux = (np.where(neg, (1.0 - np.abs(py)) * _sign(px), px) * 0.5 + 0.5) * scale
    uy = (np.where(neg, (1.0 - np.abs(px)) * _sign(py), py) * 0.5 + 0.5) * scale
    if not precise:
        return np.clip(np.rint(ux), 0, scale), np.clip(np.rint(uy), 0, scale)
    norm = np.sqrt(x * x + y * y + z * z)
    norm[~(norm > 0)] = 1.0
    ex, ey, ez = x / norm, y / norm, z / norm
    lox, loy = np.floor(ux), np.floor(uy)
    ys = []
    for dy in (0.0, 1.0):
        cy = np.clip(loy + dy, 0, scale)
        qy = cy / scale * 2.0 - 1.0
        ys.append((cy, qy, np.abs(qy), _sign(qy)))
    # the four lattice neighbours, in the reference's order; the first best one wins ties
    best_x = best_y = best_dot = None
    for dx in (0.0, 1.0):
        cx = np.clip(lox + dx, 0, scale)
        qx = cx / scale * 2.0 - 1.0
        aqx, sx = np.abs(qx), _sign(qx)
        for cy, qy, aqy, sy in ys:
            wz = 1.0 - aqx - aqy
            t = np.maximum(-wz, 0.0)
            wx = qx - t * sx
            wy = qy - t * sy
            m = np.sqrt(wx * wx + wy * wy + wz * wz)
            dot = wx / m * ex + wy / m * ey + wz / m * ez
            if best_dot is None:
                best_x, best_y, best_dot = cx, cy, dot
            else:
                better = dot > best_dot
                best_x = np.where(better, cx, best_x)
                best_y = np.where(better, cy, best_y)
                best_dot = np.maximum(dot, best_dot)
    return best_x, best_y


def oct_decode(codes: np.ndarray, bits: int | None = None, dtype=np.float32) -> np.ndarray:
    """codes : (..., 2) uint16 / uint8 -> (..., 3) unit vectors of ``dtype``."""
    codes = np.asarray(codes)
    if bits is None:
        bits = {np.dtype(np.uint16): 16, np.dtype(np.uint8): 8}.get(codes.dtype)
        if bits is None:
            raise InputError(f"octahedral codes must be uint8 or uint16, got {codes.dtype}")
    scale = float(2**bits - 1)
    return _from_oct(codes.astype(np.float64) / scale * 2.0 - 1.0).astype(dtype)


def angular_error_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in degrees between matching rows of two (..., 3) vector arrays (precise for
    tiny angles: uses atan2(|a x b|, a . b))."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(cross, np.sum(a * b, axis=-1)))


def to_float16(values: np.ndarray) -> np.ndarray:
    """float -> float16, clipping finite values to +-65504 (NaN stays NaN)."""
    v = np.asarray(values, dtype=np.float64)
    return clip(v, -FLOAT16_MAX, FLOAT16_MAX).astype(np.float16)


def to_float16_coarse(values: np.ndarray, mantissa_bits: int) -> np.ndarray:
    """:func:`to_float16` rounded to ``mantissa_bits`` of its 10 (relative steps of
    2^-mantissa_bits; the low bits zero, so the array deflates to about half): a float16 that
    any reader decodes as before. Finite values stay finite."""
    if not 0 <= mantissa_bits <= 10:
        raise ValueError(f"float16 has 10 mantissa bits, got {mantissa_bits}")
    h = to_float16(values)
    drop = 10 - mantissa_bits
    if drop == 0:
        return h
    bits = h.view(np.uint16).astype(np.int32)
    sign, mag = bits & 0x8000, bits & 0x7FFF
    finite = mag < 0x7C00
    # round half up on the magnitude's pattern (exponent and mantissa in one: a carry out of
    # the mantissa raises the exponent), never past the largest finite value on the grid
    r = ((mag + (1 << (drop - 1))) >> drop) << drop
    r = np.minimum(r, (0x7BFF >> drop) << drop)
    return np.where(finite, sign | r, bits).astype(np.uint16).view(np.float16)


def snap_codes(codes: np.ndarray, step: int, anchor: int, top: int) -> np.ndarray:
    """Real-valued codes -> the integer codes ``anchor + step k`` nearest them within
    [0, top] (a coarser grid of an existing code: readers decode it unchanged; ``anchor``
    keeps an exact value exact, e.g. a unorm's 1 at ``top``)."""
    lo = anchor - step * (anchor // step)
    hi = anchor + step * ((top - anchor) // step)
    c = anchor + step * np.rint((np.asarray(codes, dtype=np.float64) - anchor) / step)
    return np.clip(c, lo, hi).astype(np.int64)


def from_float16(values: np.ndarray, dtype=np.float32) -> np.ndarray:
    return np.asarray(values, dtype=np.float16).astype(dtype)


def unorm_encode(values: np.ndarray, bits: int = 8) -> np.ndarray:
    """[0, 1] floats (clipped) -> uint8 / uint16."""
    dt = _dtype_for(bits)
    scale = float(2**bits - 1)
    return np.rint(clip(np.asarray(values, dtype=np.float64), 0.0, 1.0) * scale).astype(dt)


def unorm_decode(codes: np.ndarray, bits: int | None = None, dtype=np.float32) -> np.ndarray:
    codes = np.asarray(codes)
    if bits is None:
        bits = 16 if codes.dtype == np.uint16 else 8
    return (codes.astype(np.float64) / float(2**bits - 1)).astype(dtype)
