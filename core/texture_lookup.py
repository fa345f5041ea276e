"""A piece's mean texture colour from one prefiltered lookup: a mip pyramid of the image.

Within a face the UV map is affine, so a clipped piece's UV footprint is the affine image of
the piece itself: its centroid and its second moments (core.clip keeps both, without the
outline) give the footprint's centre and covariance in texels. The mean of the image over
the footprint is then read from a premultiplied-alpha mip pyramid (each level the box average
of the image over cells of 2^k texels, wrapping as Blender's Image Texture node repeats):
``N`` taps along the footprint's long axis (N = its aspect, at most :data:`MAX_TAPS`), each a
trilinear lookup at the level whose filter has the footprint's spread across. Premultiplied,
so the colour of a half-transparent piece is the colour of its opaque part (the alpha-weighted
mean) and alpha its coverage.

Why not sample the piece's fan triangles (the earlier way): the same face's texels were
re-read for every voxel it crosses (16 samples per fan triangle, ~15M samples for a 500k-piece
bake), and it needed every piece's outline from the clipper (2-3x the clip). Here a piece
costs ``8 N`` gathers of one float32 RGBA row, whatever its size in texels.
"""
from __future__ import annotations

import numpy as np

#: Most taps along a footprint's long axis; longer slivers get a wider filter across.
MAX_TAPS = 8

#: Footprints at least this many texels wide (their uniform-equivalent width across) get
#: two rows of taps.
ROWS_FROM = 3.0

#: Closest spacing of taps along a footprint, texels: thin slivers then take half as many
#: taps as at one texel, for +0.0003 mean error on the real assets (the tests' measure).
MIN_SPACING = 1.5

#: Pieces per block of lookups: their taps' temporaries stay in cache.
BLOCK = 1 << 11


