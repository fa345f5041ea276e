"""Sheets: which pieces in a voxel belong to one continuous surface.

The textures model a voxel's micro-surfaces as independent scatterers, so a facet's light is
attenuated by the whole voxel's density on its way out of the voxel. A facet is never behind
its own surface, though: an opaque wall crossing a voxel shadows itself by ~e^-0.5 in that
model where it is fully lit in reality (docs/fidelity.md#real-assets: the decorativePlant pot at 0.43 of
Cycles' luminance). The renderer's optional sheet correction (core.render) removes from the
light paths the density that belongs to the shaded facet's own sheet nearby.

A *sheet* is a set of faces joined across manifold edges (two faces) with a dihedral angle
below ``SMOOTH_DEG`` (a tessellated wall, a leaf's triangles, a pot's curved side), on
positions welded by value (split vertices at UV seams still join); winding is compared along
the shared edge, so inconsistently wound neighbours still join and a surface folded back
onto itself does not. Leaves meeting a stem at a crease are separate
sheets, so overlapping leaves of one connected plant still shadow each other. Per active
voxel the bake stores (:class:`VoxelSheets`):

* ``phi = sum_s S_s^2 / (sum_s S_s)^2`` over the sheets s crossing it (S: area in the
  voxel): the area-weighted mean share of a facet's own sheet, 1 for a single sheet, ~1/k
  for k similar sheets -- what the voxel's own half path loses;
* the voxel's *main* sheet (largest S) and its share ``S_main / sum_s S_s``: a neighbour
  voxel whose main sheet is the same continues the surface, and the correction also drops
  ``share_here * share_there`` of that neighbour's density (a surface smeared over a voxel
  reaches into the next ones).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .jobs import map_runs
from .mesh import FaceGeometry, Mesh, _position_ids
from .tolerances import CLOSED_VOLUME_REL

#: Faces meeting at a smaller dihedral angle continue one sheet. 65 deg keeps a hexagonal
#: branch (60 deg between sides; a convex body never shadows its own lit side) and a pot's
#: rim in one sheet; measured sheets: the sample tree's 100k leaves stay 2 triangles each,
#: decorativePlant's pot is 4 sheets, its 38k leaf triangles ~4,500 sheets.
SMOOTH_DEG = 65.0


def face_sheets(mesh: Mesh, geometry: FaceGeometry | None = None,
                smooth_deg: float = SMOOTH_DEG, with_joins: bool = False,
                with_flip: bool = False, with_shells: bool = False,
                pairs: EdgePairs | None = None):
    """(F,) int64 sheet id of each face (ids are the smallest face index of the sheet).
    ``with_joins``: also ``(F,)`` the length of the joined edges, each on one of its two faces
    (a sheet's perimeter is its faces' perimeters less twice their sum over the sheet).
    ``with_flip``: also ``(F,)`` bool, the faces wound against their sheet's first face: their
    normals negated, every face of a sheet faces one side of it (an area vector sum S N, and
    which side a ray meets, then mean the same over the whole sheet; a non-orientable sheet
    keeps one of its possible orientations). ``pairs``: the mesh's :func:`edge_pairs`, when
    the caller has them. ``with_shells``: also ``(F,)`` int64 the
    *shell* of each face (sheets joined across fold-backs, faces folded back within
    ``smooth_deg`` of lying on each other: a thin closed leaf's two layers meeting at its
    rim); ``flip`` is then relative to the shell's first face."""
    g = mesh.face_geometry() if geometry is None else geometry
    F = mesh.n_faces
    if F == 0:
        z = np.zeros(0, dtype=np.int64)
        extra = (((np.zeros(0),) if with_joins else ()) + ((np.zeros(0, bool),) if with_flip else ())
                 + ((z,) if with_shells else ()))
        return (z, *extra) if extra else z
    p = edge_pairs(mesh) if pairs is None else pairs
    f1, f2, sign = p.f1, p.f2, p.sign
    cos = sign * np.einsum("ij,ij->i", g.normal[f1], g.normal[f2])
    good = g.good[f1] & g.good[f2]
    keep = good & (cos >= np.cos(np.radians(smooth_deg)))
    if with_shells:
        # a fold back within the same angle of lying flat on itself: the rim of a thin shell
        fold = keep | (good & (cos <= -np.cos(np.radians(smooth_deg))))
        shell, flip = _components(F, f1[fold], f2[fold], sign[fold] < 0)
        sheet = _components(F, f1[keep], f2[keep])
    else:
        sheet, flip = _components(F, f1[keep], f2[keep], sign[keep] < 0)
    extra = ()
    if with_joins:  # each joined edge's length on one of its two faces
        extra += (np.bincount(f1[keep], weights=p.length[keep], minlength=F),)
    if with_flip:
        extra += (flip,)
    if with_shells:
        extra += (shell,)
    return (sheet, *extra) if extra else sheet


