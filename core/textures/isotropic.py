"""The isotropic baseline: Kajiya & Kay's scalar texel, the yardstick for what direction buys.

Per voxel: the one-sided-equivalent micro-surface area S (a two-sided piece counts twice, as
+N and -N) and one S-weighted material. Density is S/4 in every direction (sub-polygon area
/ 2 for two-sided geometry: the mean |cos|); shading treats the normals as spread uniformly
(core.shading.isotropic_emission). Specular is left out: a lobe averaged over uniform normals
is nearly flat and Ks is small for foliage.
"""
from __future__ import annotations

import numpy as np

from .. import colorspace, quantize as q
from ..shading import isotropic_emission
from ..surfels import Surfels
from .base import Texture, segment_starts, sum_by, weighted_mean


class IsotropicTexture(Texture):
    kind = "isotropic"
    def __init__(self, grid, voxels, params, S, kd, ks, n):
        super().__init__(grid, voxels, params)
        self.S, self.kd, self.ks, self.n = S, kd, ks, n

    @classmethod
    def register(cls, surfels: Surfels, grid, params) -> "IsotropicTexture":
        starts = segment_starts(surfels.voxel)
        voxels = surfels.voxel[starts]
        owner = np.repeat(np.arange(len(starts)), np.diff(np.append(starts, len(surfels))))
        sides = np.where(surfels.two_sided, 2.0, 1.0)
        S_eq = surfels.S * sides
        kd_mean = np.where(surfels.two_sided[:, None], 0.5 * (surfels.kd + surfels.kd_back), surfels.kd)
        V = len(voxels)
        S = sum_by(owner, S_eq, V)
        kd = weighted_mean(S, sum_by(owner, S_eq[:, None] * kd_mean, V))
        ks = weighted_mean(S, sum_by(owner, S_eq * surfels.ks, V))
        n = weighted_mean(S, sum_by(owner, S_eq * surfels.n, V))
        return cls(grid, voxels, params, S, kd, ks, n)

    @property
    def n_points(self):
        return 0

    def density(self, dirs):
        return np.repeat((self.S / 4.0)[:, None], len(dirs), axis=1)

    def density_at(self, dirs):
        return self.S / 4.0

    def radiance(self, view, light, irradiance, specular=True):  # (diffuse only)
        ldotv = np.einsum("vk,vk->v", light, view)
        return isotropic_emission(self.S, ldotv, self.kd, irradiance)

    def ambient(self, view, world):
        return (self.S / 4.0)[:, None] * self.kd * np.asarray(world, dtype=np.float64)

    def isotropic_density(self):
        return self.S / 4.0

    def mean_color(self):
        return self.kd

    def to_arrays(self):
        return {"S": self.S.astype(np.float32), "kd": colorspace.encode8(self.kd),
                "ks": q.unorm_encode(np.clip(self.ks, 0, 1), 8), "n": q.to_float16(self.n)}

    @classmethod
    def from_arrays(cls, grid, voxels, arrays, params):
        return cls(grid, voxels, params, arrays["S"].astype(np.float64),
                   colorspace.decode8(arrays["kd"]),
                   q.unorm_decode(arrays["ks"], 8, np.float64), q.from_float16(arrays["n"], np.float64))
