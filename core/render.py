"""The volume ray marcher: a texture + a scene -> an (H, W, 4) float32 image.

Pure NumPy, vectorised over rays (and over voxels for the per-voxel work); the only Python
loops are over traversal steps and ray chunks. Per frame:

1. Per active voxel (all at once): the view direction (toward the camera; −forward when
   orthographic) and its extinction ``sigma = gamma * density_at(view)``; per light the
   direction toward it (sun: constant; point: from the voxel centre), the irradiance
   ``E * colour`` (point: core.scene.point_irradiance at the centre's distance), and the light
   transmittance ``T_light``: exp(−optical depth) from the voxel centre toward the light,
   found by an exact 3D DDA started at every active voxel at once through a dense grid of
   ``gamma * density_at(light dirs)``. The walk starts at the centre, so the voxel's own
   half path (centre to exit, half its chord) is included; it stops at the grid's edge or at
   a point light. A texture baked with ``sheets`` (core.sheets) counts only ``1 - phi`` of the
   voxel's own half path -- the share phi of its density belongs to the shaded facet's own
   sheet, which cannot shadow it (an opaque wall is lit, not self-shadowed by e^-0.5) -- and,
   within ``SHEET_REACH`` voxels, ``1 - share_here * share_there`` of neighbours whose main
   sheet is the voxel's own.
2. Emission ``j = sum_lights radiance(view, L, E * T_light) + ambient(view, world)``.
3. Eye rays: an exact 3D DDA through dense arrays of (sigma, j) cropped to the active
   voxels' bounding box; per segment of length l (voxel units) core.shading's formula
   ``L += T j / sigma (1 − exp(−sigma l))`` (``T j l`` as sigma -> 0), ``T *= exp(−sigma l)``.
   Rays step in lockstep; finished or opaque (T < ``OPAQUE_T``) rays are dropped as they go.
   The background adds ``world * T``; alpha is ``1 − T`` (premultiplied).

The default correlated model (a texture with ``correlation``, core.correlation; docs/method.md
section 6.0): the eye-side extinction and the emission are omega(view) times the exp model's;
light walks use omega(L) rho(L); a voxel's own facets are lit by their front-most share
(:func:`own_light_depth`) plus the rest of the centre's half path at the other sheets' density
(1 - phi); the hot-spot term is on, summed along each light walk over the obstacles it
crosses, each with its own voxel's sheet size (:func:`shared_light_depth`); and
a voxel's main sheet continues across voxels (:func:`_sheet_run` on eye rays; on light walks
the neighbour term of the sheet correction below, fed by the correlation's main sheets).
``CORRELATION_TERMS`` lists the terms applied. A texture without it is the method's model.

Hot-spot (eye/shadow correlation) correction, optional (``hotspot`` = the facets' size in
scene units; off by default, the method's model). exp(-tau_eye) * exp(-tau_light) treats the
two paths as independent, which holds for facets much smaller than their separation; a leaf
near the shading point that blocks the light also tends to block the view of that point, so
given that the point is seen it is more likely lit (docs/fidelity.md: the sample tree's -21%).
The paths through a point separate at 2 s sin(theta/2) at distance s (theta: the angle between
view and light); an obstacle of size l blocks both while that is below ~l, so they share
optical depth H = sqrt(sigma_eye sigma_light) * l / (4 sin(theta/2)), at most either path's
own depth (tau_light per voxel, the eye ray's accumulated tau per step). Light from a voxel
is multiplied by exp(H): exact at the hot spot (theta = 0: one path), vanishing for small
facets.

Each ray's DDA runs in float32 from its entry point into the box (float64 up to there), so
distances stay small: exact to ~1e-6 of a voxel over short paths, drifting by ~0.004 voxel
along a 1,024-cell diagonal (hence ``MAX_BOX_AXIS``). Dense arrays carry a one-voxel border
of empty voxels: a ray that rounds one step past the edge reads zeros and then stops on its
exit distance, so no per-step bounds test is needed.
"""
from __future__ import annotations

import hashlib
import json
import time

import numpy as np

from .budget import check_render
from .errors import InputError
from .jobs import Progress, run, scaled
from .directions import MAX_DIRECTIONS, direction_set
from .scene import Light, load_scene
from .tolerances import MAX_GAMMA

#: A ray whose transmittance falls below this is opaque: it stops (its remainder < 1e-4).
OPAQUE_T = 1e-4
#: Light optical depth beyond which a light walk stops (exp(-12) ~ 6e-6: nothing left).
OPAQUE_TAU = 12.0
#: Sheet correction: how far (voxel units, from the voxel centre) a light path still drops the
#: density of its own surface in neighbour voxels. A surface smeared over its voxel reaches
#: ~1 voxel into the next ones; beyond that a sheet met again is a real occluder (a pot's far
#: wall). Measured on the decorativePlant pot (luminance ratio to Cycles): 1.5 -> 0.789,
#: 2.5 -> 0.797, 4 -> 0.801 (own voxel only: 0.703).
SHEET_REACH = 2.0
#: The correlated model's terms (core.correlation) a render applies: "eye" (omega on the eye
#: side), "light" (omega on light paths and the own facets' front-most share), "hotspot" (the
#: shared eye/light depth of finite sheets), "continuity" (a main sheet spanning voxels: one
#: crossing along eye rays, its own surface dropped near light paths), "position" (a voxel's
#: light varies across it: the facets an eye ray reaches first are lit as where they lie,
#: :func:`light_depth_gradient`), "extent" (a voxel's coverage toward the eye where its pieces
#: lie, core.subvoxel). All by default; bench/correlation.py drops some to attribute the bias
#: term by term.
CORRELATION_TERMS = ("eye", "light", "hotspot", "continuity", "position", "extent")
#: The march table's columns per boosted light: its emission (3), shared depth H and light
#: depth gradient g (3).
BOOSTED_COLUMNS = 7
#: Longest box axis the float32 DDA walks (voxels): along a diagonal its distances drift by
#: ~0.004 voxel at 1,024 cells and ~0.34 at 4,096 (a review's measurement), still below the one
#: cell a ray may step past the border before it stops.
MAX_BOX_AXIS = 4096
#: Rays traced together (bounds memory: ~100 bytes per ray in flight).
DEFAULT_CHUNK = 1 << 17
#: Compact the in-flight arrays once this fraction of them has finished.
COMPACT_FRACTION = 0.25
#: sigma * l below this uses the series of (1 - exp(-x)) / x (avoids 0/0).
SMALL_X = 1e-6
#: Seed of the stratified pixel jitter (``samples`` > 1): renders are reproducible.
JITTER_SEED = 0x5EED


# -- the 3D DDA -----------------------------------------------------------------------------

