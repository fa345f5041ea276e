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

from . import side_color
from .directions import direction_set
from .jobs import map_blocks

#: Directions the fit matches rho over (a Fibonacci sphere). Sample tree at 50^3, relative L1
#: error of sigma on 500 other directions: 14 -> 5.6 %, 24 -> 4.7 %, 32 -> 4.6 %, 64 -> 4.6 %
#: (the isotropic density: 30 %).
FIT_DIRECTIONS = 32
#: Voxels evaluated together for the improved type (bounds the (points, directions) array).
FIT_BLOCK = 1 << 13
#: A voxel's points count as one axis (S in closed form, ``_rank_one``) when their aligned area
#: vectors' sum is at least 1 - this of their total: normals within ~2 deg (1 - cos ~ e^2/8 for
#: two of equal area); |a.d| + |b.d| then differs from |(a + b).d| only in a band of that
#: width around their common plane. Bush at 128^3: 1e-8 -> 13 % of the voxels, 1e-4 -> 60 %.
RANK_ONE_SLACK = 1e-4
#: The grids' names, in the order of the six entries: exactly the keys ``volume_grids``
#: returns (core.directional_vdb checks a derived file carries them all).
GRIDS = ("sggx_xx", "sggx_yy", "sggx_zz", "sggx_xy", "sggx_xz", "sggx_yz")
#: Every extra grid of the Directional material (``volume_grids``): S, then the colour's
#: dependence on the side the eye sees (core.side_color).
VOLUME_GRIDS = GRIDS + side_color.GRIDS


def design(dirs: np.ndarray) -> np.ndarray:
    """(Q, 6) rows (x^2, y^2, z^2, 2xy, 2xz, 2yz): w^T S w = row . (Sxx, Syy, Szz, Sxy, Sxz, Syz)."""
    x, y, z = (np.asarray(dirs, dtype=np.float64)[:, k] for k in range(3))
    return np.stack([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z], axis=1)