class MipPyramid:
    """Premultiplied linear RGBA levels of one (H, W, C) image, top row first, C = 3 or 4.

    ``rows``  : (sum of level texels, 4) float32, every level's texels row-major, one array
    ``base``, ``width``, ``height`` : (L,) int64 per level: first row and size
    ``scale`` : (L, 2) float64 base texels per level texel (x, y)
    ``has_alpha`` : whether the image had an alpha channel
    """

    def __init__(self, image: np.ndarray):
        img = np.asarray(image)
        if img.ndim != 3 or img.shape[2] not in (3, 4) or 0 in img.shape[:2]:
            raise ValueError(f"texture image must be (H, W, 3|4), got {img.shape}")
        h, w = img.shape[:2]
        self.has_alpha = img.shape[2] == 4
        pre = np.ones((h, w, 4), dtype=np.float32)
        pre[..., :3] = img[..., :3]
        if self.has_alpha:
            pre[..., 3] = img[..., 3]
            pre[..., :3] *= pre[..., 3:]
        levels, sizes = [pre], [(h, w)]
        while levels[-1].shape[:2] != (1, 1):
            levels.append(_halve(levels[-1]))
            sizes.append(levels[-1].shape[:2])
        levels = [lvl.reshape(-1, 4) for lvl in levels]
        self.rows = np.concatenate(levels)
        sizes = np.array(sizes, dtype=np.int64)
        self.height, self.width = sizes[:, 0], sizes[:, 1]
        self.base = np.concatenate([[0], np.cumsum(sizes[:, 0] * sizes[:, 1])[:-1]]).astype(np.int64)
        self.scale = np.column_stack([w / self.width, h / self.height]).astype(np.float64)
        self.size = (h, w)
        # per level, as floats: the lookups' index arithmetic runs in float64 (exact here)
        self.inv_scale = 1.0 / self.scale
        self.width_f, self.height_f = self.width.astype(np.float64), self.height.astype(np.float64)
        self.base_f = self.base.astype(np.float64)

    @property
    def n_levels(self) -> int:
        return len(self.base)

    def _taps(self, level, x0, dx, y0, dy, taps):
        """(T, 4) bilinear lookups along lines of taps: line l has ``taps[l]`` taps at base
        texel positions (x0 + (j + 1/2) dx, y0 + (j + 1/2) dy), j = 0 .. taps - 1, on level
        ``level[l]``, repeating outside the image; the lines' taps consecutive. The per-tap
        work runs in float32 (exact integers below 2^24 texel rows) on line parameters
        repeated to the taps (np.repeat: a contiguous copy, no gather)."""
        f = np.float32 if len(self.rows) < 2 ** 24 else np.float64
        inv = self.inv_scale[level]
        lw, lh = self.width_f[level], self.height_f[level]
        par = np.empty((8, len(level)), dtype=f)  # parameter-major: repeated rows contiguous
        par[0] = x0 * inv[:, 0] - 0.5  # level texel coordinates, texel centres at integers
        par[1] = dx * inv[:, 0]
        par[2] = y0 * inv[:, 1] - 0.5
        par[3] = dy * inv[:, 1]
        par[4], par[5] = lw, 1.0 / lw
        par[6], par[7] = lh, 1.0 / lh
        base = np.repeat(self.base_f[level].astype(f), taps)
        par = np.repeat(par, taps, axis=1)
        starts = np.cumsum(taps) - taps
        j = np.arange(par.shape[1], dtype=f)
        j -= np.repeat((starts - 0.5).astype(f), taps)
        fx = par[1] * j
        fx += par[0]
        fy = par[3] * j
        fy += par[2]
        x0 = np.floor(fx)
        y0 = np.floor(fy)
        fx -= x0
        fy -= y0
        lw, lh = par[4], par[6]
        x0 -= lw * np.floor(x0 * par[5])  # wrap (repeat) into [0, lw)
        y0 -= lh * np.floor(y0 * par[7])
        x0[x0 >= lw] -= lw[x0 >= lw]  # rounding at the top end
        y0[y0 >= lh] -= lh[y0 >= lh]
        x1 = x0 + 1
        x1[x1 == lw] = 0
        y1 = y0 + 1
        y1[y1 == lh] = 0
        y0 *= lw
        y0 += base
        y1 *= lw
        y1 += base
        t = self.rows
        fx = fx.astype(np.float32)[:, None]
        fy = fy.astype(np.float32)[:, None]
        top = t.take((y0 + x0).astype(np.int64), axis=0)
        top += (t.take((y0 + x1).astype(np.int64), axis=0) - top) * fx
        bot = t.take((y1 + x0).astype(np.int64), axis=0)
        bot += (t.take((y1 + x1).astype(np.int64), axis=0) - bot) * fx
        top += (bot - top) * fy
        return top

    def footprint_mean(self, centre: np.ndarray, cov: np.ndarray, bounds=None) -> np.ndarray:
        """:meth:`_footprint_mean` in blocks of :data:`BLOCK` pieces (temporaries in cache)."""
        out = np.empty((len(centre), 4), dtype=np.float32)
        for a in range(0, len(centre), BLOCK):
            b = a + BLOCK
            out[a:b] = self._footprint_mean(centre[a:b], cov[a:b],
                                            None if bounds is None else [x[a:b] for x in bounds])
        return out

    def _footprint_mean(self, centre: np.ndarray, cov: np.ndarray, bounds=None) -> np.ndarray:
        """(P, 4) premultiplied RGBA mean of the image over footprints of base-texel centre
        ``centre`` (P, 2) (x right, y down) and covariance ``cov`` (P, 3) = (xx, xy, yy) in
        texels^2, the footprints taken as uniform over their area (a piece of a face).

        The reference the filter width is matched to is the piece's area mean of the bilinear
        image (as Blender samples it): the footprint's spread plus bilinear's own 1/6 texel^2.
        A level k cell is 2^k texels wide; its bilinear lookup spreads like (3 w^2 - 1) / 12,
        which fixes w for a wanted spread. Between levels, trilinear. The taps of all pieces
        run as one flat array (a piece's taps consecutive).

        ``bounds``: :func:`piece_bounds` of the pieces (their faces and voxels): taps then
        stay on the piece's chord along the axis, so a colour edge on the piece's boundary (a
        UV island's border, a voxel plane) does not bleed in."""
        cxx, cxy, cyy = cov[:, 0], cov[:, 1], cov[:, 2]
        half_tr = 0.5 * (cxx + cyy)
        disc = np.sqrt(np.maximum(0.25 * (cxx - cyy) ** 2 + cxy * cxy, 0.0))
        lmax = np.maximum(half_tr + disc, 0.0)  # variances along the footprint's axes
        lmin = np.maximum(half_tr - disc, 0.0)
        # uniform widths with those variances (a box of width L has variance L^2 / 12)
        Lmax, Lmin = np.sqrt(12.0 * lmax), np.sqrt(12.0 * lmin)
        # rows of taps across the footprint where it is wide: a row's filter is then narrower
        # and the taps together come closer to a box than one wide mip filter
        rows = np.where(Lmin >= ROWS_FROM, 2, 1)
        width = Lmin / rows
        taps = np.clip(np.ceil(Lmax / np.maximum(width, MIN_SPACING)), 1, MAX_TAPS).astype(np.int64)
        across = np.maximum(width, Lmax / taps)
        w = np.sqrt((across * across + 3.0) / 3.0)
        lam = np.clip(np.log2(w), 0.0, self.n_levels - 1)
        k0 = np.floor(lam).astype(np.int64)
        fk = (lam - k0).astype(np.float32)
        k1 = np.minimum(k0 + 1, self.n_levels - 1)
        # unit major axis: eigenvector (lmax - cyy, cxy), or (0, 1) / (1, 0) where that is 0
        ax, ay = lmax - cyy, cxy.copy()
        flat = (np.abs(ax) + np.abs(ay)) == 0
        ax[flat] = np.where(cyy[flat] > cxx[flat], 0.0, 1.0)
        ay[flat] = np.where(cyy[flat] > cxx[flat], 1.0, 0.0)
        n = np.hypot(ax, ay)
        ax /= n
        ay /= n
        # the taps span the box of the footprint's spread along each axis, cut to the chord
        # of the piece through its centroid where its faces and voxels are known
        lo, hi = -0.5 * Lmax, 0.5 * Lmax
        clo, chi = -0.5 * Lmin, 0.5 * Lmin
        if bounds is not None:
            lo, hi = _chord(bounds, ax, ay, lo, hi)
            two = rows == 2
            if two.any():
                b2 = [x[two] for x in bounds]
                clo[two], chi[two] = _chord(b2, -ay[two], ax[two], clo[two], chi[two])
        step = (hi - lo) / taps
        # lines of taps: one per row, at c = clo + (i + 1/2) (chi - clo) / rows across
        line = np.repeat(np.arange(len(centre)), rows)
        first = np.cumsum(rows) - rows
        i = np.arange(len(line)) - np.repeat(first, rows)
        c = clo[line] + (i + 0.5) * ((chi - clo) / rows)[line]
        axl, ayl = ax[line], ay[line]
        x0 = centre[line, 0] + lo[line] * axl - c * ayl
        y0 = centre[line, 1] + lo[line] * ayl + c * axl
        dx, dy = step[line] * axl, step[line] * ayl
        nt = taps[line]
        a = self._taps(k0[line], x0, dx, y0, dy, nt)
        b = self._taps(k1[line], x0, dx, y0, dy, nt)
        b -= a
        b *= np.repeat(fk[line], nt)[:, None]
        a += b
        count = taps * rows
        if not len(centre):
            return np.zeros((0, 4), np.float32)
        out = np.add.reduceat(a, np.cumsum(count) - count, axis=0)
        out /= count[:, None].astype(np.float32)
        return out


