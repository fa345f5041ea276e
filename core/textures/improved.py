"""The improved type (docs/method.md#32-the-improved-type): one point per distinct micro-surface normal.

Registration. Surfels of a voxel whose normals fall in the same bin of an octahedral lattice
and that share a material merge into one point: S summed, normal the S-weighted mean,
Kd (front and back), Ks and n S-weighted. The lattice has ``ceil(180 / tol)`` cells per axis
(``merge_deg`` = tol, default 0.5 deg), so two normals in one bin differ by less than ~tol;
normals within tol of each other may still land in neighbouring bins and stay apart, which
costs a point, never accuracy. ``merge_deg = 0`` merges only identical normals. Pieces of one
face carry its exact normal, so they always merge. Keeping materials apart costs a point in
the rare voxel where two materials share a normal, and buys storage: a point stores its
material's index and a texture tint (S-weighted texture mean, 1 for untextured materials),
not its own Kd, Kd_back, Ks, n -- 10 bytes a point instead of 16.

Points and the remainder. A two-sided point stands for both faces of a leaf (+N with the
front colour, -N with the back), so it costs one point, not two. Each voxel keeps its K points
of largest S (``points = None``: all). The rest fold into a scalar remainder: its
one-sided-equivalent area S_r (two-sided counts twice) and S-weighted colour, treated as
isotropic -- density S_r / 4 in every direction (= sub-polygon area / 2, the method's note)
and diffuse emission with uniformly spread normals (core.shading).

Density, exact for K = all:  rho(V) = sum_i S_i c_i + S_r / 4, c_i = |N_i.V| for two-sided
points and max(0, N_i.V) for one-sided ones -- the method's sum S_i |V.N_i| over sub-polygons.
"""
from __future__ import annotations

from functools import cached_property

import numpy as np

from .. import colorspace, quantize as q
from ..jobs import map_blocks, map_runs
from ..mesh import FACE_BLOCK
from ..shading import facet_emission, isotropic_emission
from ..surfels import MaterialTable, Surfels
from .base import Texture, owners, segment_starts, sum_by, weighted_mean

DEFAULT_MERGE_DEG = 0.5


