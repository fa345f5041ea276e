"""Per-piece shading data: what a texture registers for each clipped sub-polygon.

A *surfel* is one sub-polygon seen as a micro-surface: its voxel, relative area S = A / h^2
(scaled by the base-colour image's alpha, so cut-out leaf cards count only where opaque),
unit normal, front and back diffuse colours (material colour times texture: its
alpha-weighted mean over the piece's UV footprint, core.texture_lookup), Ks, Phong n, and
whether it is two-sided (a leaf: seen and shading from both sides, +N with the front colour
and -N with the back colour) or one-sided (a closed surface: only +N exists).
``--one-sided`` makes every surfel one-sided.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from .clip import SubPolygons
from .jobs import map_blocks
from .mesh import Mesh
from .texture_lookup import MipPyramid, face_table, piece_means


class Surfels:
    """Per-surfel arrays. Only voxel, S, face and material are stored per surfel (plus the
    texture tint of textured meshes); normal, kd, kd_back, ks, n and two_sided are derived on
    access from the parent face and the material table, so a registration that reads only
    what it needs never materialises them.

    voxel     : (M,) int64 linear voxel index, sorted
    S         : (M,) float64 relative area
    face      : (M,) int64 parent face (indexes ``face_normals``)
    material  : (M,) int32 index into ``table``
    tint      : (M, 3) float32 texture factor (1 untextured): kd = table kd * tint
    normal    : (M, 3) float64;  kd, kd_back : (M, 3) float64 front / back colour
    ks, n     : (M,) float64;    two_sided : (M,) bool
    """

    def __init__(self, voxel, S, face, face_normals, material, tint, table):
        self.voxel, self.S, self.face, self.face_normals = voxel, S, face, face_normals
        self.material, self._tint, self.table = material, tint, table
        #: (M, 5) the pieces' moments (core.clip.SubPolygons.moments_b12) or None
        self.moments = None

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


def surfels_from(sub: SubPolygons, mesh: Mesh, one_sided: bool = False,
                 moments: bool = False) -> Surfels:
    """Surfels of the clipped pieces ``sub`` of ``mesh``. Textured meshes need the pieces'
    centroids and second moments (clipped ``with_centroids``): each piece's texture factor is
    the image's mean over its UV footprint (core.texture_lookup). ``moments``: keep the kept
    pieces' moments as the surfels' ``moments`` (core.subvoxel's boxes)."""
    mats = mesh.materials
    table = MaterialTable.of(mats, one_sided)
    face_mat = mesh.material[sub.face]
    tint = None
    S = sub.area / sub.grid.h ** 2
    pyramids = {}  # one per distinct image (materials often share an atlas)
    for mi, mat in enumerate(mats):
        if mat.image is None or mesh.uvs is None:
            continue
        sel = np.flatnonzero(face_mat == mi)
        if not len(sel):
            continue
        if sub.moments_b12 is None:
            raise ValueError("textured pieces need their moments; clip with_centroids=True")
        key = _image_key(mat.image)
        if key not in pyramids:
            pyramids[key] = MipPyramid(mat.image)
        rgb, alpha = texture_means(sub, sel, mesh, pyramids[key], mat.extension)
        if tint is None:  # float32: a colour factor, half the memory of float64
            tint = np.ones((len(face_mat), 3), dtype=np.float32)
        tint[sel] = rgb
        if alpha is not None:
            S[sel] *= alpha
    if mesh.colors is not None:  # per-corner colours: linear over the face, exact at the centroid
        rgb = np.einsum("pi,pij->pj", sub.centroid_bary, mesh.colors[sub.face])
        tint = rgb if tint is None else tint * rgb
    keep = S > 0  # fully transparent pieces hold nothing
    if keep.all():  # the usual case: no copies
        out = Surfels(sub.voxel, S, sub.face, sub.face_normals, face_mat, tint, table)
        out.moments = sub.moments_b12 if moments else None
        return out
    out = Surfels(sub.voxel[keep], S[keep], sub.face[keep], sub.face_normals, face_mat[keep],
                  None if tint is None else tint[keep], table)
    # (the pieces' centroids and second moments, for core.subvoxel's boxes)
    if moments and sub.moments_b12 is not None:
        out.moments = sub.moments_b12[keep]
    return out


#: Pieces looked up per block (bounds the footprints' and taps' temporaries; blocks run in
#: core.jobs.THREADS threads).
TEXTURE_BLOCK = 1 << 13


def _image_key(image) -> tuple:
    """Identifies an image by content (a file loaded once per material is one image)."""
    a = np.ascontiguousarray(image)
    return a.shape, a.dtype.str, hashlib.blake2b(a.data, digest_size=16).digest()


def texture_means(sub: SubPolygons, sel: np.ndarray, mesh: Mesh, image, extension="REPEAT"):
    """(rgb (P, 3) alpha-weighted mean colour, alpha (P,) mean or None for RGB images) of
    ``image`` (an array or its :class:`~core.texture_lookup.MipPyramid`) over the UV
    footprints of pieces ``sel`` of ``sub`` (clipped with centroids) of ``mesh``, read
    outside [0, 1] as ``extension`` (core.texture_lookup.EXTENSIONS).

    What a piece needs of its face (its UV-to-texel map and corners in voxel units) is
    computed once per face of the pieces' faces (core.texture_lookup.face_table)."""
    pyramid = image if isinstance(image, MipPyramid) else MipPyramid(image)
    mom, grid = sub.moments_b12, sub.grid
    used = np.zeros(mesh.n_faces, dtype=bool)
    used[sub.face[sel]] = True
    faces = np.flatnonzero(used)
    row = np.zeros(mesh.n_faces, dtype=np.intp)  # face -> its row of the table
    row[faces] = np.arange(len(faces))
    tri_vox = grid.to_voxel_units(mesh.vertices[mesh.faces[faces]])
    table = face_table(mesh.uvs[faces], tri_vox, pyramid.size, extension)

    # the blocks write into arrays allocated before them: no block leaves a result of its own
    # among the next blocks' temporaries (small long-lived chunks between freed ones kept the
    # heap from shrinking: +25 MB of peak RSS on palm at 128^3)
    rgb = np.empty((len(sel), 3), np.float32)
    alpha = np.empty(len(sel), np.float32) if pyramid.has_alpha else None

    def block(a, b):
        s = sel[a:b]
        rgb[a:b], al = piece_means(pyramid, table, row[sub.face[s]], mom[s], extension)
        if alpha is not None:
            alpha[a:b] = al

    map_blocks(block, len(sel), TEXTURE_BLOCK)
    return rgb, alpha


def sample_image(image: np.ndarray, uv: np.ndarray, extension: str = "REPEAT") -> np.ndarray:
    """Bilinear lookup of (H, W, C) ``image`` (top row first) at (P, 2) UVs, outside [0, 1]
    as Blender's Image Texture node reads with that ``extension``: REPEAT (its default) tiles
    the image, EXTEND repeats the border texels, CLIP is 0 outside the image (a UV outside
    [0, 1] reads 0, and so does a texel beyond the border), MIRROR tiles it mirrored."""
    h, w = image.shape[:2]
    if extension == "REPEAT":
        x = np.mod(uv[:, 0], 1.0) * w - 0.5
        y = np.mod(1.0 - uv[:, 1], 1.0) * h - 0.5
    else:
        x = uv[:, 0] * w - 0.5
        y = (1.0 - uv[:, 1]) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    img = np.asarray(image, dtype=np.float64)
    if extension == "CLIP":  # (texels beyond the border: a zero texel past the last)
        img = np.concatenate([img.reshape(h * w, -1), np.zeros((1, img.shape[2]))])

    def texel(xi, yi):
        if extension == "REPEAT":
            return img[yi % h, xi % w]
        if extension == "EXTEND":
            return img[np.clip(yi, 0, h - 1), np.clip(xi, 0, w - 1)]
        if extension == "MIRROR":
            mx, my = xi % (2 * w), yi % (2 * h)
            return img[np.where(my >= h, 2 * h - 1 - my, my), np.where(mx >= w, 2 * w - 1 - mx, mx)]
        if extension == "CLIP":
            inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
            return img[np.where(inside, np.clip(yi, 0, h - 1) * w + np.clip(xi, 0, w - 1), h * w)]
        raise ValueError(f"unknown image extension {extension!r}")

    top = texel(x0, y0) * (1 - fx) + texel(x0 + 1, y0) * fx
    bottom = texel(x0, y0 + 1) * (1 - fx) + texel(x0 + 1, y0 + 1) * fx
    out = top * (1 - fy) + bottom * fy
    if extension == "CLIP":
        out[((uv < 0.0) | (uv > 1.0)).any(axis=1)] = 0.0
    return out
