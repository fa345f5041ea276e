"""Per-piece shading data: what a texture registers for each clipped sub-polygon.

A *surfel* is one sub-polygon seen as a micro-surface: its voxel, relative area S = A / h^2
(scaled by the base-colour image's alpha, so cut-out leaf cards count only where opaque),
unit normal, front and back diffuse colours (material colour times texture: its alpha-weighted
mean over the piece when the pieces' outlines are known -- the bake clips with them for
textured meshes -- else one sample at the piece's UV centroid), Ks, Phong n, and whether it is two-sided (a leaf: seen and shading from
both sides, +N with the front colour and -N with the back colour) or one-sided (a closed
surface: only +N exists). ``--one-sided`` makes every surfel one-sided.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .clip import SubPolygons
from .mesh import Mesh


class Surfels:
    """Per-surfel arrays. Only voxel, S, face and material are stored per surfel (plus the
    texture tint of textured meshes); normal, kd, kd_back, ks, n and two_sided are derived on
    access from the parent face and the material table, so a registration that reads only
    what it needs never materialises them.

    voxel     : (M,) int64 linear voxel index, sorted
    S         : (M,) float64 relative area
    face      : (M,) int64 parent face (indexes ``face_normals``)
    material  : (M,) int32 index into ``table``
    tint      : (M, 3) float64 texture factor (1 untextured): kd = table kd * tint
    normal    : (M, 3) float64;  kd, kd_back : (M, 3) float64 front / back colour
    ks, n     : (M,) float64;    two_sided : (M,) bool
    """

    def __init__(self, voxel, S, face, face_normals, material, tint, table):
        self.voxel, self.S, self.face, self.face_normals = voxel, S, face, face_normals
        self.material, self._tint, self.table = material, tint, table

    def __len__(self):
        return int(len(self.voxel))

    def slice(self, start: int, stop: int) -> "Surfels":
        """Surfels start:stop (views)."""
        sl = slice(start, stop)
        return Surfels(self.voxel[sl], self.S[sl], self.face[sl], self.face_normals,
                       self.material[sl], None if self._tint is None else self._tint[sl],
                       self.table)

    @property
    def textured(self) -> bool:
        """Whether any surfel has a tint other than 1."""
        return self._tint is not None

    @property
    def tint(self):
        return np.ones((len(self), 3)) if self._tint is None else self._tint

    @property
    def normal(self):
        return self.face_normals[self.face]

    def _coloured(self, table_kd):
        kd = table_kd[self.material]
        return kd if self._tint is None else kd * self._tint

    @property
    def kd(self):
        return self._coloured(self.table.kd)

    @property
    def kd_back(self):
        return self._coloured(self.table.kd_back)

    @property
    def ks(self):
        return self.table.ks[self.material]

    @property
    def n(self):
        return self.table.n[self.material]

    @property
    def two_sided(self):
        return self.table.two_sided[self.material]

    def micro_surfaces(self):
        """Expand to one-sided micro-surfaces (two-sided -> +N front and -N back), voxel order
        kept. Returns (voxel, S, normal, kd, ks, n)."""
        two_sided = self.two_sided
        reps = np.where(two_sided, 2, 1)
        idx = np.repeat(np.arange(len(self)), reps)
        back = np.zeros(len(idx), dtype=bool)
        first = np.cumsum(reps) - reps
        back[first[two_sided] + 1] = True
        normal = self.normal[idx]
        normal[back] *= -1.0
        kd = np.where(back[:, None], self.kd_back[idx], self.kd[idx])
        return self.voxel[idx], self.S[idx], normal, kd, self.ks[idx], self.n[idx]


@dataclass
class MaterialTable:
    """The mesh's materials as arrays (what a texture needs of them), (T, ...) each."""

    kd: np.ndarray  # (T, 3)
    kd_back: np.ndarray  # (T, 3)
    ks: np.ndarray  # (T,)
    n: np.ndarray  # (T,)
    two_sided: np.ndarray  # (T,) bool, after the bake's one-sided override

    @classmethod
    def of(cls, materials, one_sided: bool = False) -> "MaterialTable":
        return cls(np.array([m.kd for m in materials], dtype=np.float64).reshape(-1, 3),
                   np.array([m.back_color() for m in materials], dtype=np.float64).reshape(-1, 3),
                   np.array([m.ks for m in materials], dtype=np.float64),
                   np.array([m.n for m in materials], dtype=np.float64),
                   np.array([bool(m.two_sided) and not one_sided for m in materials]))


def surfels_from(sub: SubPolygons, mesh: Mesh, one_sided: bool = False) -> Surfels:
    """Surfels of the clipped pieces ``sub`` of ``mesh``."""
    mats = mesh.materials
    table = MaterialTable.of(mats, one_sided)
    face_mat = mesh.material[sub.face]
    tint = None
    S = sub.area / sub.grid.h ** 2
    for mi, mat in enumerate(mats):
        if mat.image is None or mesh.uvs is None:
            continue
        sel = np.flatnonzero(face_mat == mi)
        if not len(sel):
            continue
        if sub.vertex_bary is not None:
            rgb, alpha = piece_texture_mean(sub, sel, mesh.uvs, mat.image)
        else:  # no piece outlines: one sample at the area centroid
            uv = np.einsum("pi,pij->pj", sub.centroid_bary[sel], mesh.uvs[sub.face[sel]])
            texel = sample_image(mat.image, uv)
            rgb, alpha = texel[:, :3], (texel[:, 3] if texel.shape[1] == 4 else None)
        if tint is None:
            tint = np.ones((len(face_mat), 3))
        tint[sel] = rgb
        if alpha is not None:
            S[sel] *= alpha
    if mesh.colors is not None:  # per-corner colours: linear over the face, exact at the centroid
        rgb = np.einsum("pi,pij->pj", sub.centroid_bary, mesh.colors[sub.face])
        tint = rgb if tint is None else tint * rgb
    keep = S > 0  # fully transparent pieces hold nothing
    if keep.all():  # the usual case: no copies
        return Surfels(sub.voxel, S, sub.face, sub.face_normals, face_mat, tint, table)
    return Surfels(sub.voxel[keep], S[keep], sub.face[keep], sub.face_normals, face_mat[keep],
                   None if tint is None else tint[keep], table)


