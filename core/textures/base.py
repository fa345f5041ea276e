"""What every texture type shares: the interface the renderer and the store use.

Direction arguments are unit vectors pointing *away* from the voxel: toward the eye
(``view``, the method's -E) or toward the light (``light``, the method's L). See
core.shading for the units of density and radiance.
"""
from __future__ import annotations

import numpy as np

from ..grid import Grid


class Texture:
    kind = ""
    #: What ``to_arrays`` stores, and ``from_arrays`` may rely on, is core.schema's table.

    def __init__(self, grid: Grid, voxels: np.ndarray, params: dict):
        self.grid = grid
        self.voxels = np.asarray(voxels, dtype=np.int64)  # (V,) sorted linear indices
        self.params = dict(params)
        #: core.sheets.VoxelSheets or None: which share of each voxel's density belongs to one
        #: continuous surface, for the renderer's sheet correction; baked on request
        self.sheets = None
        #: core.correlation.VoxelCorrelation or None (the plain model): each voxel's own
        #: clumping per direction pair, for the renderer's default model; baked by default
        self.correlation = None

    @property
    def n_voxels(self) -> int:
        return int(len(self.voxels))

    @property
    def n_points(self) -> int:
        """Direction samples stored in all (sphere points or registered normals)."""
        raise NotImplementedError

    # -- evaluation -----------------------------------------------------------------------
    def density(self, dirs: np.ndarray) -> np.ndarray:
        """(Q, 3) directions shared by all voxels -> (V, Q) projected-area density."""
        raise NotImplementedError

    def density_at(self, dirs: np.ndarray) -> np.ndarray:
        """(V, 3) one direction per voxel -> (V,) projected-area density."""
        raise NotImplementedError

    def radiance(self, view: np.ndarray, light: np.ndarray, irradiance: np.ndarray,
                 specular: bool = True) -> np.ndarray:
        """(V, 3) RGB emitted toward ``view`` per unit voxel length, lit from ``light`` with
        ``irradiance`` (V, 3) (already attenuated on its way to the voxel); ``specular=False``:
        the diffuse part only (what weighs the world's directions, core.render)."""
        raise NotImplementedError

    def ambient(self, view: np.ndarray, world: np.ndarray) -> np.ndarray:
        """(V, 3) diffuse emission toward ``view`` under a uniform environment of radiance
        ``world`` (3,): each facet facing the eye reflects Kd * world."""
        raise NotImplementedError

    def isotropic_density(self) -> np.ndarray:
        """(V,) direction-averaged density (what a scalar VDB grid shows)."""
        raise NotImplementedError

    def mean_color(self) -> np.ndarray:
        """(V, 3) S-weighted mean diffuse colour."""
        raise NotImplementedError

    # -- storage --------------------------------------------------------------------------
    def to_arrays(self) -> dict:
        """The per-voxel payload in compact dtypes; record i belongs to voxels[i]."""
        raise NotImplementedError

    @classmethod
    def from_arrays(cls, grid: Grid, voxels: np.ndarray, arrays: dict, params: dict) -> "Texture":
        raise NotImplementedError

    def nbytes(self) -> int:
        """Bytes of the compact payload (before file compression)."""
        return int(sum(a.nbytes for a in self.to_arrays().values()) + self.voxels.nbytes)


def segment_starts(sorted_keys: np.ndarray) -> np.ndarray:
    """Start index of each run of equal values in a sorted (M,) array."""
    if len(sorted_keys) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.concatenate([[0], np.flatnonzero(sorted_keys[1:] != sorted_keys[:-1]) + 1])


def owners(offsets: np.ndarray) -> np.ndarray:
    """(P,) owning record of each point of a ragged layout with (V+1,) offsets."""
    return np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))


def sum_by(owner: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Per-owner sums of (P,) or (P, C) values -> (n,) or (n, C)."""
    if values.ndim == 1:
        return np.bincount(owner, weights=values, minlength=n)
    return np.stack([np.bincount(owner, weights=values[:, c], minlength=n)
                     for c in range(values.shape[1])], axis=1)


def weighted_mean(total_weight: np.ndarray, weighted_sum: np.ndarray) -> np.ndarray:
    w = np.where(total_weight > 0, total_weight, 1.0)
    return weighted_sum / (w[..., None] if weighted_sum.ndim > total_weight.ndim else w)