@dataclass
class EdgePairs:
    """The faces meeting at each manifold edge (exactly two faces) of a mesh, on positions
    welded by value (:func:`edge_pairs`). Computed once per bake: the bake's later meshes
    keep the edges and only rewind or renumber faces (:meth:`rewound`, :meth:`take`)."""

    f1: np.ndarray  # (E,) int64
    f2: np.ndarray  # (E,) int64
    #: (E,) +1 where the two faces run the edge in opposite directions (consistently wound),
    #: -1 where one of them is wound the other way
    sign: np.ndarray
    length: np.ndarray  # (E,) the edge's length
    #: (F,) bool: a face with a boundary edge (one face) or one of three or more faces
    open_face: np.ndarray

    def rewound(self, flipped: np.ndarray) -> "EdgePairs":
        """The pairs after the faces ``flipped`` (F,) bool had their winding reversed."""
        s = np.where(flipped[self.f1] != flipped[self.f2], -self.sign, self.sign)
        return EdgePairs(self.f1, self.f2, s, self.length, self.open_face)

    def take(self, order: np.ndarray) -> "EdgePairs":
        """The pairs of ``mesh.take_faces(order)`` (a reordering of every face)."""
        new = np.empty(len(order), dtype=np.int64)
        new[order] = np.arange(len(order))
        return EdgePairs(new[self.f1], new[self.f2], self.sign, self.length,
                         self.open_face[order])


def edge_pairs(mesh: Mesh) -> EdgePairs:
    """:class:`EdgePairs` of ``mesh``: one sort of its faces' edges."""
    F = mesh.n_faces
    if F == 0:
        z = np.zeros(0, dtype=np.int64)
        return EdgePairs(z, z, np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool))
    vid = _position_ids(mesh.vertices)[mesh.faces]  # (F, 3) welded corner ids
    a = vid.reshape(-1)
    b = np.roll(vid, -1, axis=1).reshape(-1)
    forward = a < b  # the direction the face's winding runs along the edge
    n_ids = int(vid.max()) + 1
    key = np.minimum(a, b) * n_ids + np.maximum(a, b)
    key[a == b] = -1  # a degenerate edge joins nothing
    # (a pair's order does not matter: both sides are symmetric) one sort of the keys with
    # each edge's index in their low bits where they fit (2x faster than an argsort)
    E = len(key)
    bits = E.bit_length()
    if (n_ids * n_ids + 1).bit_length() + bits <= 62:
        packed = (key + 1) << bits
        packed |= np.arange(E)
        packed.sort()
        order = packed & ((1 << bits) - 1)
        key = (packed >> bits) - 1
    else:
        order = np.argsort(key)
        key = key[order]
    edge_face, forward = order // 3, forward[order]
    # manifold edges only (exactly two faces): where three or more faces meet, which of them
    # continue each other is not defined by the edge, and no pairing is taken
    first = np.concatenate([[True], key[1:] != key[:-1]])
    starts = np.flatnonzero(first)
    count = np.diff(np.append(starts, len(key)))
    two = starts[(count == 2) & (key[starts] >= 0)]
    f1, f2 = edge_face[two], edge_face[two + 1]
    # consistently wound neighbours run the shared edge in opposite directions; where they run
    # it the same way one of them is flipped
    sign = np.where(forward[two] != forward[two + 1], 1.0, -1.0)
    f, c = np.divmod(order[two], 3)  # the edge runs from corner c of face f
    seg = mesh.vertices[mesh.faces[f, c]] - mesh.vertices[mesh.faces[f, (c + 1) % 3]]
    open_edge = np.repeat((count != 2) & (key[starts] >= 0), count)
    open_face = np.zeros(F, dtype=bool)
    open_face[edge_face[open_edge]] = True
    return EdgePairs(f1, f2, sign, np.sqrt(np.einsum("ij,ij->i", seg, seg)), open_face)


