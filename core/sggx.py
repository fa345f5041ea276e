"""A per-voxel SGGX matrix fitted to a texture's projected-area density, for renderers that
take a volume (Blender's Volume object in Cycles, through the add-on's OSL shader).

SGGX (Heitz, Dupuy, Crassin, Dachsbacher 2015, "The SGGX microflake distribution") describes
a voxel's facets by a symmetric positive semi-definite 3x3 matrix S; their projected area
toward a unit direction w is sigma(w) = sqrt(w^T S w). It is exact for facets of one
orientation n (S = (area n)(area n)^T: sigma = area |n.w|) and for uniformly spread ones
(S = c^2 I), and in between a smooth approximation with 6 numbers per voxel, whatever the
texture type holds.

Fit. sigma^2 is linear in the six entries of S, so each voxel's S is the least-squares fit
of w_q^T S w_q to rho(w_q)^2 over a fixed set of directions (``FIT_DIRECTIONS``, a Fibonacci
sphere): one (Q, 6) pseudo-inverse for all voxels. The fit may come out indefinite; negative
eigenvalues are clamped to zero (sigma must be real). sigma is centrally symmetric, so a
one-sided voxel's rho(w) and rho(-w) are fitted by their mean square.

Units: rho and sigma are per voxel length, like every density in the core (core.shading);
world extinction is gamma * sigma / h.

Grids (``volume_grids``): six float grids ``sggx_xx``, ``sggx_yy``, ``sggx_zz``, ``sggx_xy``,
``sggx_xz``, ``sggx_yz`` (the entries of S), written beside core.vdb's base grids. S is
quadratic in the density, so a deterministic trilinear blend with empty space would give
sqrt(t) sigma; Cycles' volume lookups are stochastic (each picks one voxel with the trilinear
weights), so the expected sigma is the blend of the voxels' sigma. Storing S / d and d (each
linear in the density) was tried: each lookup picks its voxel independently, sqrt(d_i A_j)
mixes voxels and is biased low (horizontal flakes from the top: coverage -6.7 % against the
polygons, +0.5 % with S). Not two vector grids: Blender
hands Cycles a vector grid of a non-standard name as one float, the mean of its components
(measured with bpy 5.0.1: a (0, 0, 0.25) grid reads 0.083 in every component, from OSL and SVM
alike), while float grids read exactly.
"""
from __future__ import annotations

import numpy as np

from .directions import direction_set
from .jobs import map_blocks

#: Directions the fit matches rho over (a Fibonacci sphere). Sample tree at 50^3, relative L1
#: error of sigma on 500 other directions: 14 -> 5.6 %, 24 -> 4.7 %, 32 -> 4.6 %, 64 -> 4.6 %
#: (the isotropic density: 30 %).
FIT_DIRECTIONS = 32
#: Voxels evaluated together for the improved type (bounds the (points, directions) array).
FIT_BLOCK = 1 << 13
#: The grids' names, in the order of the six entries.
GRIDS = ("sggx_xx", "sggx_yy", "sggx_zz", "sggx_xy", "sggx_xz", "sggx_yz")


def design(dirs: np.ndarray) -> np.ndarray:
    """(Q, 6) rows (x^2, y^2, z^2, 2xy, 2xz, 2yz): w^T S w = row . (Sxx, Syy, Szz, Sxy, Sxz, Syz)."""
    x, y, z = (np.asarray(dirs, dtype=np.float64)[:, k] for k in range(3))
    return np.stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z], axis=1)


def fit(rho: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(V, Q) densities over (Q, 3) directions -> (V, 6) PSD SGGX entries (least squares on
    sigma^2, negative eigenvalues clamped to 0)."""
    pinv = np.linalg.pinv(design(dirs))  # (6, Q)
    s = np.asarray(rho, dtype=np.float64) ** 2 @ pinv.T
    return project_psd(s)


def to_matrices(s: np.ndarray) -> np.ndarray:
    m = np.empty(s.shape[:-1] + (3, 3))
    for (i, j), k in (((0, 0), 0), ((1, 1), 1), ((2, 2), 2), ((0, 1), 3), ((0, 2), 4), ((1, 2), 5)):
        m[..., i, j] = m[..., j, i] = s[..., k]
    return m


def project_psd(s: np.ndarray) -> np.ndarray:
    """(V, 6) symmetric entries -> the nearest PSD matrices' entries (eigenvalues >= 0)."""
    if len(s) == 0:
        return np.zeros((0, 6))
    lam, vec = np.linalg.eigh(to_matrices(s))
    m = np.einsum("vij,vj,vkj->vik", vec, np.maximum(lam, 0.0), vec)
    return np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], m[:, 0, 1], m[:, 0, 2], m[:, 1, 2]], axis=1)