def _chord(bounds, ax, ay, lo, hi):
    """``[lo, hi]`` cut to the ``t`` whose point ``centre + t a`` (a: the unit axis, texels)
    lies inside the piece's face (barycentrics >= 0) and voxel (its coordinates within the
    voxel in [0, 1]). An interval that closes up (rounding) is left as it was."""
    jinv, cb, frac, dvox = bounds
    g1 = jinv[:, 0] * ax + jinv[:, 1] * ay  # d(b1, b2) / dt
    g2 = jinv[:, 2] * ax + jinv[:, 3] * ay
    rate = np.empty((len(ax), 6))
    np.negative(g1, out=rate[:, 0])
    rate[:, 0] -= g2
    rate[:, 1], rate[:, 2] = g1, g2
    for a in range(3):
        np.multiply(dvox[:, 2 * a], g1, out=rate[:, 3 + a])
        rate[:, 3 + a] += dvox[:, 2 * a + 1] * g2
    v0 = np.empty((len(ax), 6))
    np.maximum(cb, 0.0, out=v0[:, :3])
    np.clip(frac, 0.0, 1.0, out=v0[:, 3:])
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / rate
        ta = -v0 * inv  # where the value reaches 0
        tb = (1.0 - v0) * inv  # where it reaches 1 (voxel coordinates only)
    tb[:, :3] = np.where(rate[:, :3] > 0, np.inf, -np.inf)
    # (fmin / fmax skip the NaN of 0 / 0: a constraint that does not change along the axis)
    up = np.fmin.reduce(np.fmax(ta, tb), axis=1)
    down = np.fmax.reduce(np.fmin(ta, tb), axis=1)
    nlo, nhi = np.fmax(lo, down), np.fmin(hi, up)
    ok = nhi > nlo
    return np.where(ok, nlo, lo), np.where(ok, nhi, hi)