#: Most subdivisions per fan-triangle edge when averaging a texture over a piece (L^2
#: samples). 4 keeps a 200,000-card tree with a 256^2 leaf texture at ~5 s of registration;
#: the mean is then a 16-point stratified estimate for triangles spanning many texels.
MAX_TEXTURE_SUBDIV = 4

#: Texture samples evaluated per block (bounds memory).
TEXTURE_BLOCK = 1 << 20


def _subdiv_points(L: int) -> np.ndarray:
    """(L^2, 3) barycentric centroids of the L^2 equal sub-triangles of a triangle."""
    pts = [((i + 1 / 3) / L, (j + 1 / 3) / L) for i in range(L) for j in range(L - i)]
    pts += [((i + 2 / 3) / L, (j + 2 / 3) / L) for i in range(L) for j in range(L - 1 - i)]
    a = np.array(pts)
    return np.column_stack([1.0 - a.sum(axis=1), a[:, 0], a[:, 1]])


def piece_texture_mean(sub: SubPolygons, sel: np.ndarray, uvs: np.ndarray, image: np.ndarray):
    """Area means over each piece ``sel`` of the image: (P, 3) alpha-weighted colour (the
    colour of the opaque part) and (P,) mean alpha (None for RGB images).

    Each piece is fan-triangulated (it is convex); each fan triangle is cut into L^2 equal
    sub-triangles, L = its longest UV edge in texels (1..``MAX_TEXTURE_SUBDIV``), and the image
    is sampled bilinearly (as Blender's Image Texture node does) at their centroids, weighted
    by the fan triangle's area. (A box-filtered mip level would need fewer samples but bleeds
    across colour edges and the wrap-around.)
    """
    h, w = image.shape[:2]
    off = sub.vertex_offsets
    start, count = off[sel], off[sel + 1] - off[sel]
    ntri = count - 2
    piece = np.repeat(np.arange(len(sel)), ntri)
    local = np.arange(int(ntri.sum())) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    base = start[piece]
    bary = sub.vertex_bary[np.stack([base, base + local + 1, base + local + 2], axis=1)]  # (T,3,3)
    # fan triangle area in barycentric space (proportional to world area within one face)
    d1, d2 = bary[:, 1] - bary[:, 0], bary[:, 2] - bary[:, 0]
    weight = np.abs(d1[:, 1] * d2[:, 2] - d1[:, 2] * d2[:, 1])
    tri_uv = np.einsum("tci,tij->tcj", bary, uvs[sub.face[sel][piece]])  # (T, 3, 2)
    extent = (np.abs(tri_uv - np.roll(tri_uv, 1, axis=1)) * [w, h]).max(axis=(1, 2))
    L = np.clip(np.ceil(extent), 1, MAX_TEXTURE_SUBDIV).astype(np.int64)
    C = image.shape[2]
    acc = np.zeros((len(sel), 4))
    for lv in np.unique(L):
        sp = _subdiv_points(int(lv))  # (Q, 3)
        group = np.flatnonzero(L == lv)
        step = max(1, TEXTURE_BLOCK // len(sp))
        for b in range(0, len(group), step):
            t = group[b:b + step]
            uv = np.einsum("qc,tcj->tqj", sp, tri_uv[t]).reshape(-1, 2)
            texel = sample_image(image, uv).reshape(len(t), len(sp), C)
            a = texel[..., 3] if C == 4 else np.ones(texel.shape[:2])
            vals = np.concatenate([texel[..., :3] * a[..., None], a[..., None]], axis=-1).mean(axis=1)
            for c in range(4):
                acc[:, c] += np.bincount(piece[t], weights=vals[:, c] * weight[t], minlength=len(sel))
    wsum = np.bincount(piece, weights=weight, minlength=len(sel))
    wsum = np.where(wsum > 0, wsum, 1.0)
    mean_a = acc[:, 3] / wsum
    rgb = acc[:, :3] / np.where(acc[:, 3:] > 0, acc[:, 3:], 1.0)
    return rgb, (mean_a if C == 4 else None)


def sample_image(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup of (H, W, C) ``image`` (top row first) at (P, 2) UVs, repeating
    outside [0, 1] as Blender's Image Texture node does by default."""
    h, w = image.shape[:2]
    x = np.mod(uv[:, 0], 1.0) * w - 0.5
    y = np.mod(1.0 - uv[:, 1], 1.0) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0 = x0.astype(np.int64) % w
    y0 = y0.astype(np.int64) % h
    x1, y1 = (x0 + 1) % w, (y0 + 1) % h
    img = np.asarray(image, dtype=np.float64)
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bottom = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bottom * fy