def fit(rho: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(V, Q) densities over (Q, 3) directions -> (V, 6) PSD SGGX entries (least squares on
    sigma^2, negative eigenvalues clamped to 0)."""
    rho = np.asarray(rho, dtype=np.float64)
    return project_psd((rho * rho) @ _pinv(dirs).T)


def _pinv(dirs: np.ndarray) -> np.ndarray:
    """(6, Q) pseudo-inverse of the design matrix, computed once per direction set."""
    dirs = np.asarray(dirs, dtype=np.float64)
    key = dirs.tobytes()
    p = _PINV.get(key)
    if p is None:
        p = _PINV[key] = np.linalg.pinv(design(dirs))
    return p


_PINV: dict = {}


def to_matrices(s: np.ndarray) -> np.ndarray:
    m = np.empty(s.shape[:-1] + (3, 3))
    for (i, j), k in (((0, 0), 0), ((1, 1), 1), ((2, 2), 2), ((0, 1), 3), ((0, 2), 4), ((1, 2), 5)):
        m[..., i, j] = m[..., j, i] = s[..., k]
    return m


def _eigenvalues(s: np.ndarray) -> np.ndarray:
    """(V, 6) symmetric entries -> (V, 3) ascending eigenvalues, in closed form (the
    trigonometric solution of the characteristic cubic; batched eigh costs ~2 us a matrix)."""
    a, b, c, d, e, f = s.T
    q = (a + b + c) / 3.0
    p1 = d * d + e * e + f * f
    aq, bq, cq = a - q, b - q, c - q
    p = np.sqrt((aq * aq + bq * bq + cq * cq + 2.0 * p1) / 6.0)
    safe = np.where(p > 0, p, 1.0)
    # det((S - qI) / p) / 2, clipped: rounding may push it just past +-1
    det = aq * (bq * cq - f * f) - d * (d * cq - f * e) + e * (d * f - bq * e)
    r = np.clip(det / (2.0 * safe ** 3), -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    hi = q + 2.0 * p * np.cos(phi)
    lo = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    return np.stack([lo, 3.0 * q - hi - lo, hi], axis=1)


#: A closed-form eigenvector whose cross product is this small against |S - lam I|^2 is
#: ill-conditioned (a near-repeated eigenvalue): those few matrices go to eigh.
_CROSS_MIN = 1e-6


def _eigenvector(s: np.ndarray, lam: np.ndarray):
    """(V, 6) entries, (V,) eigenvalues -> ((V, 3) unit eigenvectors, (V,) well-conditioned):
    the largest cross product of two rows of S - lam I (each orthogonal to the null space)."""
    a, b, c, d, e, f = s.T
    a, b, c = a - lam, b - lam, c - lam
    # rows r0 = (a, d, e), r1 = (d, b, f), r2 = (e, f, c)
    cands = np.stack([np.stack([d * f - e * b, e * d - a * f, a * b - d * d], axis=1),   # r0 x r1
                      np.stack([d * c - e * f, e * e - a * c, a * f - d * e], axis=1),   # r0 x r2
                      np.stack([b * c - f * f, f * e - d * c, d * f - b * e], axis=1)],  # r1 x r2
                     axis=1)  # (V, 3, 3)
    n2 = (cands * cands).sum(axis=2)
    best = np.argmax(n2, axis=1)
    rows = np.arange(len(s))
    v, n2b = cands[rows, best], n2[rows, best]
    scale = a * a + b * b + c * c + 2.0 * (d * d + e * e + f * f)
    good = n2b > _CROSS_MIN * scale * scale
    return v / np.sqrt(np.where(n2b > 0, n2b, 1.0))[:, None], good


def _outer(v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(V, 6) entries of w v v^T."""
    x, y, z = v.T
    return w[:, None] * np.stack([x * x, y * y, z * z, x * y, x * z, y * z], axis=1)


def project_psd(s: np.ndarray) -> np.ndarray:
    """(V, 6) symmetric entries -> the nearest PSD matrices' entries (eigenvalues >= 0).

    Only the matrices with a negative eigenvalue change (on the sample tree ~40 %): one
    negative eigenvalue lam1 removes lam1 v1 v1^T, two keep lam3 v3 v3^T, three give 0, with
    the eigenvalues and vectors in closed form; the rare ill-conditioned ones go to eigh."""
    s = np.array(s, dtype=np.float64).reshape(-1, 6)
    if len(s) == 0:
        return s
    # Sylvester: PSD iff every principal minor is >= 0 -- a cheap filter; the eigenvalues
    # of the rest decide
    a, b, c, d, e, f = s.T
    psd = ((a >= 0) & (b >= 0) & (c >= 0) & (a * b >= d * d) & (a * c >= e * e) & (b * c >= f * f)
           & (a * (b * c - f * f) - d * (d * c - f * e) + e * (d * f - b * e) >= 0))
    cand = np.flatnonzero(~psd)
    lam = _eigenvalues(s[cand])
    # the closed form's rounding is ~eps |S|: a "negative" eigenvalue within it is noise
    neg = lam[:, 0] < -1e-12 * np.abs(lam).max(axis=1)
    if not neg.any():
        return s
    idx = cand[neg]
    sub, l3 = s[idx], lam[neg]
    n_neg = (l3 < 0).sum(axis=1)
    one, two = n_neg == 1, n_neg == 2
    out = np.zeros_like(sub)
    v1, ok1 = _eigenvector(sub, l3[:, 0])
    v3, ok3 = _eigenvector(sub, l3[:, 2])
    out[one] = sub[one] - _outer(v1[one], l3[one, 0])
    out[two] = _outer(v3[two], l3[two, 2])
    bad = (one & ~ok1) | (two & ~ok3)
    if bad.any():
        out[bad] = _project_eigh(sub[bad])
    s[idx] = out
    return s


def _project_eigh(s: np.ndarray) -> np.ndarray:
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


def _improved_terms(texture):
    """The improved density as sum_i |w_i N_i . d| + m . d + rS/4 per voxel (w_i >= 0 folded
    into the normal): a one-sided point's S max(c, 0) is (S/2)|c| + (S/2) c, whose linear part
    sums to one (V, 3) vector m; so the per-direction work is one matmul and one abs, with no
    per-point branch. Also each point's voxel and its rank within the voxel (for the sums)."""
    counts = np.diff(texture.offsets)
    owner = np.repeat(np.arange(texture.n_voxels), counts)
    rank = np.arange(len(owner)) - texture.offsets[:-1][owner]
    two = texture.two_sided
    if two.all():
        return texture.normal * texture.S[:, None], None, owner, rank
    w = np.where(two, texture.S, 0.5 * texture.S)
    lin = np.where(two, 0.0, 0.5 * texture.S)[:, None] * texture.normal
    m = np.stack([np.bincount(owner, lin[:, k], minlength=texture.n_voxels) for k in range(3)], axis=1)
    return texture.normal * w[:, None], m, owner, rank


def _improved_block_density(texture, dirs, a, b, terms, dtype=np.float64, linear=True,
                            skip=None):
    """(b - a, Q) density of the improved texture's voxels a..b-1 (its points are voxel-sorted:
    offsets[a]..offsets[b]). The per-voxel sum goes by rank: the k-th points of all voxels
    (one per voxel at most) add their (Q,) rows at once, a loop over ranks (<= the bake's
    points per voxel); with ~2 points a voxel (128^3) reduceat's per-segment cost and
    bincount's index array dominated. ``linear=False`` leaves out the one-sided points'
    linear term m . d; ``skip`` (V,) bool leaves those voxels' points out (their rows stay at
    the remainder's rS/4)."""
    wn, m, owner, rank = terms
    pa, pb = int(texture.offsets[a]), int(texture.offsets[b])
    idx = np.arange(pa, pb) if skip is None else pa + np.flatnonzero(~skip[owner[pa:pb]])
    order = idx[np.argsort(rank[idx], kind="stable")]  # rank-major, voxel order within
    c = wn[order].astype(dtype, copy=False) @ dirs.T.astype(dtype)  # (points, Q)
    np.abs(c, out=c)
    out = np.zeros((b - a, len(dirs)), dtype=dtype)
    r = rank[order]
    cuts = np.flatnonzero(np.diff(r)) + 1
    for lo, hi in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [len(r)]])):
        out[owner[order[lo:hi]] - a] += c[lo:hi]
    out += (texture.rS[a:b] / 4.0).astype(dtype)[:, None]
    if m is not None and linear:
        out += (m[a:b] @ dirs.T).astype(dtype)
    return out


