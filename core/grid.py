"""Voxel grid geometry: cubic voxels of edge ``h`` on an axis-aligned lattice.

Voxel ``(i, j, k)`` covers ``origin + h * [i, i+1) x [j, j+1) x [k, k+1)``; voxels are
half-open so a point on a shared face belongs to exactly one voxel, and the grid's upper
boundary belongs to the last voxel. Linear voxel indices are C-order over ``(i, j, k)``:
``(i * ny + j) * nz + k``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .tolerances import MAX_COORDINATE, MIN_VOXEL_REL, MIN_VOXEL_SIZE

#: Largest number of voxels a grid may have (2**31 keeps indices safe in int32 grids/files).
MAX_VOXELS = 2**31 - 1


@dataclass(frozen=True)
class Grid:
    origin: tuple  # (3,) float, world position of the grid's lower corner
    h: float  # voxel edge, world units
    dims: tuple  # (3,) int, voxels along x, y, z

    def __post_init__(self):
        if not (np.isfinite(self.h) and self.h > 0):
            raise InputError(f"voxel size must be a positive finite number, got {self.h!r}")
        if not self.h <= MAX_COORDINATE:  # areas in voxel units divide by h^2: inf beyond ~1e154
            raise InputError(f"voxel size {self.h:.3g} is beyond the supported {MAX_COORDINATE:g}")
        if len(self.dims) != 3 or min(self.dims) < 1:
            raise InputError(f"grid dims must be three positive integers, got {self.dims!r}")
        if int(np.prod(np.asarray(self.dims, dtype=np.int64))) > MAX_VOXELS:
            raise InputError(f"grid of {self.dims} voxels exceeds the limit of {MAX_VOXELS} voxels")

    @classmethod
    def from_bounds(cls, lo, hi, resolution: int, padding: int = 0) -> "Grid":
        """Cubic voxels with ``resolution`` voxels along the longest axis of the box [lo, hi].

        ``padding`` adds that many empty voxels on every side (not counted in ``resolution``).
        """
        lo, hi = _check_box(lo, hi)
        resolution = _check_count(resolution, "resolution")
        extent = hi - lo
        longest = float(extent.max())
        if longest <= 0:
            longest = 1.0  # a single point: any voxel size holds it; use unit voxels
        h = longest / resolution
        return cls._fit(lo, hi, h, padding)

    @classmethod
    def from_voxel_size(cls, lo, hi, h: float, padding: int = 0) -> "Grid":
        """The smallest grid of voxels of edge ``h`` that covers [lo, hi]."""
        lo, hi = _check_box(lo, hi)
        h = float(h)
        if not (np.isfinite(h) and h > 0):
            raise InputError(f"voxel size must be a positive finite number, got {h!r}")
        return cls._fit(lo, hi, h, padding)

    @classmethod
    def _fit(cls, lo, hi, h, padding):
        padding = int(padding)
        if padding < 0:
            raise InputError(f"padding must be >= 0, got {padding}")
        extent = hi - lo
        scale = float(max(np.abs(lo).max(), np.abs(hi).max(), extent.max()))
        if not h >= max(MIN_VOXEL_SIZE, MIN_VOXEL_REL * scale):
            raise InputError(
                f"voxel size {h:.3g} is too small for a box of {extent.max():.3g} units at "
                f"coordinates up to {scale:.3g} (at least {max(MIN_VOXEL_SIZE, MIN_VOXEL_REL * scale):.3g}); "
                f"use a lower resolution, a larger voxel size, or --scale")
        cells_f = np.maximum(np.ceil(extent / h - 1e-9), 1.0)  # float: no int64 overflow
        if float(np.prod(cells_f + 2 * padding)) > MAX_VOXELS:
            raise InputError(
                f"a grid of {'x'.join(f'{c:.3g}' for c in cells_f + 2 * padding)} voxels "
                f"(voxel size {h:.3g}) exceeds the limit of {MAX_VOXELS} voxels; use a lower "
                f"resolution or a larger voxel size")
        cells = cells_f.astype(np.int64)
        # Centre the lattice on the box so the slack is shared on both sides.
        slack = cells * h - extent
        origin = lo - slack / 2 - padding * h
        dims = cells + 2 * padding
        return cls(tuple(float(v) for v in origin), float(h), tuple(int(d) for d in dims))

    # -- index <-> position -------------------------------------------------------------
    @property
    def shape(self) -> tuple:
        return tuple(self.dims)

    @property
    def size(self) -> int:
        return int(np.prod(self.dims))

    @property
    def lower(self) -> np.ndarray:
        return np.asarray(self.origin, dtype=np.float64)

    @property
    def upper(self) -> np.ndarray:
        return self.lower + self.h * np.asarray(self.dims, dtype=np.float64)

    def to_voxel_units(self, points: np.ndarray) -> np.ndarray:
        """World positions (..., 3) -> continuous voxel coordinates (..., 3)."""
        return (np.asarray(points, dtype=np.float64) - self.lower) / self.h

    def ravel(self, ijk: np.ndarray) -> np.ndarray:
        """(..., 3) int voxel coordinates -> (...,) int64 linear indices."""
        ijk = np.asarray(ijk, dtype=np.int64)
        nx, ny, nz = self.dims
        return (ijk[..., 0] * ny + ijk[..., 1]) * nz + ijk[..., 2]

    def unravel(self, index: np.ndarray) -> np.ndarray:
        """(...,) linear indices -> (..., 3) int64 voxel coordinates."""
        index = np.asarray(index, dtype=np.int64)
        nx, ny, nz = self.dims
        k = index % nz
        j = (index // nz) % ny
        i = index // (ny * nz)
        return np.stack([i, j, k], axis=-1)

    def centers(self, index: np.ndarray) -> np.ndarray:
        """World positions (..., 3) of the centres of the voxels with these linear indices."""
        return self.lower + self.h * (self.unravel(index) + 0.5)

    def to_dict(self) -> dict:
        return {"origin": list(self.origin), "h": self.h, "dims": list(self.dims)}

    @classmethod
    def from_dict(cls, d: dict) -> "Grid":
        return cls(tuple(float(v) for v in d["origin"]), float(d["h"]), tuple(int(v) for v in d["dims"]))


def _check_box(lo, hi):
    lo = np.asarray(lo, dtype=np.float64).reshape(3)
    hi = np.asarray(hi, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise InputError("bounding box has NaN or infinite coordinates")
    if np.any(hi < lo):
        raise InputError(f"bounding box upper corner {hi.tolist()} is below its lower corner {lo.tolist()}")
    return lo, hi


def _check_count(value, name):
    try:
        ivalue = int(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be an integer, got {value!r}") from None
    if ivalue != value or ivalue < 1:
        raise InputError(f"{name} must be an integer >= 1, got {value!r}")
    return ivalue