def closed_bodies(mesh: Mesh, geometry: FaceGeometry | None = None,
                  pairs: EdgePairs | None = None):
    """Closed surfaces: ``(closed (F,) bool, inward (F,) bool)``. A body is a connected
    component of faces joined at manifold edges whatever their angle; it is closed when none
    of its faces has a boundary or a non-manifold edge (and it encloses a volume); ``inward``:
    the faces of a closed body whose winding points into it (oriented against their body by
    the winding parity, the body outward by the sign of its enclosed volume)."""
    g = mesh.face_geometry() if geometry is None else geometry
    F = mesh.n_faces
    if F == 0:
        return np.zeros(0, bool), np.zeros(0, bool)
    p = edge_pairs(mesh) if pairs is None else pairs
    f1, f2, sign = p.f1, p.f2, p.sign
    # a face with a free or non-manifold edge (or degenerate) is in no closed body, nor is any
    # face joined to it: the components are labelled over the other faces only (most faces
    # of foliage are open: a leaf, a card), and those touching an open face are open
    open_f = p.open_face | ~g.good
    ok = g.good[f1] & g.good[f2]
    inner = ok & ~open_f[f1] & ~open_f[f2]
    body, flip = _components(F, f1[inner], f2[inner], sign[inner] < 0)
    touch = ok & (open_f[f1] != open_f[f2])
    open_body = np.zeros(F, dtype=bool)
    open_body[body[np.where(open_f[f1[touch]], f2[touch], f1[touch])]] = True
    closed = ~open_f & ~open_body[body]
    cand = np.flatnonzero(closed)
    if not len(cand):
        return closed, np.zeros(F, dtype=bool)
    # the enclosed volume, oriented as each body's first face (divergence theorem)
    t = mesh.vertices[mesh.faces[cand]]
    vol = np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])) / 6.0
    b = body[cand]
    body_vol = np.bincount(b, weights=np.where(flip[cand], -vol, vol), minlength=F)
    body_area = np.bincount(b, weights=0.5 * g.double_area[cand], minlength=F)
    # its outside is defined where the volume is more than rounding (two coincident layers
    # sewn at their rim enclose none)
    thick = np.abs(body_vol) > CLOSED_VOLUME_REL * body_area ** 1.5
    closed[cand] = thick[b]
    inward = closed & (flip ^ (body_vol[body] < 0))
    return closed, inward


def _components(n: int, u: np.ndarray, w: np.ndarray, odd: np.ndarray | None = None):
    """Connected components of the graph on ``n`` nodes with edges (u, w): each node's label
    is the smallest node of its component. Hooking roots onto the smaller root, then pointer
    jumping to the roots, until no edge joins two roots (a few rounds, each O(n + edges)).

    ``odd`` (per edge, bool): the edge's two nodes differ in parity (a face wound against its
    neighbour); then also each node's parity relative to its label, (labels, parity). The
    parity to the parent is carried along: hooking a root sets it from the hooking edge (the
    edge of the smallest new parent where several hook one root), jumping composes it by XOR.
    An odd cycle (a non-orientable sheet) keeps the parities of the edges that hooked it."""
    parent = np.arange(n)
    par = np.zeros(n, dtype=bool)  # parity to parent
    with_par = odd is not None
    odd = np.zeros(len(u), dtype=bool) if odd is None else np.asarray(odd, dtype=bool)
    while len(u):
        pu, pw = parent[u], parent[w]
        join = pu != pw
        if not join.any():
            break
        u, w, odd, pu, pw = u[join], w[join], odd[join], pu[join], pw[join]
        hi, lo = np.maximum(pu, pw), np.minimum(pu, pw)
        if with_par:  # parent[] is fully jumped here: par[] is each node's parity to its root
            rel = par[u] ^ par[w] ^ odd
            first = np.lexsort((lo, hi))  # per root hi, its smallest new parent first
            first = first[np.concatenate([[True], hi[first][1:] != hi[first][:-1]])]
            par[hi[first]] = rel[first]
            parent[hi[first]] = lo[first]
        else:
            np.minimum.at(parent, hi, lo)
        while True:
            up = parent[parent]
            if np.array_equal(up, parent):
                break
            if with_par:
                par = par ^ par[parent]
            parent = up
    return (parent, par) if with_par else parent