def _rank_one(texture, terms):
    """(V,) bool voxels whose points all share one axis (within ``RANK_ONE_SLACK``) and hold
    no remainder, and (V, 3) their area vector v: their density is |v . d| (+ m . d) exactly,
    so S = v v^T (+ m m^T) in closed form. Most voxels of a double-layer leaf or a single card
    at 128^3 are such (bush: 60 %)."""
    wn, _, owner, _ = terms
    counts = np.diff(texture.offsets)
    starts = texture.offsets[:-1]
    full = counts > 0
    x, y, z = np.ascontiguousarray(wn.T)
    fx, fy, fz = (np.repeat(c[starts[full]], counts[full]) for c in (x, y, z))
    sign = np.where(x * fx + y * fy + z * fz >= 0.0, 1.0, -1.0)
    # (4, P) rows: reduceat runs along contiguous rows (along axis 0 of (P, 4) it is ~3x slower)
    rows = np.stack([sign * x, sign * y, sign * z, np.sqrt(x * x + y * y + z * z)])
    sums = np.zeros((4, texture.n_voxels))
    if len(wn):  # points are voxel-sorted: one segment per voxel that has any
        sums[:, full] = np.add.reduceat(rows, starts[full], axis=1)
    v, tot = sums[:3].T, sums[3]
    ok = (np.sqrt(np.einsum("vk,vk->v", v, v)) >= (1.0 - RANK_ONE_SLACK) * tot) \
        & (texture.rS <= 0.0) & (tot > 0.0)
    return ok, v