def piece_bounds(uvs: np.ndarray, centroid_bary: np.ndarray, tri_vox: np.ndarray,
                 ijk: np.ndarray, size: tuple) -> tuple:
    """What keeps a piece's taps inside it: (J^-1 (P, 4) texels -> (b1, b2), the centroid's
    barycentrics (P, 3), its coordinates within its voxel (P, 3), d(voxel coordinates) /
    d(b1, b2) (P, 6)). ``tri_vox`` (P, 3, 3): the parent face's corners in voxel units;
    ``ijk`` (P, 3): the piece's voxel. Faces with degenerate UVs get J^-1 = 0 (no bounds)."""
    h, w = size
    j1x, j1y = (uvs[:, 1, 0] - uvs[:, 0, 0]) * w, (uvs[:, 0, 1] - uvs[:, 1, 1]) * h
    j2x, j2y = (uvs[:, 2, 0] - uvs[:, 0, 0]) * w, (uvs[:, 0, 1] - uvs[:, 2, 1]) * h
    det = j1x * j2y - j2x * j1y
    good = np.abs(det) > 1e-12 * (np.abs(j1x) + np.abs(j1y)) * (np.abs(j2x) + np.abs(j2y))
    inv = np.where(good, 1.0 / np.where(good, det, 1.0), 0.0)
    jinv = np.column_stack([j2y * inv, -j2x * inv, -j1y * inv, j1x * inv])
    c0 = tri_vox[:, 0]
    d1, d2 = tri_vox[:, 1] - c0, tri_vox[:, 2] - c0
    frac = c0 + d1 * centroid_bary[:, 1:2] + d2 * centroid_bary[:, 2:3] - ijk
    dvox = np.stack([d1, d2], axis=2).reshape(-1, 6)
    return jinv, centroid_bary, frac, dvox