@dataclass
class VoxelSheets:
    """Per active voxel: own-sheet share ``phi``, main sheet id, and the main sheet's share."""

    phi: np.ndarray  # (V,) float64 in (0, 1]
    main: np.ndarray  # (V,) int64 sheet id (core.sheets.face_sheets) of the largest sheet
    main_share: np.ndarray  # (V,) float64 in (0, 1]


def voxel_sheets(voxel: np.ndarray, face: np.ndarray, S: np.ndarray, sheet: np.ndarray,
                 n_voxels: int) -> VoxelSheets:
    """:class:`VoxelSheets` from voxel-sorted pieces (voxel, face, S), ``sheet`` per face.

    Voxels crossed by one sheet (detected by the sheets' min == max) need no grouping; the
    others group their pieces by (voxel, sheet) with one sort. Runs on voxel-aligned blocks
    (core.jobs.map_runs), each independent."""
    if len(voxel) == 0:
        z = np.zeros(0)
        return VoxelSheets(z, np.zeros(0, dtype=np.int64), z)
    n_ids = int(sheet.max(initial=0)) + 1

    def block(a, b):  # pieces a:b, whole voxels
        v = voxel[a:b]
        starts = np.flatnonzero(np.concatenate([[True], v[1:] != v[:-1]]))
        return _voxel_sheets(starts, face[a:b], S[a:b], sheet, n_ids)

    parts = map_runs(block, voxel, PIECE_BLOCK)
    out = VoxelSheets(*(np.concatenate([p[i] for p in parts]) for i in range(3)))
    if len(out.phi) != n_voxels:
        raise ValueError(f"pieces cover {len(out.phi)} voxels, expected {n_voxels}")
    return out


#: Pieces per block of :func:`voxel_sheets` (about; blocks end between voxels).
PIECE_BLOCK = 1 << 17


def _voxel_sheets(starts, face, S, sheet, n_ids):
    n = len(starts)
    s = sheet[face]
    phi, share = np.ones(n), np.ones(n)
    main = s[starts].copy()
    mixed = np.minimum.reduceat(s, starts) != np.maximum.reduceat(s, starts)
    if not mixed.any():
        return phi, main, share
    owner = np.repeat(np.arange(n), np.diff(np.append(starts, len(face))))
    rows = np.flatnonzero(mixed[owner])
    key = owner[rows] * n_ids + s[rows]  # < V * F: fits int64
    order = np.argsort(key)
    key, w = key[order], S[rows][order]
    new = np.concatenate([[True], key[1:] != key[:-1]])
    g_area = np.bincount(np.cumsum(new) - 1, weights=w)
    g_owner, g_sheet = np.divmod(key[new], n_ids)
    tot = np.bincount(g_owner, weights=g_area, minlength=n)
    sq = np.bincount(g_owner, weights=g_area * g_area, minlength=n)
    m = np.flatnonzero(mixed)
    safe = np.where(tot[m] > 0, tot[m], 1.0)
    phi[m] = sq[m] / safe ** 2
    # the main sheet: the largest group of each voxel (ties: the smallest sheet id -- groups
    # come sorted by (voxel, sheet), so the first maximum of each voxel's run)
    o_starts = np.flatnonzero(np.concatenate([[True], g_owner[1:] != g_owner[:-1]]))
    o_count = np.diff(np.append(o_starts, len(g_owner)))
    at_max = np.flatnonzero(g_area == np.repeat(np.maximum.reduceat(g_area, o_starts), o_count))
    first = at_max[np.concatenate([[True], g_owner[at_max][1:] != g_owner[at_max][:-1]])]
    owners = g_owner[first]  # every mixed voxel once
    main[owners] = g_sheet[first]
    share[owners] = g_area[first] / np.where(tot[owners] > 0, tot[owners], 1.0)
    return phi, main, share
