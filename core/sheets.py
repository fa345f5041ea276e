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

#: Faces meeting at a smaller dihedral angle continue one sheet. 65 deg keeps a hexagonal
#: branch (60 deg between sides; a convex body never shadows its own lit side) and a pot's
#: rim in one sheet; measured sheets: the sample tree's 100k leaves stay 2 triangles each,
#: decorativePlant's pot is 4 sheets, its 38k leaf triangles ~4,500 sheets.
SMOOTH_DEG = 65.0


def face_sheets(mesh: Mesh, geometry: FaceGeometry | None = None,
                smooth_deg: float = SMOOTH_DEG, with_joins: bool = False):
    """(F,) int64 sheet id of each face (ids are the smallest face index of the sheet).
    ``with_joins``: also ``(F,)`` the length of the edges each face shares with a later face
    of its sheet (the sheet's perimeter is its faces' perimeters less twice their sum)."""
    g = mesh.face_geometry() if geometry is None else geometry
    F = mesh.n_faces
    if F == 0:
        z = np.zeros(0, dtype=np.int64)
        return (z, np.zeros(0)) if with_joins else z
    vid = _position_ids(mesh.vertices)[mesh.faces]  # (F, 3) welded corner ids
    a = vid.reshape(-1)
    b = np.roll(vid, -1, axis=1).reshape(-1)
    forward = a < b  # the direction the face's winding runs along the edge
    n_ids = int(vid.max()) + 1
    key = np.minimum(a, b) * n_ids + np.maximum(a, b)
    key[a == b] = -1  # a degenerate edge joins nothing
    order = np.argsort(key)  # (a pair's order does not matter: both sides are symmetric)
    key, edge_face, forward = key[order], order // 3, forward[order]
    # manifold edges only (exactly two faces): where three or more faces meet, which of them
    # continue each other is not defined by the edge, and no pairing is taken
    first = np.concatenate([[True], key[1:] != key[:-1]])
    starts = np.flatnonzero(first)
    count = np.diff(np.append(starts, len(key)))
    two = starts[(count == 2) & (key[starts] >= 0)]
    f1, f2 = edge_face[two], edge_face[two + 1]
    # consistently wound neighbours run the shared edge in opposite directions; where they run
    # it the same way one of them is flipped, so compare its reversed normal. A fold back onto
    # itself (a thin shell's rim, a knife edge) then has cos ~ -1 and splits the sheet.
    sign = np.where(forward[two] != forward[two + 1], 1.0, -1.0)
    cos = sign * np.einsum("ij,ij->i", g.normal[f1], g.normal[f2])
    keep = g.good[f1] & g.good[f2] & (cos >= np.cos(np.radians(smooth_deg)))
    sheet = _components(F, f1[keep], f2[keep])
    if not with_joins:
        return sheet
    e = order[two[keep]]  # the joined edges: edge e runs from corner e % 3 of face e // 3
    f, c = np.divmod(e, 3)
    seg = mesh.vertices[mesh.faces[f, c]] - mesh.vertices[mesh.faces[f, (c + 1) % 3]]
    return sheet, np.bincount(f, weights=np.sqrt(np.einsum("ij,ij->i", seg, seg)), minlength=F)


def _components(n: int, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Connected components of the graph on ``n`` nodes with edges (u, w): each node's label
    is the smallest node of its component. Hooking roots onto the smaller root, then pointer
    jumping to the roots, until no edge joins two roots (a few rounds, each O(n + edges))."""
    parent = np.arange(n)
    while len(u):
        pu, pw = parent[u], parent[w]
        join = pu != pw
        if not join.any():
            break
        u, w, pu, pw = u[join], w[join], pu[join], pw[join]
        np.minimum.at(parent, np.maximum(pu, pw), np.minimum(pu, pw))
        while True:
            up = parent[parent]
            if np.array_equal(up, parent):
                break
            parent = up
    return parent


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