def texture_density(texture, dirs: np.ndarray) -> np.ndarray:
    """(V, Q) ``texture.density(dirs)``, in blocks of voxels for the improved type (its
    per-point (P, Q) array would not fit in memory for large bakes)."""
    dirs = np.asarray(dirs, dtype=np.float64)
    if getattr(texture, "offsets", None) is None:
        return np.asarray(texture.density(dirs), dtype=np.float64)
    terms = _improved_terms(texture)
    parts = map_blocks(lambda a, b: _improved_block_density(texture, dirs, a, b, terms),
                       texture.n_voxels, FIT_BLOCK)
    return np.concatenate(parts) if parts else np.zeros((0, len(dirs)))


def fit_texture(texture, n_dirs: int = FIT_DIRECTIONS) -> np.ndarray:
    """(V, 6) SGGX entries fitted to ``texture``'s density (voxel units).

    The improved type: a one-sided point's linear term m . d is odd, so the symmetric fit of
    rho(d) and rho(-d) by their mean square is the fit of the even part plus m m^T exactly.
    Voxels of one axis (:func:`_rank_one`) take S = v v^T + m m^T in closed form; the rest are
    fitted in blocks of ``FIT_BLOCK`` voxels (in THREADS threads), their densities in float32
    (the grids are float32; the fit's 4.6 % error is ~1e5 times their rounding)."""
    dirs = direction_set(n_dirs)
    if getattr(texture, "offsets", None) is None:
        return fit(texture_density(texture, dirs), dirs)
    terms = _improved_terms(texture)
    one, v = _rank_one(texture, terms)
    s = np.zeros((texture.n_voxels, 6))
    s[one] = _outer(v[one], np.ones(int(one.sum())))
    pinv = _pinv(dirs).T.astype(np.float32)

    def block(a, b):
        rest = np.flatnonzero(~one[a:b])
        if len(rest):
            rho = _improved_block_density(texture, dirs, a, b, terms, np.float32, linear=False,
                                          skip=one)[rest]
            s[a + rest] = project_psd(((rho * rho) @ pinv).astype(np.float64))

    map_blocks(block, texture.n_voxels, FIT_BLOCK)
    m = terms[1]
    if m is not None:
        s += _outer(m, np.ones(len(m)))
    return s


def volume_grids(texture, n_dirs: int = FIT_DIRECTIONS) -> dict:
    """The extra VDB grids of the directional material: {name: (V,) float32} for
    ``VOLUME_GRIDS``. A texture without ``density(dirs)`` (core.store's protocol needs only
    the isotropic density) gets S = d^2 I: its isotropic density d in every direction, and no
    side term."""
    if hasattr(texture, "density"):
        s = fit_texture(texture, n_dirs).astype(np.float32)
        side = side_color.side_grids(texture)
    else:
        d2 = np.asarray(texture.isotropic_density(), dtype=np.float64) ** 2
        s = np.zeros((len(d2), 6), dtype=np.float32)
        s[:, :3] = d2[:, None]
        side = {name: np.zeros(len(d2), dtype=np.float32) for name in side_color.GRIDS}
    return {**{name: np.ascontiguousarray(s[:, k]) for k, name in enumerate(GRIDS)}, **side}


def fit_error(texture, s: np.ndarray, n_dirs: int = 500) -> float:
    """Density-weighted relative L1 error of sigma against rho over ``n_dirs`` directions
    other than the fit's: sum |sigma - rho| / sum rho."""
    dirs = direction_set(n_dirs)
    rho = texture_density(texture, dirs)
    return float(np.abs(sigma(s, dirs) - rho).sum() / max(rho.sum(), 1e-300))