class ImprovedTexture(Texture):
    kind = "improved"
    def __init__(self, grid, voxels, params, offsets, normal, S, material, tint, table,
                 rS, r_kd, r_ks, r_n):
        super().__init__(grid, voxels, params)
        self.offsets = offsets  # (V+1,) int64
        self.normal, self.S = normal, S  # (P, 3), (P,)
        # (P,), (P, 3) or None (untextured: every tint 1), MaterialTable
        self.material, self.tint, self.table = material, tint, table
        self.rS, self.r_kd, self.r_ks, self.r_n = rS, r_kd, r_ks, r_n  # remainder, per voxel

    # a point's coefficients are its material's (points never mix materials), times its tint;
    # derived on first use (a bake that only stores the texture never needs them)
    @cached_property
    def owner(self):
        return owners(self.offsets)

    @cached_property
    def kd(self):
        kd = self.table.kd[self.material]
        return kd if self.tint is None else kd * self.tint

    @cached_property
    def kd_back(self):
        kd = self.table.kd_back[self.material]
        return kd if self.tint is None else kd * self.tint

    @cached_property
    def ks(self):
        return self.table.ks[self.material]

    @cached_property
    def n(self):
        return self.table.n[self.material]

    @cached_property
    def two_sided(self):
        return self.table.two_sided[self.material]

    # -- registration ---------------------------------------------------------------------
    @classmethod
    def register(cls, surfels: Surfels, grid, params, points: int | None = 24,
                 merge_deg: float = DEFAULT_MERGE_DEG, face_bins=None,
                 fold: bool = False) -> "ImprovedTexture":
        """``face_bins``: :func:`merge_order`'s bins of the surfels' faces, when the caller
        has them (they must be of ``merge_deg``). ``fold``: the groups beyond a voxel's K
        join their nearest kept point (:func:`fold_rest`; the correlated bake's) instead of
        the method's isotropic remainder."""
        vox, fn = surfels.voxel, surfels.face_normals
        face_bin, n_bins = _face_bins(fn, merge_deg) if face_bins is None else face_bins
        n_mat = len(surfels.table.ks)
        # every step below works within voxels: voxel-aligned chunks of the (voxel-sorted)
        # surfels register independently -- in THREADS threads -- and concatenate to exactly
        # the result of one pass
        fn_cols = [np.ascontiguousarray(fn[:, c]) for c in range(3)]
        args = (fn_cols, face_bin, n_bins, n_mat, grid.size, surfels.table, points, fold)
        parts = map_runs(lambda a, b: _register_part(surfels.slice(a, b), *args), vox,
                         REGISTER_CHUNK)
        cat = [None if parts[0][i] is None else np.concatenate([p[i] for p in parts])
               for i in range(10)]
        voxels, kept_counts, normal, S, mat, tint, rS, r_kd, r_ks, r_n = cat
        offsets = np.concatenate([[0], np.cumsum(kept_counts)]).astype(np.int64)
        return cls(grid, voxels, params, offsets, normal, S, mat, tint, surfels.table,
                   rS, r_kd, r_ks, r_n)

    @property
    def n_points(self):
        return int(len(self.S))

    # -- evaluation -----------------------------------------------------------------------
    def _coverage(self, c):
        return np.where(self.two_sided.reshape((-1,) + (1,) * (c.ndim - 1)), np.abs(c), np.maximum(c, 0.0))

    def density(self, dirs):
        c = self.normal @ np.asarray(dirs, dtype=np.float64).T  # (P, Q)
        w = self.S[:, None] * self._coverage(c)
        pts = np.zeros((self.n_voxels, c.shape[1]))
        nonempty = np.diff(self.offsets) > 0
        pts[nonempty] = np.add.reduceat(w, self.offsets[:-1][nonempty], axis=0)
        return pts + (self.rS / 4.0)[:, None]

    def density_at(self, dirs):
        c = np.einsum("pk,pk->p", self.normal, dirs[self.owner])
        return sum_by(self.owner, self.S * self._coverage(c), self.n_voxels) + self.rS / 4.0

    def _facing(self, view):
        """Per point: the normal and colour of the side facing ``view`` (two-sided flip)."""
        v = view[self.owner]
        cv = np.einsum("pk,pk->p", self.normal, v)
        flip = self.two_sided & (cv < 0)
        sign = np.where(flip, -1.0, 1.0)
        kd = np.where(flip[:, None], self.kd_back, self.kd)
        return sign, cv * sign, kd

    def radiance(self, view, light, irradiance, specular=True):
        sign, cv, kd = self._facing(view)
        cl = sign * np.einsum("pk,pk->p", self.normal, light[self.owner])
        ldotv = np.einsum("vk,vk->v", light, view)
        ks = self.ks if specular else 0.0
        e = facet_emission(self.S, cv, cl, ldotv[self.owner], kd, ks, self.n, irradiance[self.owner])
        out = sum_by(self.owner, e, self.n_voxels)
        return out + isotropic_emission(self.rS, ldotv, self.r_kd, irradiance)

    def ambient(self, view, world):
        _, cv, kd = self._facing(view)
        pts = sum_by(self.owner, (self.S * np.maximum(cv, 0.0))[:, None] * kd, self.n_voxels)
        return (pts + (self.rS / 4.0)[:, None] * self.r_kd) * np.asarray(world, dtype=np.float64)

    def isotropic_density(self):
        sides = np.where(self.two_sided, 2.0, 1.0)
        return (sum_by(self.owner, self.S * sides, self.n_voxels) + self.rS) / 4.0

    def mean_color(self):
        sides = np.where(self.two_sided, 2.0, 1.0)
        w = self.S * sides
        kd = np.where(self.two_sided[:, None], 0.5 * (self.kd + self.kd_back), self.kd)
        tot = sum_by(self.owner, w, self.n_voxels) + self.rS
        return weighted_mean(tot, sum_by(self.owner, w[:, None] * kd, self.n_voxels)
                             + self.rS[:, None] * self.r_kd)

    def total_area(self):
        """(V,) one-sided-equivalent area of points plus remainder (conserved under K)."""
        sides = np.where(self.two_sided, 2.0, 1.0)
        return sum_by(self.owner, self.S * sides, self.n_voxels) + self.rS

    # -- storage --------------------------------------------------------------------------
    def to_arrays(self):
        counts = np.diff(self.offsets)
        t = self.table
        return {
            "count": _smallest_uint(counts),
            "normal": q.oct_encode(self.normal, 16, precise=True),
            "S": q.to_float16(self.S),
            "material": _smallest_uint(self.material),
            "tint": (np.full((len(self.S), 3), colorspace.encode8(1.0), dtype=np.uint8)
                     if self.tint is None else colorspace.encode8(self.tint)),
            "rS": self.rS.astype(np.float32),
            "r_kd": colorspace.encode8(self.r_kd),
            "r_ks": q.unorm_encode(np.clip(self.r_ks, 0, 1), 8),
            "r_n": q.to_float16(self.r_n),
            "mat_kd": t.kd.astype(np.float32), "mat_kd_back": t.kd_back.astype(np.float32),
            "mat_ks": t.ks.astype(np.float32), "mat_n": t.n.astype(np.float32),
            "mat_two_sided": t.two_sided.astype(np.uint8),
        }

    @classmethod
    def from_arrays(cls, grid, voxels, a, params):
        f64 = np.float64
        offsets = np.concatenate([[0], np.cumsum(a["count"].astype(np.int64))])
        table = MaterialTable(a["mat_kd"].astype(f64), a["mat_kd_back"].astype(f64),
                              a["mat_ks"].astype(f64), a["mat_n"].astype(f64),
                              a["mat_two_sided"].astype(bool))
        material = a["material"].astype(np.int64)
        return cls(grid, voxels, params, offsets, q.oct_decode(a["normal"], 16, f64),
                   q.from_float16(a["S"], f64), material, colorspace.decode8(a["tint"]), table,
                   a["rS"].astype(f64), colorspace.decode8(a["r_kd"]),
                   q.unorm_decode(a["r_ks"], 8, f64), q.from_float16(a["r_n"], f64))


