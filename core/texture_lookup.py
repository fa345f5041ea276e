"""A piece's mean texture colour from one prefiltered lookup: a mip pyramid of the image.

Within a face the UV map is affine, so a clipped piece's UV footprint is the affine image of
the piece itself: its centroid and its second moments (core.clip keeps both, without the
outline) give the footprint's centre and covariance in texels. The mean of the image over
the footprint is then read from a premultiplied-alpha mip pyramid (each level the box average
of the image over cells of 2^k texels; outside the image it reads as the Image Texture node's
extension mode says, :data:`EXTENSIONS`):
``N`` taps along the footprint's long axis (N = its aspect, at most :data:`MAX_TAPS`), each a
bilinear lookup at the level whose filter has the footprint's spread across (trilinear between
two levels only where the wanted level is not near one, :data:`LEVEL_SNAP`). Premultiplied, so
the colour of a half-transparent piece is the colour of its opaque part (the alpha-weighted
mean) and alpha its coverage.

Why not sample the piece's fan triangles (the earlier way): the same face's texels were
re-read for every voxel it crosses (16 samples per fan triangle, ~15M samples for a 500k-piece
bake), and it needed every piece's outline from the clipper (2-3x the clip). Here a piece
costs a few taps of four texel gathers each, whatever its size in texels.

Cost (what the layout is for). Everything a piece needs of its face (the UV-to-texel map, its
inverse, the face's corners in voxel units) is computed once per face (:func:`face_table`)
and gathered per piece. The per-piece and per-tap arithmetic runs in float32 on columns. Taps
are laid out (taps, lines) per group of lines with the same tap count, so per-line values
broadcast along the taps without being repeated, and each level is stored with a wrapped
extra row and column, so a bilinear lookup's four texels are ``i, i + 1, i + W, i + W + 1``
with no wrap test of their own; channels are separate planes (contiguous arithmetic).
"""
from __future__ import annotations

import numpy as np

#: Most taps along a footprint's long axis; longer slivers get a wider filter across.
MAX_TAPS = 8

#: Footprints at least this many texels wide (their uniform-equivalent width across) get
#: two rows of taps. 5 rather than 3: a second row is a line with its own chord and twice
#: the taps, 8-10 % of the lookup's CPU on bush at 128^3 for +0.0002 on the tests' worst
#: real-asset error (0.0093 against 0.0091; 6: 0.0096 for 13 %; one row always: 0.0113).
ROWS_FROM = 5.0

#: Closest spacing of taps along a footprint, texels: thin slivers then take half as many
#: taps as at one texel, for +0.0003 mean error on the real assets (the tests' measure).
MIN_SPACING = 1.5

#: Trilinear only between: a wanted level within this fraction of a level of a pyramid level
#: is read from that level alone (half the taps' work for those lines; the filter's width is
#: then off by at most 2^0.35). 0.35 takes 15 % fewer taps than 0.25 on bush at 128^3 for the
#: same worst real-asset error in the tests' measure (0.0091 against 0.0090; 0.42: 0.0096,
#: no trilinear at all: 0.0101).
LEVEL_SNAP = 0.35

#: Blender's Image Texture extension modes, as the lookup reads them outside the image:
#: REPEAT tiles it, EXTEND repeats its border texels, CLIP is transparent black (texels
#: outside the image are 0), MIRROR tiles it mirrored every other tile.
EXTENSIONS = ("REPEAT", "EXTEND", "CLIP", "MIRROR")

#: Footprints wider than this (texels, the trace of their covariance as a box width) read
#: the pyramid's coarsest level at their centre: beyond it a few taps along the footprint
#: cannot say more than the image's mean, and float32 positions, spreads and axes overflow
#: or lose their fraction (UVs ~1e8 image widths across gave NaN).
HUGE_FOOTPRINT = float(2 ** 20)

#: Footprint centres farther than this from the image's corner (texels), or not finite, are
#: taken near it in float64 first (:func:`_far_centres`): with the taps' reach (half of
#: HUGE_FOOTPRINT) a level column stays under 2^22, where Repeat's float32 wrap is exact;
#: beyond it the wrap missed by up to the column's spacing (a texel index far outside the
#: pyramid, wrapped by take for as long as it is far), and a NaN centre never ended.
FAR_CENTRE = float(2 ** 21)

_F = np.float32