def _halve(level: np.ndarray) -> np.ndarray:
    """The next level: box means over cells of about 2 x 2 texels of ``level`` (H, W, 4),
    ceil(H / 2) x ceil(W / 2) of them. Even sizes: 2 x 2 means; odd ones: cells of H / lh
    texels, exact box means of the piecewise-constant level from its summed-area table."""
    h, w = level.shape[:2]
    lh, lw = (h + 1) // 2, (w + 1) // 2
    if h % 2 == 0 and w % 2 == 0:
        out = level[0::2, 0::2] + level[1::2, 0::2]
        out += level[0::2, 1::2]
        out += level[1::2, 1::2]
        out *= np.float32(0.25)
        return out
    sat = np.zeros((h + 1, w + 1, 4))
    np.cumsum(level, axis=0, dtype=np.float64, out=sat[1:, 1:])
    np.cumsum(sat[1:, 1:], axis=1, out=sat[1:, 1:])
    cum = _sat_at(sat, np.linspace(0.0, h, lh + 1), np.linspace(0.0, w, lw + 1))
    out = cum[1:, 1:] - cum[:-1, 1:] - cum[1:, :-1] + cum[:-1, :-1]
    return (out / ((h / lh) * (w / lw))).astype(np.float32)


def _sat_at(sat, ys, xs):
    """The summed-area table ``sat`` (H+1, W+1, C) at fractional positions (bilinear: exact
    cumulative integrals of the piecewise-constant image)."""
    def interp(a, t, axis):
        i0 = np.clip(np.floor(t).astype(np.int64), 0, a.shape[axis] - 2)
        f = (t - i0).reshape((-1,) + (1,) * (a.ndim - 1 - axis))
        lo = np.take(a, i0, axis=axis)
        hi = np.take(a, i0 + 1, axis=axis)
        return lo + (hi - lo) * f
    return interp(interp(sat, ys, 0), xs, 1)


def piece_footprints(uvs: np.ndarray, centroid_bary: np.ndarray, second_b12: np.ndarray,
                     size: tuple) -> tuple:
    """(centre (P, 2), covariance (P, 3)) in base texels (x right, y down from the top row)
    of pieces with barycentric centroids ``centroid_bary`` (P, 3) and central second moments
    ``second_b12`` (P, 3) inside faces with corner UVs ``uvs`` (P, 3, 2), on an image of
    ``size`` (H, W)."""
    h, w = size
    px = np.empty(uvs.shape)
    px[..., 0] = uvs[..., 0] * w
    px[..., 1] = (1.0 - uvs[..., 1]) * h
    centre = np.einsum("pi,pij->pj", centroid_bary, px)
    j1 = px[:, 1] - px[:, 0]  # d(x, y) / d b1
    j2 = px[:, 2] - px[:, 0]  # d(x, y) / d b2
    s11, s12, s22 = second_b12[:, 0], second_b12[:, 1], second_b12[:, 2]

    def quad(a, b):  # a' S b for the 2x2 symmetric S
        return (a[0] * b[0] * s11 + (a[0] * b[1] + a[1] * b[0]) * s12 + a[1] * b[1] * s22)

    rx = (j1[:, 0], j2[:, 0])
    ry = (j1[:, 1], j2[:, 1])
    cov = np.column_stack([quad(rx, rx), quad(rx, ry), quad(ry, ry)])
    return centre, cov


def piece_means(pyramid: MipPyramid, uvs, centroid_bary, second_b12, tri_vox=None, ijk=None):
    """(rgb (P, 3) alpha-weighted mean colour, alpha (P,) mean or None) of pieces over the
    image of ``pyramid`` (see :func:`piece_footprints` and :func:`piece_bounds` for the
    arguments; without ``tri_vox`` and ``ijk`` the taps are not kept inside the pieces)."""
    centre, cov = piece_footprints(uvs, centroid_bary, second_b12, pyramid.size)
    bounds = None if tri_vox is None else piece_bounds(uvs, centroid_bary, tri_vox, ijk, pyramid.size)
    m = pyramid.footprint_mean(centre, cov, bounds)
    a = m[:, 3].astype(np.float64)
    rgb = m[:, :3] / np.where(a > 0, a, 1.0).astype(np.float32)[:, None]
    return rgb, (np.clip(a, 0.0, 1.0) if pyramid.has_alpha else None)