#: Surfels registered per chunk (chunks end at voxel boundaries).
REGISTER_CHUNK = 1 << 17



def _face_bins(face_normals, merge_deg):
    """``(bin (F,) int64, number of bins)``: the merge bin of each face's normal (a cell of
    the octahedral map, as core.quantize folds it), in blocks of faces."""
    if merge_deg > 0:
        cells = int(np.ceil(180.0 / merge_deg))
        parts = map_blocks(lambda a, b: _oct_cells(face_normals[a:b], cells),
                           len(face_normals), FACE_BLOCK)
        return np.concatenate(parts), (cells + 1) ** 2
    # only identical normals merge
    _, face_bin = np.unique(face_normals, axis=0, return_inverse=True)
    face_bin = face_bin.reshape(-1).astype(np.int64)
    return face_bin, int(face_bin.max(initial=0)) + 1


def _oct_cells(n, cells):
    """Linear cell of each normal on a (cells + 1)^2 lattice over the octahedral map."""
    code = np.rint((q._to_oct(n) * 0.5 + 0.5) * cells).astype(np.int64)
    return code[:, 0] * (cells + 1) + code[:, 1]


def merge_order(face_normals, material, merge_deg: float = DEFAULT_MERGE_DEG) -> tuple:
    """``(order (F,), face_bins)``: a face order under which registration needs no sort, and
    the faces' merge bins in that order (for :meth:`ImprovedTexture.register`).

    Registration groups a voxel's surfels by (material, normal bin). The clipper returns
    pieces sorted by (voxel, face), so with faces numbered in (material, bin) order the groups
    are already contiguous and registration skips its sort of all M pieces (the bake
    reorders the mesh's faces by this before clipping). Stable: faces of one class keep their
    order."""
    face_bin, n_bins = _face_bins(face_normals, merge_deg)
    key = np.asarray(material, dtype=np.int64) * n_bins + face_bin
    n = len(key)
    if (int(key.max(initial=0)) + 1) * max(n, 1) < 2 ** 62:
        # distinct keys (the face index breaks ties): the unstable sort gives the stable
        # order, ~3x faster than a stable argsort
        order = np.argsort(key * n + np.arange(n))
    else:
        order = np.argsort(key, kind="stable")
    return order, (face_bin[order], n_bins)


