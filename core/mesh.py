"""The mesh container every front end fills and the clipper reads.

A ``Mesh`` is triangles in world space with per-face materials and optional per-corner UVs.
Quads and n-gons are fan-triangulated on the way in (by the loaders in ``core.meshio`` and by
the add-on's gatherer), so a parent "face" below is always a triangle.

Shapes and dtypes:
    vertices : (V, 3) float64   world positions
    faces    : (F, 3) int64     vertex indices per triangle
    material : (F,)   int32     index into ``materials``
    uvs      : (F, 3, 2) float64 or None   UV per triangle corner (seams need per-corner UVs)
    colors   : (F, 3, 3) float64 or None   linear RGB factor per triangle corner (Blender's
               colour attributes), interpolated over the face and multiplied into the colour
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .errors import InputError
from .jobs import map_blocks
from .tolerances import DEGENERATE_AREA_REL


@dataclass(frozen=True)
class FaceGeometry:
    """Per-face quantities of a mesh (see :meth:`Mesh.face_geometry`); all (F,) or (F, 3)."""

    normal: np.ndarray  # unit normal (right-handed winding), 0 for degenerate faces
    double_area: np.ndarray  # twice the area: |(b - a) x (c - a)|
    perimeter: np.ndarray
    good: np.ndarray  # bool: not degenerate (core.tolerances.DEGENERATE_AREA_REL)

    @property
    def area(self) -> np.ndarray:
        return 0.5 * self.double_area

    def take(self, idx: np.ndarray) -> "FaceGeometry":
        return FaceGeometry(self.normal[idx], self.double_area[idx], self.perimeter[idx],
                            self.good[idx])


@dataclass
class Material:
    """Phong parameters of one material, linear colour.

    ``kd_back`` is the colour of the back side of a two-sided face (leaves with a pale
    underside); None means the same as ``kd``. ``image`` is an optional base-colour texture,
    (H, W, 4) float32 linear RGBA, top row first, sampled at UV (u, v) with v = 0 at the
    bottom as in Blender and OBJ. The effective diffuse colour is ``kd * image.rgb`` (Blender
    multiplies a colour into the texture the same way) and ``image.a`` scales the area.
    ``extension`` is how the image reads outside [0, 1] (Blender's Image Texture extension:
    REPEAT, EXTEND, CLIP or MIRROR; an OBJ's textures repeat, as Blender's importer builds
    them).
    """

    name: str = "default"
    kd: tuple = (0.8, 0.8, 0.8)
    ks: float = 0.0
    n: float = 1.0
    two_sided: bool = True
    kd_back: tuple | None = None
    image: np.ndarray | None = None
    extension: str = "REPEAT"

    def back_color(self) -> tuple:
        return self.kd if self.kd_back is None else self.kd_back


@dataclass
class Mesh:
    vertices: np.ndarray
    faces: np.ndarray
    material: np.ndarray | None = None
    uvs: np.ndarray | None = None
    materials: list = field(default_factory=lambda: [Material()])
    colors: np.ndarray | None = None

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        if self.material is None:
            self.material = np.zeros(len(self.faces), dtype=np.int32)
        self.material = np.ascontiguousarray(self.material, dtype=np.int32)
        if self.uvs is not None:
            self.uvs = np.ascontiguousarray(self.uvs, dtype=np.float64)
        if not self.materials:
            self.materials = [Material()]
        if self.colors is not None:
            self.colors = np.ascontiguousarray(self.colors, dtype=np.float64)

    @property
    def n_faces(self) -> int:
        return int(len(self.faces))

    def triangles(self) -> np.ndarray:
        """(F, 3, 3) float64 corner positions."""
        return self.vertices[self.faces]

    def face_areas(self) -> np.ndarray:
        """(F,) float64 triangle areas."""
        return 0.5 * self.face_geometry().double_area

    def face_geometry(self) -> "FaceGeometry":
        """Per-triangle normal, area, perimeter and degeneracy.

        The one definition of a face's normal and of a degenerate face: the clipper, the bake
        and registration all read these. Computed in blocks of faces (core.jobs.map_blocks)."""
        parts = map_blocks(lambda a, b: _face_geometry(self.vertices, self.faces[a:b]),
                           len(self.faces), FACE_BLOCK)
        if len(parts) == 1:
            return parts[0]
        return FaceGeometry(*(np.concatenate([getattr(p, f) for p in parts])
                              for f in ("normal", "double_area", "perimeter", "good")))

    def take_faces(self, idx: np.ndarray) -> "Mesh":
        """The mesh with faces ``idx`` (a subset, a reordering), vertices and materials shared."""
        return Mesh(self.vertices, self.faces[idx], self.material[idx],
                    None if self.uvs is None else self.uvs[idx], self.materials,
                    None if self.colors is None else self.colors[idx])

    def one_sided_bodies(self, closed: np.ndarray, inward: np.ndarray,
                         eligible: np.ndarray) -> "Mesh":
        """The mesh with the ``closed`` faces (F,) of ``eligible`` materials (T,) one-sided,
        facing out: their material a one-sided copy (the outside colour as its front), the
        ``inward`` faces rewound (corners, UVs, colours reversed). Faces, their order and
        the vertices are kept: per-face arrays of the mesh still index the result."""
        sel = closed & np.asarray(eligible, bool)[self.material]
        if not sel.any():
            return self
        T = len(self.materials)
        mats = list(self.materials)
        for m in self.materials:  # T + i: faces already outward, 2T + i: rewound ones
            mats.append(replace(m, two_sided=False, kd_back=None))
        for m in self.materials:
            mats.append(replace(m, two_sided=False, kd=m.back_color(), kd_back=None))
        flip = sel & inward
        material = np.where(sel, self.material + np.where(flip, 2 * T, T), self.material)
        faces = np.where(flip[:, None], self.faces[:, ::-1], self.faces)
        uvs = None if self.uvs is None else np.where(flip[:, None, None], self.uvs[:, ::-1],
                                                      self.uvs)
        colors = self.colors
        if colors is not None and colors.ndim == 3:
            colors = np.where(flip[:, None, None], colors[:, ::-1], colors)
        return Mesh(self.vertices, faces, material, uvs, mats, colors)

    def total_area(self) -> float:
        return float(self.face_areas().sum())

    def two_sided_materials(self, one_sided: bool = False) -> np.ndarray:
        """(T,) bool: the materials whose faces block and reflect on both sides (none when the
        bake's one-sided override is on)."""
        return np.array([bool(m.two_sided) and not one_sided for m in self.materials], dtype=bool)

    def textured_materials(self) -> np.ndarray:
        """(T,) bool: the materials with an image the UVs read (none without UVs)."""
        return np.array([m.image is not None and self.uvs is not None for m in self.materials],
                        dtype=bool)

    @property
    def textured(self) -> bool:
        return bool(self.textured_materials().any())

    def facet_size(self, areas: np.ndarray | None = None) -> float:
        """Area-weighted mean of sqrt(2 A) over the triangles: the typical size of the flat
        pieces the surface is made of (a leaf quad's sqrt(area)), for the renderer's hot-spot
        correction. A finely tessellated flat leaf reads smaller than it is. ``areas``: the
        face areas when the caller has them."""
        a = self.face_areas() if areas is None else areas
        total = float(a.sum())
        return float((a * np.sqrt(2.0 * a)).sum() / total) if total > 0 else 0.0

    def bounds(self) -> tuple:
        """(lo, hi) of the vertices that faces use."""
        used = self.vertices[np.unique(self.faces)] if self.n_faces else self.vertices
        return used.min(axis=0), used.max(axis=0)

    def merge_twin_faces(self, all_twins: bool = False) -> tuple:
        """``(mesh, dropped)``: without faces lying exactly on an earlier face (same three
        corner positions).

        Real assets model two-sided leaves as back-to-back copies (littlePlant.obj: every
        triangle has a reversed twin). A two-sided face already stands for both sides, so its
        twin would double the surface; a same-winding copy always would. Reversed twins of a
        one-sided material are the two sides of a thin sheet and stay (each counts only from
        its own side). ``all_twins`` drops every twin (renderers that self-shadow coincident
        faces need that)."""
        f = self.faces
        if len(f) < 2:
            return self, 0
        # fast exit for the usual mesh without twins: an order-independent hash per face
        hv = _vertex_hashes(self.vertices)[f]
        with np.errstate(over="ignore"):
            fkey = _mix64(hv.sum(axis=1)) ^ hv[:, 0] ^ hv[:, 1] ^ hv[:, 2]
        fkey.sort()
        if not np.any(fkey[1:] == fkey[:-1]):
            return self, 0
        vid = _position_ids(self.vertices)
        ids = vid[f]
        order = np.argsort(ids, axis=1, kind="stable")
        key = np.take_along_axis(ids, order, axis=1)
        # winding class: the parity of the permutation that sorts the corners
        parity = (order[:, 0] > order[:, 1]).astype(int) + (order[:, 0] > order[:, 2]) + (order[:, 1] > order[:, 2])
        parity %= 2
        if vid.max(initial=0) < 1 << 21:  # three ids in one int64: a 1-D unique is ~20x faster
            packed = (key[:, 0] << 42) | (key[:, 1] << 21) | key[:, 2]
            _, first, inv = np.unique(packed, return_index=True, return_inverse=True)
        else:
            _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
        kept = first[inv.reshape(-1)]
        twin = kept != np.arange(len(f))
        if twin.any():  # confirm on the positions (ids come from a hash)
            t = np.flatnonzero(twin)
            a = self.vertices[np.take_along_axis(f[t], order[t], axis=1)]
            b = self.vertices[np.take_along_axis(f[kept[t]], order[kept[t]], axis=1)]
            twin[t] = np.all(a == b, axis=(1, 2))
        if not all_twins:
            two = np.array([bool(m.two_sided) for m in self.materials])[self.material]
            twin &= (parity == parity[kept]) | two
        if not twin.any():
            return self, 0
        return self.take_faces(~twin), int(twin.sum())

    def validate(self) -> "Mesh":
        """Raise InputError naming the problem; return self when the mesh can be clipped."""
        v, f = self.vertices, self.faces
        if v.ndim != 2 or v.shape[1] != 3:
            raise InputError(f"vertices must be an (N, 3) array, got shape {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise InputError(f"faces must be an (F, 3) array of triangles, got shape {f.shape}")
        if len(f) == 0:
            raise InputError("the mesh is empty: it has no faces")
        if not np.isfinite(v).all():  # (the detail only on failure: one pass when clean)
            bad = ~np.all(np.isfinite(v), axis=1)
            used_bad = np.isin(f, np.flatnonzero(bad)).any(axis=1).sum()
            raise InputError(
                f"the mesh has NaN or infinite coordinates in {int(bad.sum())} vertices "
                f"(used by {int(used_bad)} faces)")
        if f.min() < 0 or f.max() >= len(v):
            out = (f < 0) | (f >= len(v))
            raise InputError(
                f"{int(out.any(axis=1).sum())} faces have vertex indices outside 0..{len(v) - 1}")
        m = self.material
        if m.shape != (len(f),):
            raise InputError(f"material must have one entry per face ({len(f)}), got shape {m.shape}")
        if len(m) and (m.min() < 0 or m.max() >= len(self.materials)):
            raise InputError(
                f"{int(((m < 0) | (m >= len(self.materials))).sum())} faces have material indices "
                f"outside 0..{len(self.materials) - 1}")
        if self.uvs is not None:
            if self.uvs.shape != (len(f), 3, 2):
                raise InputError(f"uvs must be (F, 3, 2) = ({len(f)}, 3, 2), got {self.uvs.shape}")
            if not np.all(np.isfinite(self.uvs)):
                raise InputError(f"{int((~np.isfinite(self.uvs)).any(axis=(1, 2)).sum())} faces have NaN or infinite UVs")
        from .texture_lookup import EXTENSIONS

        bad = [m.name for m in self.materials if getattr(m, "extension", "REPEAT") not in EXTENSIONS]
        if bad:
            raise InputError(f"material {bad[0]!r} has an unknown image extension; use one of "
                             f"{', '.join(EXTENSIONS)}")
        if self.colors is not None and self.colors.shape != (len(f), 3, 3):
            raise InputError(f"colors must be (F, 3, 3) = ({len(f)}, 3, 3), got {self.colors.shape}")
        return self

    @staticmethod
    def concatenate(meshes: list) -> "Mesh":
        """One container from several (a scene with several objects), materials appended."""
        if not meshes:
            raise InputError("nothing to join: no meshes")
        verts, faces, mats, uvs, table = [], [], [], [], []
        offset = 0
        any_uv = any(m.uvs is not None for m in meshes)
        any_colour = any(m.colors is not None for m in meshes)
        for m in meshes:
            verts.append(m.vertices)
            faces.append(m.faces + offset)
            mats.append(m.material + len(table))
            table.extend(m.materials)
            offset += len(m.vertices)
            if any_uv:
                uvs.append(m.uvs if m.uvs is not None else np.zeros((len(m.faces), 3, 2)))
        colours = [m.colors if m.colors is not None else np.ones((len(m.faces), 3, 3))
                   for m in meshes] if any_colour else None
        return Mesh(np.concatenate(verts), np.concatenate(faces), np.concatenate(mats),
                    np.concatenate(uvs) if any_uv else None, table,
                    np.concatenate(colours) if any_colour else None)


#: Faces per block of per-face work (temporaries of a block stay in the core's cache).
FACE_BLOCK = 1 << 14


def _face_geometry(v: np.ndarray, faces: np.ndarray) -> FaceGeometry:
    # planar per-axis columns: (F,) operations beat (F, 3) ones (and np.cross) here
    corner = [v[faces[:, i]] for i in range(3)]
    ab = [corner[1][:, k] - corner[0][:, k] for k in range(3)]
    ac = [corner[2][:, k] - corner[0][:, k] for k in range(3)]
    bc = [corner[2][:, k] - corner[1][:, k] for k in range(3)]
    del corner
    cross = [ab[1] * ac[2] - ab[2] * ac[1], ab[2] * ac[0] - ab[0] * ac[2],
             ab[0] * ac[1] - ab[1] * ac[0]]
    double_area = np.sqrt(cross[0] * cross[0] + cross[1] * cross[1] + cross[2] * cross[2])
    sq = [e[0] * e[0] + e[1] * e[1] + e[2] * e[2] for e in (ab, ac, bc)]
    longest_sq = np.maximum(np.maximum(sq[0], sq[1]), sq[2])
    good = double_area > 2 * DEGENERATE_AREA_REL * longest_sq
    normal = np.empty((len(good), 3))
    safe = np.where(good, double_area, 1.0)
    for k in range(3):
        np.divide(cross[k], safe, out=normal[:, k])
    normal[~good] = 0.0
    perimeter = np.sqrt(sq[0]) + np.sqrt(sq[1]) + np.sqrt(sq[2])
    return FaceGeometry(normal, double_area, perimeter, good)


def triangulate(polygons: list | np.ndarray) -> tuple:
    """Fan-triangulate polygons given as (P, k) index arrays or a list of index sequences.

    Returns ``(triangles (T, 3) int64, parent (T,) int64)``; ``parent`` maps each triangle to
    its polygon so per-polygon data can follow.
    """
    if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
        p = polygons.astype(np.int64)
        k = p.shape[1]
        if k < 3:
            raise InputError(f"polygons need at least 3 vertices, got {k}")
        idx = np.arange(1, k - 1)
        tris = np.stack([np.repeat(p[:, :1], k - 2, axis=1), p[:, idx], p[:, idx + 1]], axis=-1)
        parent = np.repeat(np.arange(len(p)), k - 2)
        return tris.reshape(-1, 3), parent
    counts = np.fromiter((len(q) for q in polygons), dtype=np.int64, count=len(polygons))
    if len(counts) and counts.min() < 3:
        raise InputError(f"{int((counts < 3).sum())} polygons have fewer than 3 vertices")
    flat = np.fromiter((i for q in polygons for i in q), dtype=np.int64, count=int(counts.sum()))
    return triangulate_flat(flat, counts)


def triangulate_flat(flat: np.ndarray, counts: np.ndarray) -> tuple:
    """Fan-triangulate polygons stored flat (Blender's loop layout): ``flat`` (L,) indices,
    ``counts`` (P,) corners per polygon. Returns ``(triangles (T, 3), parent (T,))`` where the
    triangle corners are positions in ``flat`` mapped through it (so loop data can follow via
    :func:`fan_corners`)."""
    corners, parent = fan_corners(counts)
    return np.asarray(flat, dtype=np.int64)[corners], parent


def fan_corners(counts: np.ndarray) -> tuple:
    """Loop positions (T, 3) of the fan triangles of polygons with ``counts`` corners."""
    counts = np.asarray(counts, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ntri = counts - 2
    parent = np.repeat(np.arange(len(counts)), ntri)
    # position of each triangle within its polygon's fan
    local = np.arange(int(ntri.sum())) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    base = starts[parent]
    corners = np.stack([base, base + local + 1, base + local + 2], axis=1)
    return corners, parent


def _mix64(z):
    """splitmix64's finaliser: every input bit changes about half the output bits."""
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def _vertex_hashes(vertices: np.ndarray) -> np.ndarray:
    """(V,) uint64 hash of each vertex's coordinate bits (-0.0 and 0.0 agree)."""
    bits = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64) + 0.0).view(np.uint64)

    def block(a, b):
        with np.errstate(over="ignore"):
            h = _mix64(bits[a:b, 0])
            h = _mix64(h ^ bits[a:b, 1])
            return _mix64(h ^ bits[a:b, 2])

    return np.concatenate(map_blocks(block, len(bits), FACE_BLOCK))


def _position_ids(vertices: np.ndarray) -> np.ndarray:
    """(V,) int64 ids, equal for vertices at the same position, from a 64-bit hash of the
    coordinate bits (10x faster than ``np.unique(axis=0)``); distinct positions share an id
    with probability ~V^2 / 2^64, and callers confirm matches on the positions."""
    _, ids = np.unique(_vertex_hashes(vertices), return_inverse=True)
    return ids.reshape(-1).astype(np.int64)
