"""Phong shading and the radiometric conventions shared by every texture type.

Units (Blender's). A sun of strength E [W/m^2] lights a surface facing it with irradiance E;
a white Lambertian surface then has radiance E/pi. Colours are linear RGB.

The volume model. A voxel of edge h holding micro-surfaces of relative areas S_i = A_i / h^2
(docs/method.md#312-baking) is a medium whose extinction per unit path length *in voxel units* along a
ray that leaves toward direction V (unit, pointing at the eye or the light) is the projected
area density

    rho(V) = sum_i S_i max(0, N_i . V)         (a two-sided surface counts as +N and -N),

because a random facet of area A blocks a ray through a voxel of cross-section h^2 with
probability A |N.V| / h^2 (exp(-rho) per voxel length; exact for many small random facets).
The radiance it sends toward V, per unit path length in voxel units, is the projected area
facing V times each facet's Phong radiance:

    j(V, L) = sum_i S_i max(0, N_i . V) * L_i,
    L_i     = E_i max(0, N_i . L) * (Kd_i / pi + Ks_i (n_i + 2) / (2 pi) max(0, R_i . V)^n_i),

R_i the mirror of L about N_i, E_i the irradiance arriving at the voxel (light colour x
strength x transmittance toward the light). Integrating along a ray through a voxel where
both are constant over length l (voxel units) gives

    dL = T_in * j / rho * (1 - exp(-rho l)),     T_out = T_in * exp(-rho l).

This is the method's I_p = I_s S (Kd (N.-E)(N.L) + Ks (R.-E)^n) with I_s = E/pi, the
specular lobe normalised ((n+2)/2, so Ks is an albedo) and given the same projected-area
factor (N.-E) as the diffuse term: then a thick layer of facets all facing the eye and the
light shows exactly a facet's own radiance (j / rho = L_i), and a thin one shows it times
its coverage S (N.V) -- what Cycles shows for the same polygons. The method's own B formula
multiplies by rho once more; that would count the projected area twice (docs/method.md#57-radiometry).

Isotropic media (the classic texel, and the improved type's remainder) hold facets whose
normals are spread uniformly over the sphere: their density is S/4 for one-sided and S/2
for two-sided area (mean of max(0, cos) over the sphere is 1/4) and their diffuse emission
uses the mean of max(0, N.V) max(0, N.L) over the sphere, ((pi - t) cos t + sin t) / (6 pi)
with t the angle between V and L (1/6 when they coincide, 0 when opposite).
"""
from __future__ import annotations

import numpy as np

INV_PI = 1.0 / np.pi


def phong_radiance(ndotl, rdotv, kd, ks, n, irradiance):
    """Radiance leaving a facet, (..., 3): ``irradiance`` (..., 3) arriving, cosines (...,)."""
    ndotl = np.maximum(ndotl, 0.0)
    spec = ks * (n + 2.0) * (0.5 * INV_PI) * np.power(np.maximum(rdotv, 0.0), n)
    return irradiance * (ndotl[..., None] * (kd * INV_PI + spec[..., None]))


def facet_emission(S, ndotv, ndotl, ldotv, kd, ks, n, irradiance):
    """``S max(0, N.V) L_facet`` (..., 3) for facets with cosines ``ndotv``, ``ndotl`` and
    ``ldotv = L.V``; zero unless the facet faces both the eye and the light."""
    lit = (ndotv > 0) & (ndotl > 0)
    rdotv = 2.0 * ndotl * ndotv - ldotv
    rad = phong_radiance(ndotl, rdotv, kd, ks, n, irradiance)
    return np.where(lit[..., None], (S * np.maximum(ndotv, 0.0))[..., None] * rad, 0.0)


def isotropic_phase(ldotv):
    """Mean over uniformly spread unit normals N of max(0, N.V) max(0, N.L)."""
    c = np.clip(ldotv, -1.0, 1.0)
    t = np.arccos(c)
    return ((np.pi - t) * c + np.sin(t)) / (6.0 * np.pi)


def isotropic_emission(S, ldotv, kd, irradiance):
    """Diffuse emission of one-sided area ``S`` with uniformly spread normals, (..., 3)."""
    return irradiance * kd * (S * INV_PI * isotropic_phase(ldotv))[..., None]


def safe_normalize(v, axis=-1):
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.where(n > 0, n, 1.0)