def sigma(s: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(V, 6) SGGX entries, (Q, 3) unit directions -> (V, Q) projected-area density."""
    return np.sqrt(np.maximum(s @ design(dirs).T, 0.0))


def sigma_max(s: np.ndarray) -> np.ndarray:
    """(V,) largest sigma over all directions: sqrt of the largest eigenvalue."""
    if len(s) == 0:
        return np.zeros(0)
    return np.sqrt(np.maximum(np.linalg.eigvalsh(to_matrices(s))[:, -1], 0.0))


def _improved_block_density(texture, dirs, a, b):
    """(b - a, Q) density of the improved texture's voxels a..b-1 (its points are voxel-sorted:
    offsets[a]..offsets[b]), in the (Q, points) layout: reduceat along the contiguous axis is
    several times faster."""
    offsets = texture.offsets
    pa, pb = int(offsets[a]), int(offsets[b])
    c = dirs @ texture.normal[pa:pb].T
    two = texture.two_sided[pa:pb]
    if two.all():
        np.abs(c, out=c)
    else:
        c = np.where(two, np.abs(c), np.maximum(c, 0.0))
    c *= texture.S[pa:pb]
    out = np.zeros((len(dirs), b - a))
    local = offsets[a:b] - pa
    nonempty = np.diff(offsets[a:b + 1]) > 0
    if nonempty.any():
        out[:, nonempty] = np.add.reduceat(c, local[nonempty], axis=1)
    return out.T + (texture.rS[a:b] / 4.0)[:, None]


def texture_density(texture, dirs: np.ndarray) -> np.ndarray:
    """(V, Q) ``texture.density(dirs)``, in blocks of voxels for the improved type (its
    per-point (P, Q) array would not fit in memory for large bakes)."""
    dirs = np.asarray(dirs, dtype=np.float64)
    if getattr(texture, "offsets", None) is None:
        return np.asarray(texture.density(dirs), dtype=np.float64)
    parts = map_blocks(lambda a, b: _improved_block_density(texture, dirs, a, b),
                       texture.n_voxels, FIT_BLOCK)
    return np.concatenate(parts) if parts else np.zeros((0, len(dirs)))


def fit_texture(texture, n_dirs: int = FIT_DIRECTIONS) -> np.ndarray:
    """(V, 6) SGGX entries fitted to ``texture``'s density (voxel units); the improved type is
    fitted in blocks of ``FIT_BLOCK`` voxels, so the fit's temporaries (~1 kB a voxel) stay
    small beside the bake's own peak."""
    dirs = direction_set(n_dirs)
    if getattr(texture, "offsets", None) is None:
        return fit(texture_density(texture, dirs), dirs)
    parts = map_blocks(lambda a, b: fit(_improved_block_density(texture, dirs, a, b), dirs),
                       texture.n_voxels, FIT_BLOCK)
    return np.concatenate(parts) if parts else np.zeros((0, 6))


def volume_grids(texture, n_dirs: int = FIT_DIRECTIONS) -> dict:
    """The extra VDB grids of the directional material: {name: (V,) float32} for ``GRIDS``.
    A texture without ``density(dirs)`` (core.store's protocol needs only the isotropic
    density) gets S = d^2 I: its isotropic density d in every direction."""
    if hasattr(texture, "density"):
        s = fit_texture(texture, n_dirs).astype(np.float32)
    else:
        d2 = np.asarray(texture.isotropic_density(), dtype=np.float64) ** 2
        s = np.zeros((len(d2), 6), dtype=np.float32)
        s[:, :3] = d2[:, None]
    return {name: np.ascontiguousarray(s[:, k]) for k, name in enumerate(GRIDS)}


def fit_error(texture, s: np.ndarray, n_dirs: int = 500) -> float:
    """Density-weighted relative L1 error of sigma against rho over ``n_dirs`` directions
    other than the fit's: sum |sigma - rho| / sum rho."""
    dirs = direction_set(n_dirs)
    rho = texture_density(texture, dirs)
    return float(np.abs(sigma(s, dirs) - rho).sum() / max(rho.sum(), 1e-300))