class MipPyramid:
    """Premultiplied linear RGBA levels of one (H, W, C) image, top row first, C = 3 or 4.

    ``planes`` : (4, sum of padded level texels) float32, one plane per channel (R, G, B, A
                premultiplied): level k as (h_k + 1, w_k + 1) texels row-major, its last row
                and column the wrapped copies of its first ones
    ``base``, ``width``, ``height`` : (L,) int64 per level: first row and (unpadded) size
    ``scale`` : (L, 2) float64 base texels per level texel (x, y)
    ``has_alpha`` : whether the image has an alpha channel not 1 everywhere
    """

    def __init__(self, image: np.ndarray):
        img = np.asarray(image)
        if img.ndim != 3 or img.shape[2] not in (3, 4) or 0 in img.shape[:2]:
            raise ValueError(f"texture image must be (H, W, 3|4), got {img.shape}")
        h, w = img.shape[:2]
        # (an RGBA image opaque everywhere, as a JPEG loads, is looked up as RGB: a quarter
        # less work per tap)
        self.has_alpha = img.shape[2] == 4 and not bool(np.all(img[..., 3] == 1))
        pre = np.ones((h, w, 4), dtype=np.float32)
        pre[..., :3] = img[..., :3]
        if self.has_alpha:
            pre[..., 3] = img[..., 3]
            pre[..., :3] *= pre[..., 3:]
        sizes = [(h, w)]
        while sizes[-1] != (1, 1):
            sizes.append(((sizes[-1][0] + 1) // 2, (sizes[-1][1] + 1) // 2))
        sizes = np.array(sizes, dtype=np.int64)
        self.height, self.width = sizes[:, 0], sizes[:, 1]
        n = (sizes[:, 0] + 1) * (sizes[:, 1] + 1)
        self.base = np.concatenate([[0], np.cumsum(n)[:-1]]).astype(np.int64)
        # channel planes: a tap gathers one float32 per channel and corner, and its blend
        # runs on contiguous arrays (gathering RGBA rows and splitting them cost 2.5x); each
        # level written into them as it is made (one level alive beside them: the build's
        # peak is the planes plus the image, not three copies of the pyramid)
        # (one texel more, 0 in every channel: what CLIP reads outside the image)
        self.planes = np.empty((4, int(n.sum()) + 1), np.float32)
        self.zero = int(n.sum())
        self.planes[:, self.zero] = 0.0
        lvl = pre
        for k, (lh, lw) in enumerate(sizes):
            cells = self.planes[:, self.base[k]:self.base[k] + n[k]].reshape(4, lh + 1, lw + 1)
            cells[:, :lh, :lw] = lvl.transpose(2, 0, 1)
            cells[:, lh, :] = cells[:, 0, :]  # the wrapped row and column
            cells[:, :, lw] = cells[:, :, 0]
            if k + 1 < len(sizes):
                lvl = _halve(lvl)
        del lvl, pre
        self.scale = np.column_stack([w / self.width, h / self.height]).astype(np.float64)
        self.size = (h, w)
        # per level, float32 (the taps' arithmetic; texel indices exact below 2^24)
        self._lw, self._lh = self.width.astype(_F), self.height.astype(_F)
        self._ilw, self._ilh = (1.0 / self.width).astype(_F), (1.0 / self.height).astype(_F)
        self._stride = (self.width + 1).astype(_F)
        self._base = self.base.astype(_F)
        self._sx, self._sy = (1.0 / self.scale[:, 0]).astype(_F), (1.0 / self.scale[:, 1]).astype(_F)
        if self.planes.shape[1] >= 2 ** 24:
            raise ValueError(f"texture image too large for the lookup: {w} x {h}")

    @property
    def n_levels(self) -> int:
        return len(self.base)

    def level(self, k: int) -> np.ndarray:
        """Level ``k`` as an (h_k, w_k, 4) view (without its wrapped row and column)."""
        h, w = int(self.height[k]), int(self.width[k])
        b = int(self.base[k])
        return self.planes[:, b:b + (h + 1) * (w + 1)].T.reshape(h + 1, w + 1, 4)[:h, :w]

    def footprint_mean(self, centre: np.ndarray, cov: np.ndarray, chord=None,
                       extension: str = "REPEAT") -> np.ndarray:
        """(P, 4) premultiplied RGBA mean of the image over footprints of base-texel centre
        ``centre`` (P, 2) (x right, y down) and covariance ``cov`` (P, 3) = (xx, xy, yy) in
        texels^2, the footprints taken as uniform over their area (a piece of a face).
        ``chord``: :func:`chord_data` of the pieces, or None (taps not kept inside them);
        ``extension``: how the image reads outside itself (:data:`EXTENSIONS`)."""
        c = np.asarray(centre, dtype=_F)
        v = np.asarray(cov, dtype=_F)
        return footprint_means(self, c[:, 0], c[:, 1], v[:, 0], v[:, 1], v[:, 2], chord, extension)


def footprint_means(pyr: MipPyramid, cx, cy, cxx, cxy, cyy, chord=None,
                    extension: str = "REPEAT") -> np.ndarray:
    """:meth:`MipPyramid.footprint_mean` on float32 columns.

    The reference the filter width is matched to is the piece's area mean of the bilinear
    image (as Blender samples it): the footprint's spread plus bilinear's own 1/6 texel^2.
    A level k cell is 2^k texels wide; its bilinear lookup spreads like (3 w^2 - 1) / 12,
    which fixes w for a wanted spread. Where the taps stay inside the pieces (``chord``), a
    colour edge on the piece's boundary (a UV island's border, a voxel plane) does not bleed
    in."""
    P = len(cx)
    if not P:
        return np.zeros((0, 4), np.float32)
    if extension not in EXTENSIONS:
        raise ValueError(f"unknown image extension {extension!r}; one of {', '.join(EXTENSIONS)}")
    # (not <=: NaN and inf spreads are huge too)
    huge = ~(cxx + cyy <= _F(HUGE_FOOTPRINT ** 2 / 12.0))
    if huge.any():
        # an isotropic footprint of HUGE_FOOTPRINT texels: the coarsest level, at the centre
        # (wrapped into the first tile or two in float64 where it repeats)
        var = _F(HUGE_FOOTPRINT ** 2 / 12.0)
        cxx, cyy = np.where(huge, var, cxx), np.where(huge, var, cyy)
        cxy = np.where(huge, _F(0.0), cxy)
        cx, cy = _far_centres(pyr, cx, cy, huge, extension)
        if chord is not None:  # (no chord: the whole footprint is one lookup)
            chord = [np.where(huge, _F(0.0), c) if k < 4 else c for k, c in enumerate(chord)]
    # (not <=: NaN centres are far too)
    far = ~((np.abs(cx) <= _F(FAR_CENTRE)) & (np.abs(cy) <= _F(FAR_CENTRE)))
    if far.any():  # (the taps' offsets from the centre do not change: nor do the chords)
        cx, cy = _far_centres(pyr, cx, cy, far, extension, reach=FAR_CENTRE)
    half_tr = _F(0.5) * (cxx + cyy)
    d = cxx - cyy
    d *= _F(0.5)
    disc = np.sqrt(np.maximum(d * d + cxy * cxy, 0.0))
    lmax = np.maximum(half_tr + disc, 0.0)  # variances along the footprint's axes
    lmin = np.maximum(half_tr - disc, 0.0)
    # uniform widths with those variances (a box of width L has variance L^2 / 12)
    Lmax, Lmin = np.sqrt(_F(12.0) * lmax), np.sqrt(_F(12.0) * lmin)
    # rows of taps across the footprint where it is wide: a row's filter is then narrower
    # and the taps together come closer to a box than one wide mip filter
    two = Lmin >= ROWS_FROM
    width = np.where(two, _F(0.5) * Lmin, Lmin)
    taps = np.clip(np.ceil(Lmax / np.maximum(width, _F(MIN_SPACING))), 1, MAX_TAPS)
    across = np.maximum(width, Lmax / taps)
    w2 = across * across
    w2 += 3.0
    w2 *= _F(1.0 / 3.0)
    lam = np.log2(w2)
    lam *= 0.5
    np.clip(lam, 0.0, pyr.n_levels - 1, out=lam)
    # unit major axis: eigenvector (lmax - cyy, cxy), or (0, 1) / (1, 0) where that is 0
    ax, ay = lmax - cyy, cxy.copy()
    flat = (np.abs(ax) + np.abs(ay)) == 0
    if flat.any():
        ycol = cyy[flat] > cxx[flat]
        ax[flat] = np.where(ycol, 0.0, 1.0)
        ay[flat] = np.where(ycol, 1.0, 0.0)
    n = np.hypot(ax, ay)
    ax /= n
    ay /= n
    # the taps span the box of the footprint's spread along each axis, cut to the chord of
    # the piece through its centroid where its face and voxel are known
    hi = _F(0.5) * Lmax
    lo = -hi
    chi = _F(0.5) * Lmin
    clo = -chi
    if chord is not None:
        # (a single tap sits at the centre of the chord: cut it too, it costs less than
        # picking out the pieces with more)
        lo, hi = _chord(chord, ax, ay, lo, hi)
        if two.any():
            idx = np.flatnonzero(two)
            clo[idx], chi[idx] = _chord([c[idx] for c in chord], -ay[idx], ax[idx], clo[idx], chi[idx])
    one = ~two
    share = None
    if one.all():
        line = None
        c = np.zeros(P, _F)
    else:
        rows = np.where(two, 2, 1)
        line = np.repeat(np.arange(P), rows)
        sec = np.zeros(len(line), bool)
        sec[np.cumsum(rows)[two] - 1] = True  # the second line of a two-row piece
        q = _F(0.25) * (chi - clo)
        mid = _F(0.5) * (clo + chi)
        c = np.where(one, mid, mid - q)[line]
        c[sec] += _F(2.0) * q[line[sec]]
        ax, ay, taps, lam, cx, cy = ax[line], ay[line], taps[line], lam[line], cx[line], cy[line]
        lo, hi = lo[line], hi[line]
        share = np.where(two[line], _F(0.5), _F(1.0))
        if chord is not None:
            # each row of a wide piece on its own chord, weighted by its length: the rows
            # follow the piece's outline (a triangle's rows are not one box's)
            idx = np.flatnonzero(two[line])
            pl = line[idx]
            box = _F(0.5) * Lmax[pl]
            lo[idx], hi[idx] = _chord([v[pl] for v in chord], ax[idx], ay[idx], -box, box,
                                      offset=c[idx])
            length = hi[idx] - lo[idx]  # (a piece's two lines consecutive)
            both = np.repeat(length.reshape(-1, 2).sum(axis=1), 2)
            share[idx] = length / np.where(both > 0, both, 1.0)
    step = (hi - lo) / taps
    # a line's tap j at s = lo + (j + 1/2) step along, c across
    t0 = lo + _F(0.5) * step
    sx, sy = step * ax, step * ay
    x0 = cx + t0 * ax - c * ay
    y0 = cy + t0 * ay + c * ax
    # each line's taps on level floor(lam) with weight 1 - f and on the next with weight f,
    # a weight under LEVEL_SNAP moved onto the other level
    k0 = np.floor(lam)
    f = lam - k0
    f = np.where(f < LEVEL_SNAP, 0.0, np.where(f > 1.0 - LEVEL_SNAP, 1.0, f)).astype(_F)
    k0 = k0.astype(np.int8)
    k1 = np.minimum(k0 + 1, pyr.n_levels - 1).astype(np.int8)
    r0 = np.flatnonzero(f < 1.0)
    r1 = np.flatnonzero(f > 0.0)
    rec = np.concatenate([r0, r1])
    level = np.concatenate([k0[r0], k1[r1]])
    share = 1.0 / taps if share is None else share / taps
    weight = np.concatenate([(1.0 - f[r0]) * share[r0], f[r1] * share[r1]])
    ntap = taps[rec].astype(np.int8)
    sums, order = _tap_sums(pyr, x0[rec], y0[rec], sx[rec], sy[rec], level, ntap, extension)
    owner = (rec if line is None else line[rec])[order]
    sums *= weight[order]
    out = np.empty((P, 4), np.float32)
    for ch in range(4):
        out[:, ch] = np.bincount(owner, weights=sums[ch], minlength=P)
    return out


def _period(size, extension):
    """Texels after which the image reads the same again along an axis of ``size`` texels:
    one tile for REPEAT, two for MIRROR; 0 where it does not repeat (EXTEND, CLIP)."""
    return {"REPEAT": size, "MIRROR": 2 * size}.get(extension, 0)


def _far_centres(pyr: MipPyramid, cx, cy, huge, extension, reach=1.0):
    """The centres ``cx, cy`` with those of ``huge`` footprints made finite: taken to the
    first tile (two for MIRROR) in float64 where the image repeats, clamped to ``reach``
    texels past the image otherwise (a texel: all the coarsest level reads of a huge
    footprint; FAR_CENTRE: taps of a smaller one then stay as far outside as they were)."""
    h, w = pyr.size
    out = []
    for c, size in ((cx, w), (cy, h)):
        c64 = np.where(np.isfinite(c), c, 0.0).astype(np.float64)
        period = _period(size, extension)
        if period:
            c64 = np.fmod(c64, period)  # (exact: c - period * floor(c / period) is not
            c64 += np.where(c64 < 0.0, period, 0.0)  # beyond 2^53 / period)
        else:
            c64 = np.clip(c64, -reach, size + reach)
        out.append(np.where(huge, c64.astype(_F), c))
    return out


def _texel_index(x, size, extension):
    """(index, inside): level texel columns (or rows) ``x`` (float32 integers, any range)
    read as ``extension`` on a level ``size`` texels across; ``inside`` is False where CLIP
    reads nothing (None for the other modes)."""
    if extension == "EXTEND":
        return np.clip(x, 0.0, size - 1.0), None
    if extension == "CLIP":
        inside = (x >= 0.0) & (x < size)
        return np.clip(x, 0.0, size - 1.0), inside
    # MIRROR: period 2 size, the second half read backwards (clipped: float32 rounding of a
    # far x may land on the period's end)
    m = x - (_F(2.0) * size) * np.floor(x / (_F(2.0) * size))
    np.clip(m, 0.0, _F(2.0) * size - 1.0, out=m)
    return np.where(m >= size, _F(2.0) * size - 1.0 - m, m), None


def _tap_sums(pyr: MipPyramid, x0, y0, sx, sy, level, ntap, extension="REPEAT") -> tuple:
    """(sums (4, R), order (R,)): sums over records ``order`` of their ``ntap`` bilinear taps
    at base-texel positions (x0 + j sx, y0 + j sy), j = 0 .. ntap - 1, on pyramid level
    ``level``, read outside the image as ``extension`` (:data:`EXTENSIONS`). Records are grouped by tap count (``order``): a
    group's taps are a (taps, records) array whose per-record values broadcast along the
    taps."""
    R = len(x0)
    out = np.empty((4, R), np.float32)  # in tap-count order
    order = np.argsort(ntap, kind="stable")
    counts = np.bincount(ntap, minlength=MAX_TAPS + 1)
    # per record: its level's scale, size and layout (small-table gathers)
    li = level[order].astype(np.intp)
    psx, psy = pyr._sx[li], pyr._sy[li]
    u0 = x0[order] * psx
    u0 -= 0.5
    v0 = y0[order] * psy
    v0 -= 0.5
    du = sx[order] * psx
    dv = sy[order] * psy
    lw, ilw, lh, ilh = pyr._lw[li], pyr._ilw[li], pyr._lh[li], pyr._ilh[li]
    stride, base = pyr._stride[li], pyr._base[li]
    # RGB images: alpha is 1 everywhere, so a record's alpha sum is its tap count
    planes = pyr.planes if pyr.has_alpha else pyr.planes[:3]
    start = 0
    for nt in range(1, MAX_TAPS + 1):
        cnt = int(counts[nt])
        if not cnt:
            continue
        g = slice(start, start + cnt)
        j = np.arange(nt, dtype=_F)[:, None]
        u = j * du[g]
        u += u0[g]
        v = j * dv[g]
        v += v0[g]
        x = np.floor(u)
        u -= x  # fraction
        y = np.floor(v)
        v -= y
        st = stride[g]
        if extension == "REPEAT":
            # wrap into [0, w): (x + 1/2) / w is never within rounding of an integer
            x -= lw[g] * np.floor((x + 0.5) * ilw[g])
            y -= lh[g] * np.floor((y + 0.5) * ilh[g])
            y *= st
            y += x
            y += base[g]
            i00 = y.astype(np.intp)
            i01 = i00 + 1  # (x + 1, y)
            i10 = i00 + st.astype(np.intp)  # (x, y + 1)
            i11 = i10 + 1
        else:
            # each corner's column and row on its own (the wrapped padding is REPEAT's)
            (x0_, in_x0), (x1_, in_x1) = (_texel_index(x, lw[g], extension),
                                          _texel_index(x + 1.0, lw[g], extension))
            (y0_, in_y0), (y1_, in_y1) = (_texel_index(y, lh[g], extension),
                                          _texel_index(y + 1.0, lh[g], extension))
            r0 = (y0_ * st + base[g]).astype(np.intp)
            r1 = (y1_ * st + base[g]).astype(np.intp)
            c0, c1 = x0_.astype(np.intp), x1_.astype(np.intp)
            i00, i01, i10, i11 = r0 + c0, r0 + c1, r1 + c0, r1 + c1
            if extension == "CLIP":  # texels outside the image read the zero texel
                for idx, a, b in ((i00, in_x0, in_y0), (i01, in_x1, in_y0),
                                  (i10, in_x0, in_y1), (i11, in_x1, in_y1)):
                    idx[~(a & b)] = pyr.zero
        w11 = u * v
        w01 = u - w11
        w10 = v - w11
        w00 = 1.0 - u
        w00 -= w10
        # (mode "wrap": the indices are in range by construction, and a wrapping take skips
        # the bounds test of the default "raise")
        for ch, p in enumerate(planes):
            acc = p.take(i00, mode="wrap")
            acc *= w00
            acc += p.take(i01, mode="wrap") * w01
            acc += p.take(i10, mode="wrap") * w10
            acc += p.take(i11, mode="wrap") * w11
            out[ch, g] = acc.sum(axis=0) if nt > 1 else acc[0]
        if not pyr.has_alpha:
            out[3, g] = nt
        start += cnt
    return out, order


def _chord(chord, ax, ay, lo, hi, offset=None):
    """``[lo, hi]`` cut to the ``t`` whose point ``centre + t a`` (a: the unit axis, texels;
    with ``offset``, ``centre + offset a' + t a``, a' = a turned by +90 degrees) lies inside
    the piece's face (barycentrics >= 0) and voxel (its coordinates within the voxel in
    [0, 1]). An interval that closes up (rounding) is left as it was."""
    i11, i12, i21, i22, b0, b1, b2, fx, fy, fz, d1x, d1y, d1z, d2x, d2y, d2z = chord
    if offset is not None:  # the values at the line's own point
        p1 = (i12 * ax - i11 * ay) * offset  # change of (b1, b2) along a' times the offset
        p2 = (i22 * ax - i21 * ay) * offset
        b0, b1, b2 = b0 - p1 - p2, b1 + p1, b2 + p2
        fx, fy, fz = fx + d1x * p1 + d2x * p2, fy + d1y * p1 + d2y * p2, fz + d1z * p1 + d2z * p2
    g1 = i11 * ax + i12 * ay  # d(b1, b2) / dt
    g2 = i21 * ax + i22 * ay
    up = np.full(len(ax), np.inf, _F)
    down = np.full(len(ax), -np.inf, _F)
    with np.errstate(divide="ignore", invalid="ignore"):
        # a barycentric b >= 0 changing at rate r: t <= -b / r where r < 0, >= where r > 0
        for v, r in ((b0, -g1 - g2), (b1, g1), (b2, g2)):
            q = -v / r
            np.fmin(up, np.where(r < 0, q, np.inf), out=up)
            np.fmax(down, np.where(r > 0, q, -np.inf), out=down)
        # a voxel coordinate in [0, 1] (fmin / fmax skip the NaN of 0 / 0: a constraint that
        # does not change along the axis)
        for v, e1, e2 in ((fx, d1x, d2x), (fy, d1y, d2y), (fz, d1z, d2z)):
            inv = 1.0 / (e1 * g1 + e2 * g2)
            qa = -v * inv
            qb = (1.0 - v) * inv
            np.fmin(up, np.fmax(qa, qb), out=up)
            np.fmax(down, np.fmin(qa, qb), out=down)
    nlo, nhi = np.fmax(lo, down), np.fmin(hi, up)
    ok = nhi > nlo
    return np.where(ok, nlo, lo), np.where(ok, nhi, hi)


#: Rows of :func:`face_table`.
FACE_COLUMNS = ("p0x", "p0y", "j1x", "j1y", "j2x", "j2y", "i11", "i12", "i21", "i22",
                "c0x", "c0y", "c0z", "d1x", "d1y", "d1z", "d2x", "d2y", "d2z")


def face_table(uvs: np.ndarray, tri_vox: np.ndarray | None, size: tuple,
               extension: str = "REPEAT") -> np.ndarray:
    """(F, 19 or 10) float32, per face what its pieces' lookups need (:data:`FACE_COLUMNS`):
    the texel position of corner 0 and d(x, y) / d(b1, b2) (x right, y down from the top row
    of an image of ``size`` (H, W)), its inverse (0 for faces with degenerate UVs: no
    chord), and with ``tri_vox`` (F, 3, 3), the face's corners in voxel units, corner 0 and
    the edges to corners 1 and 2. ``extension``: the lookup's (:data:`EXTENSIONS`)."""
    h, w = size
    # computed in float64 (texel positions of large atlases), stored as float32 column by
    # column: no (F, K) float64 stack (its peak was 4x the table's)
    out = np.empty((len(uvs), 10 if tri_vox is None else 19), _F)
    x = [uvs[:, c, 0] * w for c in range(3)]
    y = [(1.0 - uvs[:, c, 1]) * h for c in range(3)]
    j1x, j1y, j2x, j2y = x[1] - x[0], y[1] - y[0], x[2] - x[0], y[2] - y[0]
    det = j1x * j2y - j2x * j1y
    good = np.abs(det) > 1e-12 * (np.abs(j1x) + np.abs(j1y)) * (np.abs(j2x) + np.abs(j2y))
    inv = np.where(good, 1.0 / np.where(good, det, 1.0), 0.0)
    # corner 0 taken to the first tile (two tiles for MIRROR) where the lookup repeats the
    # image: float32 texels of UVs many tiles away would lose the fraction
    x0, y0 = x[0], y[0]
    if _period(w, extension):
        pw, ph = _period(w, extension), _period(h, extension)
        x0 = x0 - pw * np.floor(x0 / pw)
        y0 = y0 - ph * np.floor(y0 / ph)
    cols = [x0, y0, j1x, j1y, j2x, j2y, j2y * inv, -j2x * inv, -j1y * inv, j1x * inv]
    for k, col in enumerate(cols):
        out[:, k] = col
    if tri_vox is not None:
        c0 = tri_vox[:, 0]
        out[:, 10:13] = c0
        out[:, 13:16] = tri_vox[:, 1] - c0
        out[:, 16:19] = tri_vox[:, 2] - c0
    return out


def piece_means(pyramid: MipPyramid, table: np.ndarray, face: np.ndarray, moments: np.ndarray,
                extension: str = "REPEAT"):
    """(rgb (P, 3) alpha-weighted mean colour, alpha (P,) mean or None) of pieces of faces
    ``face`` (rows of :func:`face_table` ``table``) with barycentric centroids and central
    second moments ``moments`` (P, 5) = (b1, b2, b1 b1, b1 b2, b2 b2) (core.clip), over the
    image of ``pyramid``, read outside itself as ``extension`` (the table made with the
    same). With a table of the faces' corners the taps stay inside the pieces' faces and
    voxels."""
    # (K, P) contiguous columns: a row gather, then one transposing copy (the passes below
    # run on contiguous arrays)
    t = np.ascontiguousarray(table.take(face, axis=0).T)
    m = np.ascontiguousarray(moments.T, dtype=_F)
    b1, b2, s11, s12, s22 = m
    p0x, p0y, j1x, j1y, j2x, j2y = t[:6]
    cx = p0x + j1x * b1 + j2x * b2
    cy = p0y + j1y * b1 + j2y * b2
    # J S J' for the 2 x 2 symmetric S of the moments
    ax_, ay_ = j1x * s11 + j2x * s12, j1x * s12 + j2x * s22  # row x of J S
    bx_, by_ = j1y * s11 + j2y * s12, j1y * s12 + j2y * s22  # row y of J S
    cxx = ax_ * j1x + ay_ * j2x
    cxy = ax_ * j1y + ay_ * j2y
    cyy = bx_ * j1y + by_ * j2y
    chord = None
    if len(t) > 10:
        b0 = 1.0 - b1 - b2
        c0, d1, d2 = t[10:13], t[13:16], t[16:19]
        # the centroid's coordinates within its voxel (it lies inside the piece, so inside
        # the voxel: only a sliver thinner than float32's rounding could land across a plane,
        # and along its thin axis its taps do not move)
        frac = c0 + d1 * b1 + d2 * b2
        frac -= np.floor(frac)
        chord = (*t[6:10], np.maximum(b0, 0.0), np.maximum(b1, 0.0), np.maximum(b2, 0.0),
                 *frac, *d1, *d2)
    mean = footprint_means(pyramid, cx, cy, cxx, cxy, cyy, chord, extension)
    a = mean[:, 3]
    rgb = mean[:, :3] / np.where(a > 0, a, 1.0)[:, None]
    return rgb, (np.clip(a, 0.0, 1.0) if pyramid.has_alpha else None)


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