def _register_part(surfels, fn_cols, face_bin, n_bins, n_mat, grid_size, table, points, fold):
    """Registration of voxel-complete surfels: (voxels, kept points per voxel, the points'
    normal, S, material, tint, and the voxels' remainder rS, r_kd, r_ks, r_n)."""
    vox, mat, face = surfels.voxel, surfels.material, surfels.face
    nbin = face_bin[face]
    order = None  # None: the surfels are already grouped (faces in merge_order)
    if grid_size * n_mat * n_bins < 2 ** 62:
        # one int64 key (voxel, material, bin)
        key = (vox * n_mat + mat) * n_bins + nbin
        new_group = np.ones(len(key), dtype=bool)
        np.not_equal(key[1:], key[:-1], out=new_group[1:])
        if np.any(key[1:] < key[:-1]):
            # the surfels come sorted by voxel, so the stable sort (timsort) only reorders
            # within voxels
            order = np.argsort(key, kind="stable")
            sk = key[order]
            np.not_equal(sk[1:], sk[:-1], out=new_group[1:])
            del sk
        del key
    else:
        order = np.lexsort((nbin, mat, vox))
        new_group = np.ones(len(order), dtype=bool)
        same = vox[order][1:] == vox[order][:-1]
        same &= mat[order][1:] == mat[order][:-1]
        same &= nbin[order][1:] == nbin[order][:-1]
        new_group[1:] = ~same
    del nbin
    starts = np.flatnonzero(new_group)
    # group sums by bincount over group ids: ~4x faster than np.add.reduceat here
    gid = np.cumsum(new_group) - 1
    del new_group
    G = len(starts)

    def group_sum(w):
        return np.bincount(gid, weights=w, minlength=G)

    S_o = surfels.S if order is None else surfels.S.take(order)
    gS = group_sum(S_o)
    f_o = face if order is None else face.take(order)
    g_normal = _unit_rows([group_sum(S_o * fn_cols[c].take(f_o)) for c in range(3)])
    del f_o
    if surfels.textured:
        tint = surfels.tint if order is None else surfels.tint[order]
        g_tint = np.stack([group_sum(S_o * tint[:, c]) for c in range(3)], axis=1) / gS[:, None]
        del tint
    else:
        g_tint = None  # all ones
    del S_o
    first = starts if order is None else order[starts]
    del order
    g_mat = mat[first]
    g_vox = vox[first]
    del first

    # each voxel keeps its ``points`` groups of largest S; only voxels with more need ranking
    vstarts = segment_starts(g_vox)
    voxels = g_vox[vstarts]
    counts = np.diff(np.append(vstarts, len(g_vox)))
    V = len(voxels)
    over = np.zeros(V, dtype=bool) if points is None else counts > points
    if over.any():
        cand = np.flatnonzero(np.repeat(over, counts))  # groups of the voxels over the limit
        ranked = cand[np.lexsort((-gS[cand], g_vox[cand]))]
        rv = g_vox[ranked]
        rstarts = segment_starts(rv)
        rank = np.arange(len(ranked)) - np.repeat(rstarts, np.diff(np.append(rstarts, len(rv))))
        rest = ranked[rank >= points]
        keep = np.ones(len(g_vox), dtype=bool)
        keep[rest] = False
        sel = np.flatnonzero(keep)
        if fold:
            # a two-sided piece turns to a point facing away only if its sides have one
            # colour (turned, its front would show where its back faces)
            turn = table.two_sided & np.all(table.kd == table.kd_back, axis=1)
            rest = fold_rest(rest, sel, np.repeat(np.arange(V), counts), V, gS, g_normal, g_mat,
                             g_tint, turn)
        rest_owner = np.repeat(np.arange(V), counts)[rest]
    else:
        sel, rest, rest_owner = slice(None), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    kept_counts = counts - (np.bincount(np.repeat(np.arange(V), counts)[~keep], minlength=V)
                            if over.any() else 0)

    table = surfels.table
    r_mat = g_mat[rest]
    r_tint = np.ones((len(rest), 3)) if g_tint is None else g_tint[rest]
    r_two = table.two_sided[r_mat]
    rS_i = gS[rest] * np.where(r_two, 2.0, 1.0)
    kd_mean = np.where(r_two[:, None], 0.5 * (table.kd[r_mat] + table.kd_back[r_mat]),
                       table.kd[r_mat]) * r_tint
    rS = sum_by(rest_owner, rS_i, V)
    r_kd = weighted_mean(rS, sum_by(rest_owner, rS_i[:, None] * kd_mean, V))
    r_ks = weighted_mean(rS, sum_by(rest_owner, rS_i * table.ks[r_mat], V))
    r_n = weighted_mean(rS, sum_by(rest_owner, rS_i * table.n[r_mat], V))
    k_tint = None if g_tint is None else g_tint[sel]
    return (voxels, kept_counts, g_normal[sel], gS[sel], g_mat[sel], k_tint,
            rS, r_kd, r_ks, r_n)


#: Groups beyond K ranked against their voxel's kept points at once (fold_rest): ~40 bytes
#: per group and candidate, so a block's arrays stay near 8 MB at K = 24.
FOLD_BLOCK = 1 << 13


