"""The basic type (docs/method.md#31-the-basic-type): a density sphere and a shading sphere of fixed directions.

Registration. Two-sided surfels become two one-sided micro-surfaces (+N front colour, -N
back colour; method notes). Density sphere: rho_p = sum S max(0, N.N_p) for every direction
p. Shading sphere: each micro-surface is spread over the directions with the weights that
interpolate density, u_p(N) = max(0, N.N_p)^m / sum_q max(0, N.N_q)^m, which sums S u_p and
S u_p-weighted Kd, Ks, n per direction (with the 6 axes and their m = 2 a normal on a direction
stays whole on it).

Density toward any V interpolates the sphere with normalised weights (method note):
rho(V) = sum rho_i w_i / sum w_i, w_i = max(0, V.N_i)^m. ``DEFAULT_M`` holds the m measured
to minimise the density-weighted relative interpolation error against the exact projected area on the
sample tree at 50^3 (``bench/basic_m.py`` re-measures it; table in docs/method.md#55-interpolation-exponent-m-basic-type); other N use
the rule m = c N (m ~ 1 / spacing^2) fitted to that table.

Emission toward V is that density times the mean radiance of the shading sphere's facets as
seen from V (each weighted by its projected area S_p max(0, N_p.V)), so density and emission
describe the same micro-surfaces: wherever the interpolated density is not zero some facet
of the spread faces V (a normal N with N.N_p > 0 feeds both rho_p and the facet at N_p). The
earlier snapping of each normal to its nearest direction left horizontal flakes black from
the side: with no direction on the z axis, the snapped facets of +-Z were never lit and seen
at once there, while the interpolated density was not zero.
"""
from __future__ import annotations

import numpy as np

from .. import colorspace, quantize as q
from ..directions import direction_set
from ..shading import facet_emission
from ..surfels import Surfels
from .base import Texture, segment_starts, weighted_mean

#: Interpolation exponent m per direction count, measured by ``bench/basic_m.py``: the m of
#: the sweep 1..96 with the least density-weighted relative error sum|rho_interp - rho_exact| /
#: sum rho_exact against the exact projected area (improved type, all points), over 500
#: random directions in all 30,255 active voxels of the sample tree at 50^3 (docs/method.md, 5.5).
DEFAULT_M = {6: 2.0, 14: 6.0, 24: 12.0, 26: 12.0, 42: 24.0, 162: 64.0}

#: Micro-surfaces processed per block when projecting onto the sphere (bounds memory).
BLOCK = 1 << 17


def default_m(n_dirs: int) -> float:
    """m for ``n_dirs`` directions: the measured table, else the rule m = c * N.

    The lobe max(0, cos)^m has angular width ~ 1/sqrt(m); it should match the spacing of the
    points, which goes as 1/sqrt(N), so m grows linearly with N. c is the geometric mean of
    m / N over the table (0.44 for the table above; the measured m / N lie in 0.33..0.57).
    """
    if n_dirs in DEFAULT_M:
        return DEFAULT_M[n_dirs]
    c = float(np.exp(np.mean([np.log(m / n) for n, m in DEFAULT_M.items()])))
    return float(max(1.0, c * n_dirs))


def spread_weights(cos_pos: np.ndarray, m: float) -> np.ndarray:
    """(M, D) shares of each micro-surface per direction from its clamped cosines (M, D): the
    density's interpolation weights max(0, N.N_p)^m, normalised (a normal lies within 90
    degrees of some direction of every set, so the sum is positive)."""
    w = np.power(cos_pos, m)
    return w / w.sum(axis=1, keepdims=True)


