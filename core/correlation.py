"""Correlation data: how far each voxel's own pieces are from the independent scatterers of
the exp(-rho) model, measured per direction pair at bake time (docs/method.md, section 6.0).

The method attenuates by exp(-rho l): exact for many small facets placed independently. Real
pieces are not: an opaque sheet crossing a voxel covers its cross-section once (a wall filling
a voxel lets nothing through where exp(-1) lets 37 % through), and a facet is never behind its
own flat sheet (where exp(-rho/2) shadows it). Per active voxel and per direction pair d_k (the
3 axes and 4 diagonals of core.directions' 14-set; d and -d cross the same rays), from the
voxel's pieces grouped by shell (core.sheets: sheets, joined across fold-backs; normals
oriented by their winding parity):

* a shell's coverage of the cross-section, ``u = (|sum S N.d| + sum S |N.d|) / (2 A)``
  (A = |dx|+|dy|+|dz|, the unit cube's projected area): a flat piece's projected area, a closed
  body's silhouette when its area vector vanishes; capped at 1 - T_SHEET_MIN;
* the voxel's transmittance with its shells opaque and independent of each other (the Boolean
  model), ``T = prod (1 - u)``: Poisson flakes give exp(-sum u), the exp model;
* the clumping index ``omega = -ln T / nbar`` (nbar: the exp model's mean depth rho / A from
  the same sums): Nilson's canopy clumping index, 1 for independent scatterers.

and per voxel ``phi``, the share of a facet's own sheet in the voxel's area weighted by the
sheet's flatness |sum A N| / sum A (a flat sheet never stands between its facets and the eye or
the light; a curved one can), and ``size``, the area-weighted mean size of its sheets in
voxels (the hydraulic diameter 4 area / perimeter: a square leaf's edge, twice a strip's
width). core.render uses them (omega toward eye and light, the own facets' front-most share
(1 - T) / nbar toward the light, and each voxel's sheet size as an obstacle in the
hot-spot term).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .directions import direction_set
from .jobs import map_runs


def pair_directions() -> np.ndarray:
    """(7, 3): one direction of each antipodal pair of the 14-set (core.directions): the 3
    axes, then the 4 diagonals with x > 0. Omega is the same for d and -d (the same rays)."""
    d = direction_set(14)
    return np.vstack([d[:3], d[6:][d[6:, 0] > 0]])


#: A sheet never covers more than this share of a cross-section (T >= T_SHEET_MIN): the
#: piece areas are exact, but a wall lying exactly in a voxel face plane must not give
#: infinite depth. exp(-5.5): a ray through it keeps 0.4 %.
T_SHEET_MIN = 2.0 ** -8
#: Stored omega range (log2, uint8 code): 1/8 .. 8.
OMEGA_LOG2 = 3.0
#: Stored code grids (:meth:`VoxelCorrelation.to_arrays`), coarser than their dtypes, each
#: rounded to nearest (unbiased): omega every 4th code around omega ~ 1 (within 3.3 %; 0.8 %
#: on the full grid; 4.8 % low at the clip's 8: the grid ends at code 252), phi and the main
#: share every 4th with 1 kept exact (within 0.8 %; 1.2 % at 0: the grid starts at code 3),
#: the size's float16 on 4 mantissa bits (within 3.2 %), and the main sheet's side every 16th
#: code (the renderer reads only its sign toward a ray: within 8 deg).
CODE_STEPS = {"omega": 4, "phi": 4, "share": 4, "size_bits": 4, "side": 16}
#: Main sheet ids are kept as codes below this (uint16, :func:`main_code`): only neighbours'
#: codes are ever compared.
MAIN_MOD = 1 << 16


def _unorm8(values, step):
    """[0, 1] -> unorm8 codes every ``step`` from 255 down (1 stays exact)."""
    from . import quantize

    return quantize.snap_codes(np.clip(values, 0.0, 1.0) * 255.0, step, 255, 255).astype(np.uint8)


def main_code(ids: np.ndarray) -> np.ndarray:
    """(n,) int64 codes in 0 .. MAIN_MOD - 1 of sheet ids (core.sheets: a sheet's lowest face
    index). Multiplicative (Fibonacci) hashing, the top 16 bits of id * 2^32/golden ratio
    modulo 2^32, not id modulo 2^16: a procedural mesh of leaves of 2^k faces has ids every
    2^k, and modulo 2^16 every 2^(16-k)-th leaf would share a code; hashed, two sheets collide
    with chance 2^-16 whatever their spacing."""
    h = (np.asarray(ids).astype(np.uint64) * np.uint64(2654435769)) & np.uint64(0xFFFFFFFF)
    return (h >> np.uint64(16)).astype(np.int64)


@dataclass
class VoxelCorrelation:
    """Per active voxel: clumping index per direction pair (V, 7) float64."""

    omega: np.ndarray
    phi: np.ndarray  # (V,) own-sheet share of the area, weighted by the sheet's flatness
    size: np.ndarray  # (V,) area-weighted mean sheet size 4 A / P, voxel units
    #: (V,) the main (largest) sheet's code (:func:`main_code`, < MAIN_MOD): equal codes in
    #: neighbouring voxels continue one surface (two sheets collide with chance 1 / MAIN_MOD)
    main: np.ndarray | None = None
    share: np.ndarray | None = None  # (V,) the main sheet's share of the voxel's area
    #: (V, 3) the main sheet's area vector sum S N in the voxel, normalised (0: it closes
    #: on itself there): which way the surface faces, for its side along a ray
    side: np.ndarray | None = None
    #: (V, 3, 2) [lo, hi] per axis of the box the voxel's pieces occupy (core.subvoxel), in
    #: the voxel's own coordinates; None: the whole voxel
    extent: np.ndarray | None = None

    def interpolate(self, dirs: np.ndarray) -> np.ndarray:
        """(V,) omega toward one direction per voxel (V, 3): weights |d.d_k|^INTERP_M over the
        pairs, normalised, on log omega (a product of transmittances stays a product)."""
        c = np.abs(np.asarray(dirs, dtype=np.float64) @ pair_directions().T)  # (V, 7)
        w = c ** INTERP_M
        lw = np.einsum("vk,vk->v", w, np.log(self.omega)) / w.sum(axis=1)
        return np.exp(lw)

    def to_arrays(self, n_voxels: int) -> dict:
        """The stored arrays (10 bytes a voxel): omega as uint8 codes of log2 omega over
        [-OMEGA_LOG2, OMEGA_LOG2], phi as unorm8, size as float16; with the main sheet 6 more
        (schema group "continuity"): its code (main_code) as uint16, its share as unorm8, its
        area vector's components as x * 127 + 128.

        Each is rounded to what the renderer needs (``CODE_STEPS``), on the grid its reader
        decodes: the dropped low bits are noise to deflate, and the correlation's bytes drop
        by a quarter (the sample tree at 128^3: 9.9 -> 7.2 bytes a voxel stored)."""
        from . import quantize

        if self.omega.shape != (n_voxels, 7) or self.phi.shape != (n_voxels,) \
                or self.size.shape != (n_voxels,):
            raise ValueError(f"correlation arrays do not match {n_voxels} voxels")
        x = np.clip(np.log2(self.omega) / OMEGA_LOG2, -1.0, 1.0)
        steps = CODE_STEPS
        out = {"corr_omega": quantize.snap_codes((x * 0.5 + 0.5) * 255.0, steps["omega"], 128,
                                                 255).astype(np.uint8),
               "corr_phi": _unorm8(self.phi, steps["phi"]),
               "corr_size": quantize.to_float16_coarse(self.size, steps["size_bits"])}
        if self.main is not None:  # the "continuity" group (5 bytes a voxel)
            if self.main.shape != (n_voxels,) or self.share.shape != (n_voxels,) \
                    or self.side.shape != (n_voxels, 3):
                raise ValueError(f"main sheet arrays do not match {n_voxels} voxels")
            out.update(corr_main=(self.main % MAIN_MOD).astype(np.uint16),
                       corr_share=_unorm8(self.share, steps["share"]),
                       corr_side=quantize.snap_codes(np.clip(self.side, -1.0, 1.0) * 127.0
                                                     + 128.0, steps["side"], 128, 255)
                       .astype(np.uint8))
        if self.extent is not None:  # the "extent" group (3 bytes a voxel)
            from . import subvoxel

            if self.extent.shape != (n_voxels, 3, 2):
                raise ValueError(f"the occupied boxes do not match {n_voxels} voxels")
            out["corr_extent"] = subvoxel.encode(self.extent)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict, n_voxels: int):
        """Pop the optional arrays (all three or none) -> VoxelCorrelation or None; ValueError
        naming a misshapen one."""
        from . import quantize

        want = {"corr_omega": ((n_voxels, 7), np.uint8), "corr_phi": ((n_voxels,), np.uint8),
                "corr_size": ((n_voxels,), np.float16)}
        got = {k: arrays.pop(k) for k in list(want) if k in arrays}
        runs = {"corr_main": ((n_voxels,), np.uint16), "corr_share": ((n_voxels,), np.uint8),
                "corr_side": ((n_voxels, 3), np.uint8)}
        have = {k: arrays.pop(k) for k in list(runs) if k in arrays}
        ext = arrays.pop("corr_extent", None)
        if not got:
            if have or ext is not None:
                raise ValueError("the main sheet arrays (corr_main, corr_share, corr_side) and "
                                 "corr_extent need the correlation arrays beside them")
            return None
        for name, (shape, dtype) in want.items():
            a = got.get(name)
            if a is None or a.shape != shape or a.dtype != dtype:
                raise ValueError(f"array {name!r} must be {shape} {np.dtype(dtype).name}"
                                 + ("" if a is None else f", got {a.shape} {a.dtype}"))
        omega = 2.0 ** ((got["corr_omega"].astype(np.float64) / 255.0 * 2.0 - 1.0) * OMEGA_LOG2)
        size = quantize.from_float16(got["corr_size"], np.float64)
        if not np.all(np.isfinite(size) & (size >= 0)):
            raise ValueError("array 'corr_size' must hold finite sizes >= 0")
        main = share = side = None
        if have:  # the optional "continuity" group (core.schema checks it comes whole)
            for name, (shape, dtype) in runs.items():
                a = have.get(name)
                if a is None or a.shape != shape or a.dtype != dtype:
                    raise ValueError(f"array {name!r} must be {shape} {np.dtype(dtype).name}")
            main = have["corr_main"].astype(np.int64)
            share = quantize.unorm_decode(have["corr_share"], 8, np.float64)
            side = (have["corr_side"].astype(np.float64) - 128.0) / 127.0
        extent = None
        if ext is not None:
            from . import subvoxel

            if ext.shape != (n_voxels, 3) or ext.dtype != np.uint8:
                raise ValueError(f"array 'corr_extent' must be {(n_voxels, 3)} uint8")
            extent = subvoxel.decode(ext)
        return cls(omega, quantize.unorm_decode(got["corr_phi"], 8, np.float64), size,
                   main, share, side, extent)


def _pair_abs(x, y, z):
    """(7, m) |v . d_k| of the vectors (x, y, z) (m,) each for :func:`pair_directions` (the 3
    axes, then the diagonals (1, +-1, +-1) / sqrt 3), without a matrix product."""
    out = np.empty((7, len(x)))
    np.abs(x, out=out[0])
    np.abs(y, out=out[1])
    np.abs(z, out=out[2])
    p, m = x + y, x - y
    for k, (a, sz) in enumerate(((p, 1.0), (p, -1.0), (m, 1.0), (m, -1.0)), 3):
        r = out[k]
        (np.add if sz > 0 else np.subtract)(a, z, out=r)
        np.abs(r, out=r)
    out[3:] *= _DIAG
    return out


def _row_sums(ids, rows, n):
    """(k, n) sums of each row of ``rows`` (k, m) over ``ids`` (m,) < n: a bincount a row
    (one bincount of all rows, ids offset per row, is slower: it builds k m indices)."""
    out = np.empty((len(rows), n))
    for k, r in enumerate(rows):
        out[k] = np.bincount(ids, weights=r, minlength=n)
    return out


#: The diagonals' components (tests/test_render.py checks _pair_abs against pair_directions).
_DIAG = float(pair_directions()[3, 0])

#: Interpolation exponent over the 7 pairs (45-55 deg apart): the basic type's measured
#: exponent for the 14-direction set (core.textures.basic.DEFAULT_M[14]).
INTERP_M = 6.0
#: Pieces per block (about; blocks end between voxels).
PIECE_BLOCK = 1 << 17


def voxel_correlation(voxel: np.ndarray, face: np.ndarray, S: np.ndarray, face_two_sided: np.ndarray,
                      face_normals: np.ndarray, sheet: np.ndarray, sheet_size: np.ndarray,
                      n_voxels: int, sheet_flat: np.ndarray | None = None,
                      face_weight: np.ndarray | None = None,
                      shell: np.ndarray | None = None) -> VoxelCorrelation:
    """:class:`VoxelCorrelation` from voxel-sorted pieces (voxel, face, S: relative area, alpha
    included), and per face ``face_two_sided``, ``face_normals`` (oriented along their sheet:
    core.sheets.face_sheets' flip), ``sheet`` and ``shell`` (core.sheets.face_sheets; None:
    every sheet its own shell); per sheet ``sheet_size`` (voxels) and ``sheet_flat`` (|sum A N|
    / sum A; None: every sheet flat). A sheet is taken as two-sided when its first piece in the
    voxel is (sheets rarely mix the two).

    The coverage is per *shell* (a sheet, or sheets joined across fold-backs: a thin closed
    leaf's two layers, whose rays cross both or neither), estimated from two sums over its
    pieces, the area S and the area vector sum S N: ``u = (|sum S N . d| + sum S |N . d|) /
    (2 A)`` -- exact for a flat piece of sheet (its projected area), the silhouette of a closed
    convex body (its area vector vanishes; each ray crosses it twice), in between for a curved
    sheet. The exp model's depth nbar_k = max(rho(d_k), rho(-d_k)) / A_k, per sheet: a two-sided
    sheet counts sum S |N . d|, a one-sided one its coverage (front faces only: a closed body's
    silhouette both ways). phi, size (and the flatness) stay per sheet: shading reads them."""
    V = n_voxels
    if len(voxel) == 0:
        return VoxelCorrelation(np.ones((0, 7)), np.ones(0), np.zeros(0),
                                np.zeros(0, dtype=np.int64), np.ones(0), np.zeros((0, 3)))
    dirs = pair_directions()
    area = np.abs(dirs).sum(axis=1)  # (7,) projected area of the unit cube
    if shell is None:
        shell = sheet
    # sheets ranked by (shell, sheet): grouping pieces by (voxel, rank) leaves each shell's
    # sheets side by side, so the shells' sums are sums over runs of sheet groups
    ids = np.unique(sheet)
    by = np.lexsort((ids, shell[ids]))
    rank_of = np.empty(int(ids.max()) + 1, dtype=np.int64)
    rank_of[ids[by]] = np.arange(len(ids))
    n_ids = len(ids)
    rank_face = rank_of[sheet]
    sheet_of_rank = ids[by]
    shell_of_rank = shell[sheet_of_rank]
    s_face = rank_face[face]
    n_cols = [np.ascontiguousarray(face_normals[:, c]) for c in range(3)]

    def block(a, b):
        v = voxel[a:b]
        starts = np.flatnonzero(np.concatenate([[True], v[1:] != v[:-1]]))
        n = len(starts)
        owner = np.repeat(np.arange(n), np.diff(np.append(starts, len(v))))
        key = owner * n_ids + s_face[a:b]
        if np.any(key[1:] < key[:-1]):  # the voxels' pieces come in face order: group sheets
            order = np.argsort(key, kind="stable")
            key, f, w = key[order], face[a:b][order], S[a:b][order]
        else:
            f, w = face[a:b], S[a:b]
        new = np.concatenate([[True], key[1:] != key[:-1]])
        gid = np.cumsum(new) - 1
        G = int(gid[-1]) + 1
        # (the sort by key keeps the voxels' order: owner is the sorted keys' voxel already)
        g_owner = owner[new]
        g_rank = key[new] - g_owner * n_ids
        g_sheet = sheet_of_rank[g_rank]
        # the shells: runs of sheet groups of one voxel and one shell
        g_shell = shell_of_rank[g_rank]
        h_new = np.concatenate([[True], (g_owner[1:] != g_owner[:-1])
                                | (g_shell[1:] != g_shell[:-1])])
        hid = np.cumsum(h_new) - 1
        H = int(hid[-1]) + 1
        h_owner = g_owner[h_new]
        g_S = np.bincount(gid, weights=w, minlength=G)
        gx, gy, gz = (np.bincount(gid, weights=w * col[f], minlength=G) for col in n_cols)
        # sum S |N.d| needs the pieces only where a sheet is curved in the voxel (flat ones,
        # most leaves: |sum S N . d|); those pieces' area vectors, and their compact group ids
        curved = np.sqrt(gx * gx + gy * gy + gz * gz) < g_S * (1.0 - 1e-9)
        pc = np.flatnonzero(curved[gid])
        c_gid = np.cumsum(curved)[gid[pc]] - 1
        n_curved = int(np.count_nonzero(curved))
        cx, cy, cz = (w[pc] * col[f[pc]] for col in n_cols)
        two = face_two_sided[f[new]]
        one = not two.all()
        # a voxel's shells are mostly one sheet each (H == G): their sums are the sheets'
        same = H == G
        h_S = g_S if same else np.bincount(hid, weights=g_S, minlength=H)
        hx, hy, hz = (gx, gy, gz) if same else \
            (np.bincount(hid, weights=c, minlength=H) for c in (gx, gy, gz))
        # a layer of a thin shell (core.shells: weight 1 - c/2 on its area) stands for the
        # shell's one surface together with its other layer: it covers its whole footprint,
        # u / wt, with the share wt of its transmittance, (1 - u / wt)^wt -- two twin layers
        # then let 1 - u through, as one surface, where two half-weight sheets let (1 - u/2)^2
        wt = None
        if face_weight is not None:
            # only the groups holding a layer (weight below 1) sum anything else than g_S
            # (w / 1 is w): summed over those groups' pieces alone, in the same order
            layer = face_weight[f] < 1.0
            if layer.any():
                held = np.zeros(G, bool)
                held[gid[layer]] = True
                pick = np.flatnonzero(held[gid])
                geo = g_S.copy()
                geo[held] = np.bincount(gid[pick], weights=w[pick] / face_weight[f[pick]],
                                        minlength=G)[held]
                if not same:
                    geo = np.bincount(hid, weights=geo, minlength=H)
                wt = np.where(geo > 0, h_S / np.where(geo > 0, geo, 1.0), 1.0)
                if np.all(wt == 1.0):
                    wt = None
        # the 7 direction pairs as rows (7, groups), summed over groups row by row, or not
        # where the groups are already the runs (a voxel of one shell, a shell of one sheet)
        flat_proj = _pair_abs(gx, gy, gz)  # |sum S N . d| per sheet
        proj = flat_proj  # both sides' sum S |N.d|, per sheet
        if n_curved:
            proj = flat_proj.copy()
            proj[:, curved] = _row_sums(c_gid, _pair_abs(cx, cy, cz), n_curved)
        # the exp model's depth: both sides of a two-sided sheet, the front of one-sided
        # ones, per shell (a closed body's silhouette both ways, each wall one side)
        if same:
            u = proj + flat_proj
        else:
            u = _row_sums(hid, proj, H)
            u += _pair_abs(hx, hy, hz)
        u *= (0.5 / area)[:, None]
        if one:  # the one-sided sheets (closed bodies, few): their shells' front coverage
            o = np.flatnonzero(~two)
            h_o = hid[o]  # (sorted: runs of one shell, as np.unique would number them)
            o_first = np.concatenate([[True], h_o[1:] != h_o[:-1]])
            o_shell, o_h = h_o[o_first], np.cumsum(o_first) - 1
            k = len(o_shell)
            u_one = _row_sums(o_h, proj[:, o], k)
            u_one += _pair_abs(*(np.bincount(o_h, weights=c[o], minlength=k) for c in (gx, gy, gz)))
            u_one *= (0.5 / area)[:, None]
            nbar = proj.copy()
            nbar[:, o] = 0.0
            if n < G:
                nbar = _row_sums(g_owner, nbar, n)
            nbar *= (1.0 / area)[:, None]
            # their voxels' sums (+0 elsewhere: the same as a sum over every voxel)
            o_owner = h_owner[o_shell]
            v_first = np.concatenate([[True], o_owner[1:] != o_owner[:-1]])
            o_v = o_owner[v_first]
            nbar[:, o_v] += _row_sums(np.cumsum(v_first) - 1, u_one, len(o_v))
        else:
            nbar = (_row_sums(g_owner, proj, n) if n < G else proj) * (1.0 / area)[:, None]
        if wt is not None:
            u /= wt
        np.minimum(u, 1.0 - T_SHEET_MIN, out=u)
        np.negative(u, out=u)
        np.log1p(u, out=u)
        if wt is not None:
            u *= wt
        else:
            wt = np.ones(H)
        tau = -(_row_sums(h_owner, u, n) if n < H else u)
        tot = np.bincount(g_owner, weights=g_S, minlength=n)
        safe = np.where(tot > 0, tot, 1.0)
        # a flat own sheet never stands between a facet and the eye or the light; a curved one
        # (a blade, a pot) can beyond the voxel, so it counts as the others do by 1 - flatness
        fl = 1.0 if sheet_flat is None else sheet_flat[g_sheet]
        phi = np.bincount(g_owner, weights=g_S * g_S * fl, minlength=n) / safe ** 2
        size = np.bincount(g_owner, weights=g_S * sheet_size[g_sheet], minlength=n) / safe
        # the main shell: each voxel's largest (shells come sorted by voxel; ties: the first)
        h_start = np.flatnonzero(np.concatenate([[True], h_owner[1:] != h_owner[:-1]]))
        top = np.maximum.reduceat(h_S, h_start)
        is_top = h_S >= top[h_owner]
        first = np.flatnonzero(is_top & np.concatenate([[True], ~(is_top[1:] & (h_owner[1:] == h_owner[:-1])
                                                                 & is_top[:-1])]))
        first = first[np.concatenate([[True], h_owner[first][1:] != h_owner[first][:-1]])]
        main = main_code(g_shell[h_new][first])
        vec = np.stack([hx[first], hy[first], hz[first]], 1)
        norm = np.sqrt(vec[:, 0] * vec[:, 0] + vec[:, 1] * vec[:, 1]
                       + vec[:, 2] * vec[:, 2])[:, None]  # (np.linalg.norm's sum, in order)
        # a shell that closes on itself within the voxel (|sum S N| small) faces no side
        side = np.where(norm > 0.5 * h_S[first, None], vec / np.where(norm > 0, norm, 1.0), 0.0)
        # (a shell's layer: the share of its surface, both layers)
        omega = np.divide(tau, nbar, out=np.ones_like(tau), where=nbar > 0)
        np.clip(omega, 2.0 ** -OMEGA_LOG2, 2.0 ** OMEGA_LOG2, out=omega)
        return (np.ascontiguousarray(omega.T), np.where(tot > 0, phi, 1.0), size, main,
                h_S[first] / wt[first] / safe, side)

    parts = map_runs(block, voxel, PIECE_BLOCK)
    omega, phi, size, main, share, side = (np.concatenate([p[i] for p in parts])
                                           for i in range(6))
    if len(omega) != V:
        raise ValueError(f"pieces cover {len(omega)} voxels, expected {V}")
    return VoxelCorrelation(omega, phi, size, main.astype(np.int64), np.clip(share, 0.0, 1.0),
                            side)