def fold_rest(rest, sel, owner, V, gS, g_normal, g_mat, g_tint, two_sided):
    """The groups ``rest`` (beyond their voxel's K) that join a kept group: each joins the
    kept group of its voxel and material whose normal is nearest (|N . N_k| for the
    materials ``two_sided`` marks -- two-sided ones whose sides have one colour -- a group
    joining with its normal turned to the kept one's side; N . N_k > 0 for the others),
    adding its S, its S-weighted normal and tint -- so
    the voxel's area, and with it its mean density over all directions, is kept exactly,
    and every piece keeps roughly its orientation, where the method's remainder spreads
    the rest over the sphere. Updates ``gS``, ``g_normal`` and ``g_tint`` in place; returns
    the groups that found no kept group (no kept point of their material facing their way),
    which stay the isotropic remainder."""
    if len(rest) == 0:
        return rest
    # the table covers only the voxels that fold (each holds more than K groups, so it is
    # bounded by their groups; all of the part's voxels would be ~580 bytes each at K = 24)
    folding = np.unique(owner[rest])
    row = np.full(V, -1, np.int64)
    row[folding] = np.arange(len(folding))
    sel = sel[row[owner[sel]] >= 0]
    kept_owner = row[owner[sel]]
    kept_counts = np.bincount(kept_owner, minlength=len(folding))
    kept_start = np.concatenate([[0], np.cumsum(kept_counts)[:-1]])
    # each folding voxel's kept groups in a padded (rows, K) table (empty slots: material
    # -1), so a rest group meets its voxel's K candidates in one batched product (float32:
    # a ranking)
    K = int(kept_counts.max())
    slot = np.arange(len(sel)) - kept_start[kept_owner]
    k_normal = np.zeros((len(folding), K, 3), np.float32)
    k_normal[kept_owner, slot] = g_normal[sel]
    k_mat = np.full((len(folding), K), -1, np.int32)
    k_mat[kept_owner, slot] = g_mat[sel]
    k_index = np.zeros((len(folding), K), np.int64)
    k_index[kept_owner, slot] = sel
    owner = row[owner]  # (the rest's rows in the table)
    best = np.zeros(len(rest), np.int64)
    score = np.zeros(len(rest), np.float32)
    sign = np.ones(len(rest))
    for a in range(0, len(rest), FOLD_BLOCK):  # blocks bound the (rows, K) arrays
        r = rest[a:a + FOLD_BLOCK]
        own = owner[r]
        dot = np.matmul(k_normal[own], g_normal[r].astype(np.float32)[:, :, None])[:, :, 0]
        two = two_sided[g_mat[r]]
        sc = np.where(two[:, None], np.abs(dot), dot)
        sc[k_mat[own] != g_mat[r][:, None]] = -np.inf
        b = np.argmax(sc, axis=1)
        rows = np.arange(len(r))
        best[a:a + len(r)], score[a:a + len(r)] = b, sc[rows, b]
        sign[a:a + len(r)] = np.where(two & (dot[rows, b] < 0), -1.0, 1.0)
    ok = score > 0
    src, dst = rest[ok], k_index[owner[rest[ok]], best[ok]]
    w = gS[src] * sign[ok]
    n = len(gS)
    summed = [np.bincount(dst, weights=w * g_normal[src, c], minlength=n) for c in range(3)]
    grown = np.unique(dst)
    S_new = gS + np.bincount(dst, weights=gS[src], minlength=n)
    if g_tint is not None:
        tint_sum = np.stack([np.bincount(dst, weights=gS[src] * g_tint[src, c], minlength=n)
                             for c in range(3)], axis=1)
        g_tint[grown] = (gS[grown, None] * g_tint[grown] + tint_sum[grown]) / S_new[grown, None]
    g_normal[grown] = _unit_rows([gS[grown] * g_normal[grown, c] + summed[c][grown]
                                  for c in range(3)])
    gS[grown] = S_new[grown]
    return rest[~ok]


def _unit_rows(cols):
    """(N, 3) unit vectors from three (N,) component columns (zero vectors stay zero)."""
    norm = np.sqrt(cols[0] * cols[0] + cols[1] * cols[1] + cols[2] * cols[2])
    norm[norm == 0] = 1.0
    out = np.empty((len(norm), 3))
    for c in range(3):
        np.divide(cols[c], norm, out=out[:, c])
    return out


def _smallest_uint(x: np.ndarray) -> np.ndarray:
    top = int(x.max(initial=0))
    return x.astype(np.uint8 if top < 256 else np.uint16 if top < 65536 else np.uint32)