class BasicTexture(Texture):
    kind = "basic"
    def __init__(self, grid, voxels, params, dirs, m, rho, S, kd, ks, n):
        super().__init__(grid, voxels, params)
        self.dirs = dirs  # (D, 3)
        self.m = float(m)
        self.rho = rho  # (V, D) density sphere
        self.S, self.kd, self.ks, self.n = S, kd, ks, n  # shading sphere (V, D), (V, D, 3) ...

    @classmethod
    def register(cls, surfels: Surfels, grid, params, n_dirs: int = 24, m: float | None = None):
        dirs = direction_set(n_dirs)
        m = default_m(n_dirs) if m is None else float(m)
        vox, S, normal, kd, ks, n = surfels.micro_surfaces()
        starts = segment_starts(vox)
        voxels = vox[starts]
        V, D = len(voxels), len(dirs)
        owner = np.repeat(np.arange(V), np.diff(np.append(starts, len(vox))))
        rho = np.zeros((V, D))
        sums = np.zeros((6, V, D))  # S, S kd (3), S ks, S n: the shading sphere
        for b in range(0, len(vox), BLOCK):
            sl = slice(b, b + BLOCK)
            c = np.maximum(normal[sl] @ dirs.T, 0.0)
            own = owner[sl]
            seg = segment_starts(own)
            rows = own[seg]
            w = S[sl, None] * c
            rho[rows] += np.add.reduceat(w, seg, axis=0)
            u = spread_weights(c, m)
            su = S[sl, None] * u
            sums[0, rows] += np.add.reduceat(su, seg, axis=0)
            for k, values in enumerate((kd[sl, 0], kd[sl, 1], kd[sl, 2], ks[sl], n[sl])):
                sums[k + 1, rows] += np.add.reduceat(su * values[:, None], seg, axis=0)
        sS = sums[0]
        skd = np.moveaxis(sums[1:4], 0, -1)
        return cls(grid, voxels, dict(params, m=m), dirs, m, rho, sS,
                   weighted_mean(sS, skd), weighted_mean(sS, sums[4]), weighted_mean(sS, sums[5]))

    @property
    def n_points(self):
        return int(self.rho.size)

    def _weights(self, c):
        return np.power(np.maximum(c, 0.0), self.m)

    def density(self, dirs):
        w = self._weights(np.asarray(dirs, dtype=np.float64) @ self.dirs.T)  # (Q, D)
        return (self.rho @ w.T) / w.sum(axis=1)[None, :]

    def density_at(self, dirs):
        w = self._weights(dirs @ self.dirs.T)  # (V, D)
        return np.einsum("vd,vd->v", self.rho, w) / w.sum(axis=1)

    def _seen(self, view):
        """(cosines (V, D), density toward view / projected area of the shading facets (V,)):
        the factor that turns the facets' emission into the density's (module docstring)."""
        cv = view @ self.dirs.T
        seen = np.einsum("vd,vd->v", self.S, np.maximum(cv, 0.0))
        scale = self.density_at(view) / np.where(seen > 0, seen, 1.0)
        return cv, np.where(seen > 0, scale, 0.0)

    def radiance(self, view, light, irradiance, specular=True):
        cv, scale = self._seen(view)
        cl = light @ self.dirs.T
        ldotv = np.einsum("vk,vk->v", light, view)[:, None]
        ks = self.ks if specular else 0.0
        e = facet_emission(self.S, cv, cl, ldotv, self.kd, ks, self.n, irradiance[:, None, :])
        return e.sum(axis=1) * scale[:, None]

    def ambient(self, view, world):
        cv, scale = self._seen(view)
        e = np.einsum("vd,vdc->vc", self.S * np.maximum(cv, 0.0), self.kd)
        return e * (scale[:, None] * np.asarray(world, dtype=np.float64))

    def isotropic_density(self):
        return self.S.sum(axis=1) / 4.0

    def mean_color(self):
        tot = self.S.sum(axis=1)
        return weighted_mean(tot, np.einsum("vd,vdc->vc", self.S, self.kd))

    def to_arrays(self):
        return {"dirs": self.dirs.astype(np.float64), "rho": q.to_float16(self.rho),
                "S": q.to_float16(self.S), "kd": colorspace.encode8(self.kd),
                "ks": q.unorm_encode(np.clip(self.ks, 0, 1), 8), "n": q.to_float16(self.n)}

    @classmethod
    def from_arrays(cls, grid, voxels, a, params):
        f64 = np.float64
        return cls(grid, voxels, params, a["dirs"].astype(f64), params["m"],
                   q.from_float16(a["rho"], f64), q.from_float16(a["S"], f64),
                   colorspace.decode8(a["kd"]), q.unorm_decode(a["ks"], 8, f64),
                   q.from_float16(a["n"], f64))