class _Walk:
    """Rays in lockstep through a padded dense grid of ``dims`` (+1 voxel border each side).

    ``p`` (R, 3) float64 start points and ``d`` (R, 3) unit directions in voxel coordinates of
    the unpadded box [0, dims]; ``t_end`` (R,) where each ray stops (voxel units from ``p``).
    Rays must start inside the box or on its boundary heading in.
    """

    def __init__(self, p, d, t_end, dims):
        dims = np.asarray(dims, dtype=np.int64)
        pad = dims + 2
        self.strides = np.array([pad[1] * pad[2], pad[2], 1], dtype=np.int64)
        d = np.asarray(d, dtype=np.float64)
        idx = np.floor(p + d * 1e-7).astype(np.int64)
        idx = np.clip(idx, 0, dims - 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            nxt = np.where(d > 0, idx + 1, idx) - p
            tmax = np.where(d != 0, nxt * inv, np.inf)
            tdel = np.where(d != 0, np.abs(inv), np.inf)
        tmax = np.maximum(tmax, 0.0)
        step = np.where(d > 0, 1, -1) * self.strides
        self.lin = ((idx + 1) * self.strides).sum(axis=1)
        self.tx, self.ty, self.tz = (tmax[:, k].astype(np.float32) for k in range(3))
        self.dx, self.dy, self.dz = (tdel[:, k].astype(np.float32) for k in range(3))
        self.sx, self.sy, self.sz = (step[:, k] for k in range(3))
        self.t = np.zeros(len(p), dtype=np.float32)
        self.t_end = np.asarray(t_end, dtype=np.float32)
        self.ids = np.arange(len(p))
        self.last = int(np.prod(pad)) - 1

    def __len__(self):
        return len(self.ids)

    def step(self):
        """Advance every ray by one voxel: (padded linear index, segment length (R,) float32)
        of the voxel just crossed."""
        tx, ty, tz = self.tx, self.ty, self.tz
        ax = (tx <= ty) & (tx <= tz)
        ay = ~ax & (ty <= tz)
        az = ~(ax | ay)
        tn = np.minimum(np.minimum(tx, ty), tz)
        seg = np.minimum(tn, self.t_end) - self.t
        np.maximum(seg, 0.0, out=seg)
        # a ray ending on a border cell through an exact edge or corner (ties) is frozen one
        # step past it, keeping that index until the next compaction (with zero-length
        # segments); past the last cell that is beyond the array, so clip: the first and last
        # cells are border, zero
        lin = np.clip(self.lin, 0, self.last)
        self.lin = self.lin + np.where(ax, self.sx, np.where(ay, self.sy, self.sz))
        np.add(tx, self.dx, out=tx, where=ax)
        np.add(ty, self.dy, out=ty, where=ay)
        np.add(tz, self.dz, out=tz, where=az)
        self.t = tn
        return lin, seg

    def done(self):
        return self.t >= self.t_end

    def freeze(self, mask):
        """Stop rays in place until the next :meth:`keep`: zero-length segments, no steps."""
        idx = np.flatnonzero(mask)
        for a in (self.sx, self.sy, self.sz):
            a[idx] = 0
        self.t_end[idx] = -1.0
        self.t[idx] = 0.0

    def retire(self, stop):
        """After a step: the rays in ``stop`` are finished. Returns the mask of rays to keep
        when it is time to compact (their values are final), else None (they are frozen)."""
        n_stop = int(np.count_nonzero(stop))
        if n_stop and (n_stop == len(self) or n_stop >= COMPACT_FRACTION * len(self)):
            return ~stop
        if n_stop:
            self.freeze(stop)
        return None

    def keep(self, mask):
        for name in ("lin", "tx", "ty", "tz", "dx", "dy", "dz", "sx", "sy", "sz", "t", "t_end", "ids"):
            setattr(self, name, getattr(self, name)[mask])


def _box_entry(p, d, dims):
    """Slab test of rays ``p + t d`` (t >= 0) against [0, dims]: (t_in, t_out) (R,), t_out <= t_in
    for a miss."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0 = (0.0 - p) * inv
        t1 = (np.asarray(dims, dtype=np.float64) - p) * inv
    lo = np.where(np.isnan(t0), -np.inf, np.minimum(t0, t1))
    hi = np.where(np.isnan(t0), np.inf, np.maximum(t0, t1))
    # d == 0 on an axis: inside the slab -> (-inf, inf); outside -> miss
    flat = d == 0
    inside = (p >= 0) & (p <= np.asarray(dims))
    lo = np.where(flat, np.where(inside, -np.inf, np.inf), lo)
    hi = np.where(flat, np.where(inside, np.inf, -np.inf), hi)
    return np.maximum(lo.max(axis=1), 0.0), hi.min(axis=1)


# -- the frame's per-voxel work ---------------------------------------------------------------

class _Frame:
    """Per-voxel quantities of one frame, and the cropped box they live in."""

    def __init__(self, texture):
        grid = texture.grid
        self.grid = grid
        ijk = grid.unravel(texture.voxels)
        self.lo = ijk.min(axis=0) if len(ijk) else np.zeros(3, np.int64)
        self.dims = (ijk.max(axis=0) + 1 - self.lo) if len(ijk) else np.ones(3, np.int64)
        if self.dims.max() > MAX_BOX_AXIS:
            raise InputError(f"the texture's active voxels span {int(self.dims.max())} voxels along "
                             f"an axis; the renderer supports at most {MAX_BOX_AXIS}")
        self.local = ijk - self.lo  # (V, 3) voxel coords in the box
        pad = self.dims + 2
        self.pad = pad
        self.lin = ((self.local + 1) * np.array([pad[1] * pad[2], pad[2], 1])).sum(axis=1)
        self.centres = grid.centers(texture.voxels)
        self.box_lower = grid.lower + grid.h * self.lo  # world position of the box corner

    def to_box(self, points):
        return (np.asarray(points, dtype=np.float64) - self.box_lower) / self.grid.h

    def dense(self, values):
        """(V,) or (V, C) per-voxel values -> flat padded dense float32 array (N,) or (N, C)."""
        n = int(np.prod(self.pad))
        out = np.zeros((n,) + values.shape[1:], dtype=np.float32)
        out[self.lin] = values
        return out


def light_transmittance(texture, light, gamma=1.0, frame=None, shared=None):
    """(V,) transmittance from each active voxel's centre toward ``light`` (core.scene.Light).

    ``shared``: None, or ``(view (V, 3), ratio (V,), inv_size (V,), plane (V, 3), flat (V,))``
    per voxel -- its view direction, sqrt(sigma_eye / sigma_light) of its pieces, 1 / its
    sheets' size (voxel units), its pieces' mean plane and flatness (:func:`mean_plane`) --
    and then
    ``(T, H)``: also the optical depth that the eye path shares with the light path
    (:func:`shared_light_depth`), summed over the obstacles the walk crosses."""
    frame = frame or _Frame(texture)
    V = texture.n_voxels
    if V == 0:
        return np.zeros(0) if shared is None else (np.zeros(0), np.zeros(0))
    L, dist = light.toward(frame.centres)
    rho = gamma * texture.density_at(L)
    corr = getattr(texture, "correlation", None)
    if "light" not in CORRELATION_TERMS:
        corr = None
    if corr is not None:  # core.correlation: the voxels' own clumping toward the light
        omega = corr.interpolate(L)
        own_depth = own_light_depth(rho, omega, L)
        rho = rho * omega
    table = frame.dense(rho)
    p = frame.local + 0.5
    _, t_out = _box_entry(p, L, frame.dims)
    t_end = t_out if dist is None else np.minimum(t_out, dist / frame.grid.h)
    walk = _Walk(p, L, t_end, frame.dims)
    tau = np.zeros(V, dtype=np.float32)
    acc = np.zeros(V, dtype=np.float32)
    sheets = getattr(texture, "sheets", None)
    if sheets is None and corr is not None and corr.main is not None \
            and "continuity" in CORRELATION_TERMS:
        # the correlated model's main sheets continue the surface along light paths too
        sheets = _MainSheets(corr.main, corr.share)
    # the first step is the voxel's own half path; with sheets (core.sheets) a facet is not
    # shadowed by its own sheet's share phi of it, nor, within SHEET_REACH voxels, by the share
    # of a neighbour whose main sheet is its voxel's main sheet (the surface continuing)
    lin, seg = walk.step()
    if corr is not None:
        # the own facets' front-most share replaces the mean of their paths to the voxel's
        # exit (half the mean chord, 1 / (2 A)); the rest of the centre's half path stays:
        # averaged over the voxel's points, the depth to anything beyond is the centre's
        # -- at the density of the voxel's other sheets, 1 - phi (its own never shadows it)
        excess = np.maximum(seg - 0.5 / np.abs(L).sum(axis=1), 0.0) * (1.0 - corr.phi)
        inc = (own_depth + table[lin] * excess).astype(np.float32)
    elif sheets is None:
        inc = table[lin] * seg
    else:
        inc = table[lin] * seg * (1.0 - sheets.phi).astype(np.float32)
    acc += inc
    if shared is not None:
        eye = np.asarray(shared[0], dtype=np.float32)
        Lf = np.asarray(L, dtype=np.float32)
        # the paths' separation per unit of light path where no plane is known (a closed or
        # mixed voxel): 2 sin(theta/2), theta between the view and the light
        perp = np.sqrt(np.maximum(2.0 - 2.0 * np.einsum("vk,vk->v", eye, Lf), 0.0))
        # per ray and per cell, one gather each: [view, light, perp], [ratio, 1/size, n, w]
        rays = np.concatenate([eye, Lf, perp[:, None]], axis=1)
        cells = frame.dense(np.concatenate([np.asarray(shared[1])[:, None],
                                            np.asarray(shared[2])[:, None],
                                            np.asarray(shared[3]),
                                            np.asarray(shared[4])[:, None]], axis=1))
        # every separation per unit of light path is >= sin(theta) (the part of L across V),
        # so a cell of size l shares nothing beyond s = l / sin(theta): a cheap first test
        sin_t = np.sqrt(np.maximum(1.0 - np.einsum("vk,vk->v", eye, Lf) ** 2, 0.0))
        inv_dense = cells[:, 1].copy()
        hacc = np.zeros(V, dtype=np.float32)
        hout = np.zeros(V, dtype=np.float32)
        # the own pieces lie anywhere along the centre's half path (up to a point light
        # inside the voxel: a step's far end is min(t, t_end), walk.t runs on to the face)
        c = cells[lin]
        hacc += inc * c[:, 0] * _shared_share(0.0, np.minimum(walk.t, walk.t_end), rays, c)
    if sheets is not None:
        # ids in the narrowest dtype (a dense copy per light pass; -1: no voxel)
        main = np.full(len(table), -1, dtype=np.int32 if sheets.main.max(initial=0) < 2 ** 31 - 1
                       else np.int64)
        main[frame.lin] = sheets.main
        share = frame.dense(sheets.main_share)
        own_main, own_share = sheets.main, sheets.main_share.astype(np.float32)
    while True:
        stop = walk.done() | (acc > OPAQUE_TAU)
        keep = walk.retire(stop)
        if keep is not None:
            tau[walk.ids[stop]] = acc[stop]
            if shared is not None:
                hout[walk.ids[stop]] = hacc[stop]
                hacc = hacc[keep]
            walk.keep(keep)
            acc = acc[keep]
        if not len(walk):
            break
        if sheets is not None:  # rays only move on: once none is near, none will be
            near = (walk.t < SHEET_REACH) & (walk.t_end >= 0)  # (frozen rays: t_end -1)
            if not near.any():
                sheets = None
        lin, seg = walk.step()
        if sheets is None:
            inc = table[lin] * seg
        else:
            ids = walk.ids
            same = near & (main[lin] == own_main[ids])
            inc = table[lin] * seg * np.where(same, 1.0 - own_share[ids] * share[lin], 1.0)
        acc += inc
        if shared is not None:  # (only where the step crossed pieces: most cells are empty)
            t1 = np.minimum(walk.t, walk.t_end)
            t0 = t1 - seg
            nz = np.flatnonzero((inc > 0) & (t0 * sin_t[walk.ids] * inv_dense[lin] < 1.0))
            if len(nz):
                c = cells[lin[nz]]
                t = t1[nz]
                hacc[nz] += inc[nz] * c[:, 0] * _shared_share(t0[nz], t, rays[walk.ids[nz]], c)
    T = np.exp(-tau.astype(np.float64))
    # (a share of obstacles never outweighs them: H <= the light path's depth)
    return T if shared is None else (T, np.minimum(hout, tau).astype(np.float64))


def _shared_share(s0, s1, rays, cells):
    """:func:`_plane_share` from the walk's gathered rows: ``rays`` (R, 7) [view, light, perp],
    ``cells`` (R, 6) [ratio, 1 / size, plane normal, flat weight]."""
    return _plane_share(s0, s1, rays[:, 0:3], rays[:, 3:6], rays[:, 6], cells[:, 1],
                        cells[:, 2:5], cells[:, 5])


def _plane_share(s0, s1, view, light, perp, inv_size, side, share):
    """(R,) :func:`_overlap` of a crossed voxel's obstacles: the share ``share`` of them lying
    in its mean plane (normal ``side``, :func:`mean_plane`) are flat, so the paths'
    separation there is the shift between the points where they cross that plane,
    s |L - (n.L / n.V) V| at distance s along the light path (none where the eye path never
    reaches the plane: n.L / n.V <= 0; far where it is edge-on to the eye); the rest by the
    paths' own separation 2 s sin(theta/2) (``perp``)."""
    out = (1.0 - share) * _overlap(s0, s1, perp, inv_size)
    nl = np.einsum("rk,rk->r", side, light)
    nv = np.einsum("rk,rk->r", side, view)
    ok = np.flatnonzero((nl * nv > 0) & (np.abs(nv) > 1e-6) & (share > 0))
    if len(ok):
        d = light[ok] - (nl[ok] / nv[ok])[:, None] * view[ok]
        shift = np.sqrt(np.einsum("rk,rk->r", d, d))
        out[ok] += share[ok] * _overlap(s0 if np.ndim(s0) == 0 else s0[ok], s1[ok], shift,
                                        inv_size[ok])
    return out


def _overlap(s0, s1, spread, inv_size):
    """(R,) share of the obstacles on a light path between distances ``s0`` and ``s1`` (voxels)
    from the shaded point that block its eye path too, averaged over that segment: the two
    paths are d = s * ``spread`` apart at distance s, and an obstacle shifted by d still
    covers its set covariogram's share of itself -- that of a disc of the sheets' hydraulic
    diameter l = 4 A / P, c(x) = (2/pi)(acos x - x sqrt(1 - x^2)), x = d / l (0 beyond l),
    whose slope at 0, -4 / (pi l) = -P / (pi A), is every convex piece's for shifts in random
    directions. The mean over the segment is exact, from c's antiderivative."""
    k = spread * inv_size
    x0, x1 = np.minimum(k * s0, 1.0), np.minimum(k * s1, 1.0)
    dx = k * (s1 - s0)  # (not clipped: c is 0 beyond x = 1, and that part counts)
    wide = dx > 1e-4
    out = (_covariogram_integral(x1) - _covariogram_integral(x0)) / np.where(wide, dx, 1.0)
    short = np.flatnonzero(~wide & (x0 < 1.0))  # a short or unseparated segment: c at its middle
    if len(short):
        xm = np.minimum(0.5 * k[short] * (s0[short] + s1[short]) if np.ndim(s0) else
                        0.5 * k[short] * (s0 + s1[short]), 1.0)
        out[short] = (2.0 / np.pi) * (np.arccos(xm) - xm * np.sqrt(1.0 - xm * xm))
    return out


def _covariogram_integral(x):
    """Antiderivative of the disc covariogram (2/pi)(acos x - x sqrt(1 - x^2)), 0 at x = 1."""
    r = np.sqrt(1.0 - x * x)
    return (2.0 / np.pi) * (x * np.arccos(x) - r + r * r * r / 3.0)


class _MainSheets:
    """core.correlation's main sheet and share, read by the light walk as core.sheets' are."""

    def __init__(self, main, share):
        self.main, self.main_share = main, share


def own_light_depth(rho, omega, light):
    """(V,) optical depth that a voxel's own pieces put between its facets and ``light``
    (V, 3) under the correlation model (core.correlation): -ln of the share of the facets'
    projected area toward the light that is front-most, (1 - T) / nbar with nbar = rho / A the
    exp model's mean depth over the voxel (A: the unit cube's projected area) and
    T = exp(-omega nbar) the measured transmittance. Poisson facets (omega 1) give
    (1 - e^-nbar) / nbar, about the plain model's exp(-nbar / 2); one sheet gives 0."""
    nbar = rho / np.abs(light).sum(axis=1)
    x = omega * nbar
    small = x < 1e-6
    lit = np.where(small, omega * (1.0 - 0.5 * x), -np.expm1(-x) / np.where(small, 1.0, nbar))
    # (union <= sum: lit <= 1; an interpolated omega may overshoot it)
    return -np.log(np.clip(np.where(nbar > 0, lit, 1.0), 1e-300, 1.0))


def shared_light_depth(texture, light, view, sigma_eye, gamma=1.0, frame=None):
    """((V,) T, (V,) H): each voxel's light transmittance and the optical depth its eye path
    shares with its light path, under the correlated model (core.correlation).

    The two paths leave a shaded point at the angle theta and are 2 s sin(theta/2) apart at
    distance s; an obstacle the light path crosses there blocks the eye path too with the
    share of itself that a shift by that much leaves over itself (:func:`_overlap`, for its
    own size l: the sheet size of *its* voxel, core.correlation's area-weighted 4 A / P of that
    voxel's sheets),
    not the shaded voxel's. H sums, along the light walk, each crossed voxel's light depth
    (as the walk counts it: omega, the own voxel's front-most share, the facet's own sheet
    left out) times that share times sqrt(sigma_eye / sigma_light) of the crossed voxel (the
    shared depth is the geometric mean of what the obstacles put on each path), at most the
    light path's depth; the march caps it by the eye path's too."""
    frame = frame or _Frame(texture)
    L, _ = light.toward(frame.centres)
    return light_transmittance(texture, light, gamma, frame,
                               (view,) + _sharing(texture, L, sigma_eye, gamma))


def _sharing(texture, L, sigma_eye, gamma):
    """Per voxel, toward the light directions ``L`` (V, 3): sqrt(sigma_eye / sigma_light) of
    its pieces, 1 / its sheets' size (voxel units) and its pieces' mean plane and flatness
    (:func:`mean_plane`) -- what :func:`_plane_share` needs of an obstacle."""
    corr = texture.correlation
    sigma_light = gamma * texture.density_at(L) * corr.interpolate(L)
    ok = sigma_light > 0
    ratio = np.where(ok, np.sqrt(np.asarray(sigma_eye, np.float64)
                                 / np.where(ok, sigma_light, 1.0)), 1.0)
    inv_size = 1.0 / np.maximum(corr.size, 1e-6)
    plane, planar = mean_plane(texture)
    return ratio, inv_size, plane, planar


def mean_plane(texture):
    """((V, 3) normal, (V,) weight): each voxel's pieces' mean plane, the principal axis of
    their orientation tensor M = sum S N N^T / sum S (the improved type's points; its
    isotropic remainder adds S_r I / 3), and how flat they lie, w = (3 lambda_max - 1) / 2:
    1 for parallel pieces, 0 for isotropic ones. Other texture types hold no normals per
    piece: w = 0 (the paths' own separation stands for every obstacle there)."""
    V = texture.n_voxels
    normal, S = getattr(texture, "normal", None), getattr(texture, "S", None)
    key = (id(normal), id(S), V)
    cached = getattr(texture, "_mean_plane", None)
    if cached is not None and cached[0] == key:
        return cached[1]
    offsets = getattr(texture, "offsets", None)
    if normal is None or S is None or offsets is None or V == 0:
        return np.zeros((V, 3)), np.zeros(V)
    owner = texture.owner
    M = np.zeros((V, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            M[:, a, b] = M[:, b, a] = np.bincount(owner, weights=S * normal[:, a] * normal[:, b],
                                                  minlength=V)
    rS = getattr(texture, "rS", None)
    tot = np.bincount(owner, weights=S, minlength=V)
    if rS is not None:
        M += (rS / 3.0)[:, None, None] * np.eye(3)
        tot = tot + rS
    M /= np.where(tot > 0, tot, 1.0)[:, None, None]
    lam, vec = np.linalg.eigh(M)  # ascending
    w = np.clip(1.5 * lam[:, 2] - 0.5, 0.0, 1.0)
    out = (vec[:, :, 2], np.where(tot > 0, w, 0.0))
    try:  # kept for the next render while the texture holds the same point arrays
        texture._mean_plane = (key, out)
    except AttributeError:
        pass
    return out


def hotspot_depth(sigma_eye, sigma_light, tau_light, view, light, facet_voxels):
    """(V,) optical depth the eye and shadow paths share near each voxel (see the module
    docstring), capped by the light path's own depth; ``facet_voxels`` in voxel units."""
    cos = np.clip(np.einsum("vk,vk->v", view, light), -1.0, 1.0)
    half_sin = np.sqrt(np.maximum(0.5 * (1.0 - cos), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        shared = np.sqrt(sigma_eye * sigma_light) * facet_voxels / (4.0 * half_sin)
    return np.minimum(np.where(half_sin > 0, shared, np.inf), tau_light)


def cached_transmittance(texture, light, gamma=1.0, frame=None, cache=None) -> np.ndarray:
    """:func:`light_transmittance`, kept in ``cache`` (a dict the caller owns, for one texture
    it does not change) under the light and gamma: it depends on neither the camera nor the
    world, so previews of one bake from new viewpoints skip every light walk."""
    if cache is None:
        return light_transmittance(texture, light, gamma, frame)
    key = ("T", json.dumps(light.to_dict(), sort_keys=True), float(gamma))
    T = cache.get(key)
    if T is None:
        T = cache[key] = light_transmittance(texture, light, gamma, frame)
    return T


def world_occlusion(texture, view, directions, gamma=1.0, frame=None, cache=None) -> np.ndarray:
    """(V,) share of the uniform world's light that reaches each voxel's facets seen along
    ``view``: the world as len(directions) suns of equal irradiance, each shadowed by its light
    transmittance, over the same suns unshadowed (so open space is exactly 1, and each facet's
    own cosines weigh the directions)."""
    frame = frame or _Frame(texture)
    V = texture.n_voxels
    lit, open_ = np.zeros(V), np.zeros(V)
    one = np.ones((V, 3))
    for d in np.asarray(directions, dtype=np.float64):
        sun = Light("sun", direction=tuple(d), strength=1.0)
        L = np.broadcast_to(d, (V, 3))
        # diffuse weights: the world term it scales (texture.ambient) is diffuse only
        j = texture.radiance(view, L, one, specular=False).sum(axis=1)
        T = cached_transmittance(texture, sun, gamma, frame, cache)
        lit += j * T
        open_ += j
    return np.where(open_ > 0, lit / np.where(open_ > 0, open_, 1.0), 1.0)


def iter_frame(texture, scene, gamma=1.0, hotspot=None, occlusion=0, cache=None):
    """Job: the per-voxel quantities of one frame: ``(frame, sigma (V,), emission (V, 3),
    boosted)``. ``boosted`` lists ``(j (V, 3), H (V,), g (V, 3))`` per light when ``hotspot``
    (facet size in scene units) is given or the texture is correlated -- that light's
    emission, its shared depth and the gradient of its light depth across the voxel
    (:func:`light_depth_gradient`; 0 but in the correlated model), kept apart because the
    march scales each by exp(min(H, tau_eye)) and by where along the ray it is; otherwise it
    is empty and every light is in ``emission``. ``occlusion`` > 0 shadows the world light
    through that many directions (:func:`world_occlusion`); 0 leaves it unshadowed.
    ``cache``: see :func:`cached_transmittance`."""
    frame = _Frame(texture)
    cam = scene.camera
    view = cam.view_dirs(frame.centres)
    sigma = gamma * texture.density_at(view)
    corr = getattr(texture, "correlation", None)
    # core.correlation: the voxel's measured extinction toward the eye is omega times the exp
    # model's; emission scales with it, so the radiance per unit coverage is unchanged
    eye = (np.ones(texture.n_voxels) if corr is None or "eye" not in CORRELATION_TERMS
           else corr.interpolate(view))
    sigma = sigma * eye
    world = np.asarray(scene.world, dtype=np.float64)
    emission = texture.ambient(view, world) * eye[:, None]
    if occlusion and world.any() and texture.n_voxels:
        yield Progress(0.0, f"world light: {occlusion} directions")
        emission = emission * world_occlusion(texture, view, direction_set(occlusion), gamma,
                                              frame, cache)[:, None]
    boosted = []
    n = max(1, len(scene.lights))
    for i, light in enumerate(scene.lights):
        yield Progress(i / n, f"light {i + 1} of {len(scene.lights)}: transmittance")
        L, dist = light.toward(frame.centres)
        E = np.broadcast_to(light.irradiance(dist), (texture.n_voxels, 3))
        corr_hot = corr is not None and "hotspot" in CORRELATION_TERMS
        if corr_hot:
            # the correlated model's own term: the obstacles the light walk crosses, each by
            # its own sheets' size (shared_light_depth); it depends on the camera through the
            # voxels' view directions only, so (T, H) is kept for the last camera per light
            # (a re-render with other samples or size walks nothing)
            light_key = json.dumps(light.to_dict(), sort_keys=True)
            seen = hashlib.blake2b(np.ascontiguousarray(view).tobytes(), digest_size=16).digest()
            hit = None if cache is None else cache.get(("TH", light_key, float(gamma)))
            if hit is not None and hit[0] == seen:
                T, H = hit[1], hit[2]
            else:
                T, H = shared_light_depth(texture, light, view, sigma, gamma, frame)
                if cache is not None:
                    cache[("TH", light_key, float(gamma))] = (seen, T, H)
                    cache.setdefault(("T", light_key, float(gamma)), T)
        else:
            T = cached_transmittance(texture, light, gamma, frame, cache)
        j = texture.radiance(view, L, E * T[:, None]) * eye[:, None]
        if hotspot is None and not corr_hot:
            emission = emission + j
        elif corr_hot:
            if "position" in CORRELATION_TERMS:
                # the unshared light depth's gradient: H moves with the seen point by the own
                # voxel's shared share of the depth (own_shared_share)
                tau_light = -np.log(np.maximum(T, np.exp(-OPAQUE_TAU - 1.0)))
                grad = light_depth_gradient(frame, tau_light) * (
                    1.0 - own_shared_share(texture, L, view, sigma, gamma))[:, None]
            else:
                grad = np.zeros((len(L), 3))
            boosted.append((j, H, grad))
        else:  # section 6.1's option for bakes of the plain model: one facet size
            tau_light = -np.log(np.maximum(T, np.exp(-OPAQUE_TAU - 1.0)))
            H = hotspot_depth(sigma, gamma * texture.density_at(L), tau_light, view, L,
                              hotspot / frame.grid.h)
            boosted.append((j, H, np.zeros((len(L), 3))))
    yield Progress(1.0, "per-voxel shading done")
    return frame, sigma, emission, boosted


# -- eye rays -------------------------------------------------------------------------------

def pixel_positions(width, height, samples, seed=JITTER_SEED):
    """(P*S,) x and y image positions: pixel centres (S = 1) or N-rooks stratified jitter."""
    cols, rows = np.meshgrid(np.arange(width), np.arange(height))
    cols, rows = cols.ravel().astype(np.float64), rows.ravel().astype(np.float64)
    if samples == 1:
        return cols + 0.5, rows + 0.5
    rng = np.random.default_rng(seed)
    P = len(cols)
    base = np.broadcast_to(np.arange(samples), (P, samples))
    sx = (rng.permuted(base, axis=1) + rng.random((P, samples))) / samples
    sy = (rng.permuted(base, axis=1) + rng.random((P, samples))) / samples
    return (cols[:, None] + sx).ravel(), (rows[:, None] + sy).ravel()


def _march(table, p, d, t_end, dims, runs=None, boxes=None):
    """Integrate rays through the (N, 4 + 7k) table [sigma, j, (j_i, H_i, g_i) x k]:
    (radiance (R, 3), transmittance (R,)). The k hot-spot-corrected lights' emission j_i is
    scaled by exp(min(H_i, tau)) with tau the ray's optical depth at the segment's middle, and
    by where along the segment its facets are lit (g_i, :func:`_position_factor`).
    ``runs``: (main sheet id (N,) int, its share (N,) float32, its side (N,) int8) per dense
    voxel, or None: a ray's consecutive voxels of one main sheet cover it as one surface
    (:func:`_sheet_run`). ``boxes``: (voxel row (N,) int32, -1 for none; lo (V, 3), hi (V, 3),
    extinction (V,) float32) or None: a segment's depth is its chord through its voxel's
    occupied box (core.subvoxel)."""
    R = len(p)
    Lout = np.zeros((R, 3), dtype=np.float32)
    Tout = np.ones(R, dtype=np.float32)
    if R == 0:
        return Lout, Tout
    boosted = (table.shape[1] - 4) // BOOSTED_COLUMNS
    # the boosted lights' depth gradients across their voxels (light_depth_gradient): none,
    # no work
    graded = [c for c in range(4, 4 + BOOSTED_COLUMNS * boosted, BOOSTED_COLUMNS)
              if np.any(table[:, c + 4:c + 7])]
    walk = _Walk(p, d, t_end, dims)
    T = np.ones(R, dtype=np.float32)
    L = np.zeros((R, 3), dtype=np.float32)
    tau = np.zeros(R, dtype=np.float32) if boosted else None
    if runs is not None:
        cur = np.full(R, -1, dtype=runs[0].dtype)
        cpos = np.zeros(R, dtype=np.float32)
        cneg = np.zeros(R, dtype=np.float32)
    while len(walk):
        lin, seg = walk.step()
        v = table[lin]
        s = v[:, 0]
        x = s * seg
        t1 = np.minimum(walk.t, walk.t_end)
        if boxes is not None:
            x, t1, seg = _box_depth(boxes, lin, p, d, walk.ids, t1, seg, x)
        if runs is not None:
            x, cur, cpos, cneg = _sheet_run(x, runs[0][lin], runs[1][lin], runs[2][lin], cur,
                                            cpos, cneg)
        om = -np.expm1(-x)
        small = x < SMALL_X
        # the series of om / s: seg while x is s * seg; a sheet run changes x (to 0 where the
        # voxel adds no coverage), so there it is x / s
        if runs is None and boxes is None:
            lead = seg
        else:
            lead = np.where(s > 0, x / np.where(s > 0, s, 1.0), seg)
        f = np.where(small, lead * (1.0 - 0.5 * x), om / np.where(small, 1.0, s))
        w = T * f
        L += v[:, 1:4] * w[:, None]
        if boosted:
            mid = tau + 0.5 * x
            if graded:  # (only where the step crossed pieces: most cells are empty)
                hit = np.flatnonzero(x > 0)
                ids = walk.ids[hit]
                q = _seen_offset(p[ids], d[ids], t1[hit], seg[hit], x[hit])
            for c in range(4, 4 + BOOSTED_COLUMNS * boosted, BOOSTED_COLUMNS):
                wc = w * np.exp(np.minimum(v[:, c + 3], mid))
                if c in graded:
                    wc[hit] *= _position_factor(v[hit, c + 4:c + 7], q)
                L += v[:, c:c + 3] * wc[:, None]
            tau += x
        T -= T * om
        stop = walk.done() | (T < OPAQUE_T)
        keep = walk.retire(stop)
        if keep is not None:
            ids = walk.ids[stop]
            Lout[ids] = L[stop]
            Tout[ids] = T[stop]
            walk.keep(keep)
            L, T = L[keep], T[keep]
            if boosted:
                tau = tau[keep]
            if runs is not None:
                cur, cpos, cneg = cur[keep], cpos[keep], cneg[keep]
    return Lout, Tout


def _box_depth(boxes, lin, p, d, ids, t1, seg, x):
    """A step's optical depth ``x`` (R,) where its voxel has an occupied box (``boxes``,
    :func:`_march`; rays ``p + t d`` (box coordinates) of ids ``ids``): the box's extinction
    times the segment's chord through it (core.subvoxel.box_chord), with the segment's end
    ``t1`` and length ``seg`` (R,) those of the chord (where along it its facets lie,
    :func:`_seen_offset`)."""
    from .subvoxel import box_chord

    row = boxes[0][lin]
    on = np.flatnonzero((row >= 0) & (x > 0))
    if not len(on):
        return x, t1, seg
    r = row[on]
    t0 = (t1[on] - seg[on]).astype(np.float64)
    pd, dd = p[ids[on]], d[ids[on]]
    corner = np.floor(pd + dd * (t0 + 0.5 * seg[on])[:, None])  # (the middle is inside)
    a, length = box_chord(pd + dd * t0[:, None] - corner, dd, seg[on].astype(np.float64),
                          boxes[1][r], boxes[2][r])
    x, t1, seg = x.copy(), t1.copy(), seg.copy()
    x[on] = boxes[3][r] * length
    t1[on] = t0 + a + length
    seg[on] = length
    return x, t1, seg


def _seen_offset(p, d, t1, seg, x):
    """(R, 3) float32: where the facets an eye segment reaches sit on average, from its
    voxel's centre (voxel units): rays ``p + t d`` (box coordinates), the segment ending at
    ``t1`` after ``seg``, of optical depth ``x``, which weighs its points by exp(-x s / seg),
    so they sit at s = seg m(x) from its start, m(x) = 1/x - 1/(e^x - 1) (1/2 for a
    transparent voxel, the entry point of an opaque one)."""
    small = x < 1e-3
    safe = np.where(small, 1.0, x)
    m = np.where(small, 0.5 - x / 12.0, 1.0 / safe - 1.0 / np.expm1(np.minimum(safe, 80.0)))
    t0 = (t1 - seg).astype(np.float64)
    centre = np.floor(p + d * (t0 + 0.5 * seg)[:, None]) + 0.5  # (the middle is inside)
    return (p + d * (t0 + seg * m)[:, None] - centre).astype(np.float32)


def _position_factor(g, q):
    """(R,) how much more light the facets at ``q`` (:func:`_seen_offset`) carry than their
    voxel's mean when its light varies linearly across it, T(q) = T_centre (1 - g . q)
    (:func:`light_depth_gradient`; its mean over the voxel is the centre's): 1 - g . q, never
    below 0. Linear in g: a gradient measured with noise, symmetric about the true one, adds
    nothing on average."""
    return np.maximum(1.0 - np.einsum("rk,rk->r", g, q), 0.0)


def own_shared_share(texture, light, view, sigma_eye, gamma=1.0):
    """(V,) the share of a voxel's own light depth that its eye path shares: the overlap of
    its own obstacles over the centre's half path toward ``light`` (V, 3) (the first step of
    :func:`shared_light_depth`'s walk, :func:`_plane_share`) times sqrt(sigma_eye /
    sigma_light), at most 1. Moving a point across the voxel by q changes its light depth by
    g . q and the depth its paths share by this share of it, so the light the march gives it,
    exp(-tau + min(H, tau_eye)), changes by (1 - share) g . q: 1 at the opposition (the two
    paths one, every seen facet lit wherever it lies), 0 for obstacles far smaller than the
    paths' separation."""
    ratio, inv_size, plane, planar = _sharing(texture, light, sigma_eye, gamma)
    L = np.asarray(light, dtype=np.float64)
    perp = np.sqrt(np.maximum(2.0 - 2.0 * np.einsum("vk,vk->v", view, L), 0.0))
    with np.errstate(divide="ignore"):
        half = np.min(0.5 / np.abs(L), axis=1)  # the centre to the voxel's face along L
    c = _plane_share(0.0, half, np.asarray(view, np.float64), L, perp, inv_size, plane, planar)
    return np.clip(ratio * c, 0.0, 1.0)


def light_depth_gradient(frame, tau):
    """(V, 3): the gradient of the light depth ``tau`` (V,) across each voxel (voxel units),
    the correlated model's "position" term (:func:`_position_factor`), by central differences
    between its active neighbours' depths (one-sided beside an empty voxel, 0 with neither):
    the voxel's own extinction along the light and the canopy's shape across it.

    The walk measures one light depth per voxel, at its centre, for all its facets; but the
    facets an eye ray reaches first lie toward the eye, and where the light comes from the
    eye's side they are lit more than the voxel's mean, from behind less -- on a coarse grid
    of a dense crown, a whole voxel's worth of depth (the sample tree far, 50^3: -7 % without
    it, docs/fidelity.md)."""
    tau = np.asarray(tau, dtype=np.float64)
    dense = frame.dense(tau)
    on = frame.dense(np.ones(len(tau), dtype=np.float32)) > 0
    pad = frame.pad
    g = np.zeros((len(tau), 3))
    for k, stride in enumerate((pad[1] * pad[2], pad[2], 1)):
        up, down = frame.lin + stride, frame.lin - stride
        hu, hd = on[up], on[down]
        g[:, k] = np.where(hu & hd, 0.5 * (dense[up] - dense[down]),
                           np.where(hu, dense[up] - tau, np.where(hd, tau - dense[down], 0.0)))
    return g


def _sheet_run(x, main, share, side, cur, cpos, cneg):
    """The eye side of sheet continuity: (optical depth (R,), run sheet, run coverages).

    A voxel's pieces of its main sheet cover ``u = 1 - exp(-share x)`` of the rays crossing
    it (x: the segment's optical depth). A surface crossed once is hit in at most one of the
    voxels it spans along a ray, so along a run of voxels with one main sheet its chances add,
    where independent voxels multiply their transmittances; the run keeps them per side the
    sheet faces along the ray (``side`` = sign of its area vector . the view direction): a
    closed body's far side lies behind its near side, so the run covers max(C+, C-) and a
    voxel adds (C' - C) / (1 - C) given that the ray missed the sheet so far. An empty
    voxel (main -1) keeps the run (a sheet touching the ray's voxels by a corner); a voxel of
    another main sheet starts a new one. The rest of the voxel, 1 - share, stays
    independent."""
    here = main >= 0
    same = here & (main == cur)
    u = -np.expm1(-share * x)
    before = np.where(same, np.maximum(cpos, cneg), 0.0)
    pos = np.where(same, cpos, 0.0) + np.where(side >= 0, u, 0.0)
    neg = np.where(same, cneg, 0.0) + np.where(side <= 0, u, 0.0)
    after = np.minimum(np.maximum(pos, neg), 1.0)
    u_eff = np.clip((after - before) / np.maximum(1.0 - before, 1e-6), 0.0, 1.0 - 1e-6)
    x_new = (1.0 - share) * x - np.log1p(-u_eff)
    # an empty voxel (x = 0) keeps the run as it was
    return (np.where(here, x_new, x).astype(np.float32), np.where(here, main, cur),
            np.where(here, np.minimum(pos, 1.0), cpos).astype(np.float32),
            np.where(here, np.minimum(neg, 1.0), cneg).astype(np.float32))


def iter_render(texture, scene, samples=1, gamma=1.0, chunk=DEFAULT_CHUNK, hotspot=None,
                occlusion=0, cache=None):
    """Job: render ``texture`` with ``scene`` (a Scene, dict or path). Returns (H, W, 4) float32,
    linear, premultiplied alpha, top row first. ``hotspot``: the facets' size in scene units
    turns on the eye/shadow correlation correction (module docstring); None: the method's
    independent attenuations. ``occlusion``: directions (6..4096) through which the world
    light is shadowed; 0: unshadowed. ``cache``: a dict kept between renders of this texture
    (:func:`cached_transmittance`)."""
    scene = load_scene(scene)
    if not (_is_int(samples) and samples >= 1):
        raise InputError(f"samples must be an integer >= 1, got {samples!r}")
    samples = int(samples)
    if not (np.isfinite(gamma) and 0 <= gamma <= MAX_GAMMA):
        raise InputError(f"gamma must be a number in 0..{MAX_GAMMA:g}, got {gamma!r}")
    if not (_is_int(chunk) and chunk >= 1):
        raise InputError(f"chunk must be >= 1, got {chunk!r}")
    if hotspot is not None and not (np.isfinite(hotspot) and hotspot > 0):
        raise InputError(f"hotspot (facet size) must be a positive number, got {hotspot!r}")
    if not (_is_int(occlusion) and (occlusion == 0 or 6 <= occlusion <= MAX_DIRECTIONS)):
        raise InputError(f"occlusion must be 0 (off) or 6..{MAX_DIRECTIONS} directions, "
                         f"got {occlusion!r}")
    chunk = int(chunk)
    check_render(texture, scene, int(samples), chunk, hotspot)  # before anything scales
    cam = scene.camera
    W, H = cam.width, cam.height
    world = np.asarray(scene.world, dtype=np.float32)
    frame, sigma, emission, boosted = yield from scaled(
        iter_frame(texture, scene, gamma, hotspot, int(occlusion), cache), 0.0, 0.3)
    table = np.zeros((int(np.prod(frame.pad)), 4 + BOOSTED_COLUMNS * len(boosted)),
                     dtype=np.float32)
    table[frame.lin, 0] = sigma
    table[frame.lin, 1:4] = emission
    for i, (j, shared, grad) in enumerate(boosted):
        c = 4 + BOOSTED_COLUMNS * i
        table[frame.lin, c:c + 3] = j
        table[frame.lin, c + 3] = shared
        table[frame.lin, c + 4:c + 7] = grad
    view = cam.view_dirs(frame.centres)
    runs = _runs(texture, frame, view)
    boxes = _boxes(texture, frame, view, sigma)
    xs, ys = pixel_positions(W, H, samples)
    n = len(xs)
    rgb = np.zeros((n, 3), dtype=np.float32)
    trans = np.ones(n, dtype=np.float32)
    empty = texture.n_voxels == 0
    for start in range(0, n, chunk):
        sl = slice(start, min(n, start + chunk))
        o, d = cam.image_plane(xs[sl], ys[sl])
        if not empty:
            p = frame.to_box(o)
            t_in, t_out = _box_entry(p, d, frame.dims)
            hit = np.flatnonzero(t_out > t_in)
            entry = p[hit] + d[hit] * t_in[hit, None]
            Lh, Th = _march(table, entry, d[hit], (t_out - t_in)[hit], frame.dims, runs,
                            boxes)
            rgb[start + hit] = Lh
            trans[start + hit] = Th
        yield Progress(0.3 + 0.7 * sl.stop / n, f"rays {sl.stop} of {n}")
    rgb += trans[:, None] * world
    img = np.concatenate([rgb, (1.0 - trans)[:, None]], axis=1)
    img = img.reshape(H * W, samples, 4).mean(axis=1)
    return np.ascontiguousarray(img.reshape(H, W, 4), dtype=np.float32)


def _runs(texture, frame, view):
    """The dense (main sheet, share, side) arrays of :func:`_sheet_run`, or None: a texture
    with correlation data, "continuity" in CORRELATION_TERMS. ``view`` (V, 3): toward the eye."""
    corr = getattr(texture, "correlation", None)
    if (corr is None or corr.main is None or "continuity" not in CORRELATION_TERMS
            or texture.n_voxels == 0):
        return None
    main = np.full(int(np.prod(frame.pad)), -1, dtype=np.int32)
    main[frame.lin] = corr.main
    side = np.zeros(len(main), dtype=np.int8)
    side[frame.lin] = np.sign(np.einsum("vk,vk->v", corr.side, view)).astype(np.int8)
    return main, frame.dense(corr.share), side


def _boxes(texture, frame, view, sigma):
    """:func:`_march`'s ``boxes`` (core.subvoxel.view_boxes toward ``view`` (V, 3) of the
    eye-side extinction ``sigma`` (V,)), only the voxels whose box is not the whole voxel; or
    None: no box, or "extent" not in CORRELATION_TERMS."""
    from .subvoxel import view_boxes

    corr = getattr(texture, "correlation", None)
    extent = None if corr is None else getattr(corr, "extent", None)
    if extent is None or "extent" not in CORRELATION_TERMS or texture.n_voxels == 0:
        return None
    part = np.flatnonzero(np.any(extent[..., 0] > 0, axis=1) | np.any(extent[..., 1] < 1, axis=1))
    if not len(part):
        return None
    lo, hi, c = view_boxes(extent[part], view[part], sigma[part])
    row = np.full(int(np.prod(frame.pad)), -1, dtype=np.int32)
    row[frame.lin[part]] = np.arange(len(part), dtype=np.int32)
    return row, lo.astype(np.float32), hi.astype(np.float32), c.astype(np.float32)


def _is_int(value) -> bool:
    """A whole number (not a bool, a string, None, NaN or infinity)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return False
    return bool(np.isfinite(value)) and float(value) == int(value)


def render(texture, scene, samples=1, gamma=1.0, chunk=DEFAULT_CHUNK, on_progress=None,
           hotspot=None, occlusion=0, cache=None):
    """Synchronous :func:`iter_render`."""
    return run(iter_render(texture, scene, samples=samples, gamma=gamma, chunk=chunk,
                           hotspot=hotspot, occlusion=occlusion, cache=cache), on_progress)


def render_timed(texture, scene, samples=1, gamma=1.0, chunk=DEFAULT_CHUNK, hotspot=None,
                 occlusion=0) -> tuple:
    """(image, stats dict: seconds, rays, samples) — for the CLI and the benchmark."""
    scene = load_scene(scene)
    t0 = time.perf_counter()
    img = render(texture, scene, samples=samples, gamma=gamma, chunk=chunk, hotspot=hotspot,
                 occlusion=occlusion)
    seconds = time.perf_counter() - t0
    rays = scene.camera.width * scene.camera.height * int(samples)
    return img, {"seconds": round(seconds, 4), "rays": rays, "samples": int(samples),
                 "rays_per_second": round(rays / seconds, 1) if seconds > 0 else None}
