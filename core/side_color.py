"""A voxel's colour as seen from a direction, for renderers with one colour per voxel
(Blender's Volume object in Cycles): each channel c of the mean colour times
1 + g_c (k . v), v the unit direction toward the eye, k a per-voxel vector and g a per-voxel
gain per channel (six float grids, ``GRIDS``).

Why. A leaf with a dark front and a pale back shows the side it turns to the eye: the ray
marcher shades each point with the colour of the side it sees (core.shading), a volume's one
colour per voxel is the mean of both sides (the sample tree's Volume was 20-30 % off its
preview in mean colour).

Fit. The colour the eye sees from v is the projected-area-weighted mean of the sides facing
it, C(v) = sum_i S_i |n_i . v| kd_i(side) / rho(v). Per channel, k_c is the least-squares fit
of C_c(v) / mean_c - 1 by k_c . v over the sphere, weighted by the voxel's projected area
rho(v) (what a ray meets), in closed form (up to the common factor pi/2):

    (sum_i a_i S_i (I + n_i n_i^T) + (2/3) rS I) k_c = (4/3) sum_i S_i n_i d_ic / mean_c

(a two-sided point: a = 1, d = kd - kd_back; a one-sided one, visible from its front only:
a = 1/2, d = kd - mean, so a voxel of one colour gets k = 0; the remainder rS is isotropic).
One two-sided point gives k_c = (4/3) (f_c - b_c) / (f_c + b_c) n. Stored: k, the same fit of
the luminance, and g_c = k_c . k / k . k, the channels' share of it (six grids, not nine).
"""
from __future__ import annotations

import numpy as np

#: Rec. 709 luminance of linear RGB.
LUMA = np.array([0.2126, 0.7152, 0.0722])
#: The grids' names: k's components, then the gains g of the three channels.
GRIDS = ("side_x", "side_y", "side_z", "side_r", "side_g", "side_b")


def side_terms(texture) -> tuple:
    """((V, 3) k, (V, 3) g) of each voxel; zero for textures without per-point colours (the
    isotropic and basic types) and for voxels of one colour (only voxels holding a point
    whose sides differ, or a one-sided point of another colour than the voxel's mean, are
    solved: on assets whose cards have one colour both sides, none)."""
    V = int(texture.n_voxels)
    k, g = np.zeros((V, 3)), np.zeros((V, 3))
    if getattr(texture, "offsets", None) is None or V == 0:
        return k, g
    offsets = np.asarray(texture.offsets)
    owner, two = texture.owner, texture.two_sided
    d = texture.kd - texture.kd_back  # kd_back is kd on one-sided points
    mean = None
    if not two.all():
        mean = np.asarray(texture.mean_color(), dtype=np.float64)
        one = ~two
        d[one] = texture.kd[one] - mean[owner[one]]
    hit = np.zeros(V, dtype=bool)
    hit[owner[np.any(d != 0.0, axis=1)]] = True
    vox = np.flatnonzero(hit)
    if len(vox) == 0:
        return k, g
    if mean is None:
        mean = np.asarray(texture.mean_color(), dtype=np.float64)
    counts = np.diff(offsets)[vox]
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    pts = np.repeat(offsets[:-1][vox] - starts, counts) + np.arange(counts.sum())
    n, S = texture.normal[pts], texture.S[pts]
    a = np.where(two[pts], S, 0.5 * S)
    nx, ny, nz = np.ascontiguousarray(n.T)
    sd = (S[:, None] * d[pts]).T  # (3 channels, P)
    rows = np.stack([a * nx * nx, a * ny * ny, a * nz * nz, a * nx * ny, a * nx * nz, a * ny * nz,
                     a, *(sd * nx), *(sd * ny), *(sd * nz)])  # (16, P): reduceat along rows
    sums = np.add.reduceat(rows, starts, axis=1)  # (16, W): every solved voxel has points
    iso = sums[6] + (2.0 / 3.0) * np.asarray(texture.rS, dtype=np.float64)[vox]
    a_, b_, c_ = sums[0] + iso, sums[1] + iso, sums[2] + iso
    d_, e_, f_ = sums[3], sums[4], sums[5]  # M = [[a d e] [d b f] [e f c]]
    adj = np.stack([b_ * c_ - f_ * f_, e_ * f_ - d_ * c_, d_ * f_ - e_ * b_,
                    a_ * c_ - e_ * e_, d_ * e_ - a_ * f_, a_ * b_ - d_ * d_])
    det = a_ * adj[0] + d_ * adj[1] + e_ * adj[2]  # M >= iso I: > 0 unless iso is
    # a voxel whose stored areas are all 0 (the sidecar's quantised S of a point of ~1e-10
    # area: decorativePlant at 50^3, read back from its .a3t) sees no side: k = 0
    solid = det > 0
    det = np.where(solid, det, 1.0)
    rx, ry, rz = sums[7:10], sums[10:13], sums[13:16]  # (3 channels, W) each
    mc = mean[vox].T  # (3, W)
    scale = (4.0 / 3.0) / det / np.where(mc > 0, mc, 1.0)  # (3, W)
    kc = np.stack([adj[0] * rx + adj[1] * ry + adj[2] * rz,
                   adj[1] * rx + adj[3] * ry + adj[4] * rz,
                   adj[2] * rx + adj[4] * ry + adj[5] * rz]) * scale  # (xyz, channel, W)
    wy = mc * LUMA[:, None]  # the luminance ratio's k: channels weighted by mean_c Y_c
    wy /= np.where(wy.sum(axis=0) > 0, wy.sum(axis=0), 1.0)
    ky = np.einsum("kcw,cw->kw", kc, wy)
    kk = np.einsum("kw,kw->w", ky, ky)
    gw = np.einsum("kcw,kw->cw", kc, ky) / np.where(kk > 0, kk, 1.0)
    gw[:, kk <= 0] = 0.0
    ky[:, ~solid], gw[:, ~solid] = 0.0, 0.0
    k[vox], g[vox] = ky.T, gw.T
    return k, g


def side_grids(texture) -> dict:
    """{name: (V,) float32} for ``GRIDS``."""
    k, g = side_terms(texture)
    vals = np.concatenate([k, g], axis=1).astype(np.float32)
    return {name: np.ascontiguousarray(vals[:, j]) for j, name in enumerate(GRIDS)}
