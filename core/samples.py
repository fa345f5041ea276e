"""Procedural test geometry, deterministic from a seed (no files).

* :func:`make_tree` — a tree like the paper's test model (about 100,000 polygons): trunk and
  three levels of branches as tapered cylinders, leaves as small two-sided quads spread
  through a broad ellipsoidal crown.
* :func:`make_flakes` — tiny two-sided squares at Poisson-random positions in a box, with
  uniformly random or horizontal orientations: the case for which ``exp(-rho)`` attenuation
  is exact, so the textures can be checked against theory.

Both return a :class:`core.mesh.Mesh` of triangles (each quad is two triangles), Z-up, metres.
"""
from __future__ import annotations

import numpy as np

from .errors import InputError
from .mesh import Material, Mesh

#: Bark and leaf materials of the sample tree (linear colours).
BARK = Material("bark", kd=(0.22, 0.14, 0.08), ks=0.0, n=1.0, two_sided=False)
LEAVES = (
    Material("leaf_dark", kd=(0.05, 0.18, 0.03), ks=0.1, n=20.0, kd_back=(0.16, 0.30, 0.10)),
    Material("leaf_mid", kd=(0.09, 0.26, 0.04), ks=0.1, n=20.0, kd_back=(0.24, 0.40, 0.14)),
    Material("leaf_yellow", kd=(0.20, 0.30, 0.04), ks=0.1, n=20.0, kd_back=(0.38, 0.46, 0.18)),
    Material("leaf_olive", kd=(0.12, 0.20, 0.06), ks=0.1, n=20.0, kd_back=(0.28, 0.34, 0.18)),
)
FLAKE = Material("flake", kd=(0.8, 0.8, 0.8), ks=0.0, n=1.0, two_sided=True)

# Tree shape (metres).
_TRUNK_HEIGHT = 4.6
_TRUNK_RADIUS = 0.16
_CROWN_CENTRE = np.array([0.0, 0.0, 3.85])
_CROWN_RADII = np.array([2.3, 2.3, 1.95])
_LEAF_SIZE = (0.075, 0.045)  # quad length and width
#: Per level: (branch count per parent, length ratio to parent, sides, rings).
_LEVELS = ((1, 1.0, 16, 12), (11, 0.42, 10, 6), (5, 0.45, 6, 3), (4, 0.45, 4, 2))
_BARK_FRACTION = 0.12  # share of the polygon budget the branches may take at most


def _frames(d: np.ndarray) -> tuple:
    """Two unit vectors (B, 3) perpendicular to the unit directions ``d`` (B, 3) and each other."""
    helper = np.where(np.abs(d[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(d, u)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _cylinders(p0, d, length, r0, r1, sides: int, rings: int) -> tuple:
    """Open tapered cylinders: vertices (B*(rings+1)*sides, 3) and quads (B*rings*sides, 4)."""
    b = len(p0)
    u, w = _frames(d)
    t = np.linspace(0.0, 1.0, rings + 1)
    theta = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    radius = r0[:, None] + (r1 - r0)[:, None] * t[None, :]  # (B, R+1)
    axis = p0[:, None, :] + (length[:, None] * t[None, :])[..., None] * d[:, None, :]
    ring = (np.cos(theta)[None, :, None] * u[:, None, :]
            + np.sin(theta)[None, :, None] * w[:, None, :])  # (B, S, 3)
    verts = axis[:, :, None, :] + radius[:, :, None, None] * ring[:, None, :, :]
    j, k = np.meshgrid(np.arange(rings), np.arange(sides), indexing="ij")
    k1 = (k + 1) % sides
    local = np.stack([j * sides + k, j * sides + k1, (j + 1) * sides + k1, (j + 1) * sides + k],
                     axis=-1).reshape(-1, 4)
    base = (np.arange(b) * (rings + 1) * sides)[:, None, None]
    return verts.reshape(-1, 3), (local[None] + base).reshape(-1, 4)


def _quads_to_tris(quads: np.ndarray) -> np.ndarray:
    return np.stack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]], axis=1).reshape(-1, 3)


def _branches(rng: np.random.Generator) -> list:
    """Branch cylinders per level: list of (p0, d, length, r0, r1, sides, rings)."""
    levels = []
    p0 = np.zeros((1, 3))
    d = np.array([[0.0, 0.0, 1.0]])
    length = np.array([_TRUNK_HEIGHT])
    r0 = np.array([_TRUNK_RADIUS])
    r1 = r0 * 0.35
    levels.append((p0, d, length, r0, r1, _LEVELS[0][2], _LEVELS[0][3]))
    for count, ratio, sides, rings in _LEVELS[1:]:
        pp0, pd, plen, pr0, pr1 = levels[-1][:5]
        parent = np.repeat(np.arange(len(pp0)), count)
        nb = len(parent)
        if len(levels) == 1:  # main branches: up the upper half of the trunk
            t = rng.uniform(0.42, 0.92, nb)
        else:
            t = rng.uniform(0.25, 0.95, nb)
        start = pp0[parent] + (plen[parent] * t)[:, None] * pd[parent]
        # direction: away from the parent axis with an upward bias and jitter
        u, w = _frames(pd[parent])
        phi = rng.uniform(0, 2 * np.pi, nb)
        if len(levels) == 1:
            phi = (np.arange(nb) * 2.39996 + rng.uniform(-0.3, 0.3, nb))  # golden-angle spiral
        radial = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * w
        tilt = rng.uniform(0.35, 0.9, nb)[:, None]
        nd = _unit(radial + tilt * pd[parent] + [0.0, 0.0, 0.35] + rng.normal(0, 0.15, (nb, 3)))
        # children get shorter toward the parent's tip
        ln = plen[parent] * ratio * (1.15 - 0.6 * t) * rng.uniform(0.8, 1.2, nb)
        if len(levels) == 1:
            ln *= 2.3 * (1.0 - 0.55 * (t - 0.42) / 0.5)
        # keep branch tips inside the crown (shrink until the end is at 0.9 of its radius)
        for _ in range(4):
            end = (start + ln[:, None] * nd - _CROWN_CENTRE) / _CROWN_RADII
            rad = np.linalg.norm(end, axis=1)
            ln = np.where(rad > 0.9, ln * np.clip(0.9 / rad, 0.5, 1.0), ln)
        rr0 = (pr0[parent] + (pr1[parent] - pr0[parent]) * t) * 0.6
        levels.append((start, nd, ln, rr0, rr0 * 0.3, sides, rings))
    return levels


def make_tree(seed: int = 0, polygons: int = 100_000) -> Mesh:
    """A deciduous tree of about ``polygons`` quads (bark quads + leaves), as triangles.

    Parameters
    ----------
    seed : int
        Random seed; the same seed gives identical arrays.
    polygons : int
        Number of quads (cylinder quads of trunk and branches plus leaf quads). The mesh
        holds ``2 * polygons`` triangles; the count is exact whenever ``polygons`` exceeds the
        bark's quad count (about 3,000 quads).

    The tree is about 6 m tall, Z-up, trunk base at the origin. Trunk and three branch levels
    are open tapered cylinders (material 0, ``bark``: one-sided, ks=0, n=1). Leaves are
    7.5 x 4.5 cm quads filling a broad ellipsoidal crown (centre z=3.85 m, radii 2.3, 2.3,
    1.95 m: about 40 voxels across at 50^3), denser toward its surface but present throughout,
    facing roughly outward and up with jitter. Leaves use one of four two-sided materials
    (1..4) whose ``kd_back`` is paler than ``kd``; ks=0.1, n=20. Faces are grouped by
    material (bark first, then each leaf material in turn).
    """
    if polygons < 1:
        raise InputError(f"polygons must be positive, got {polygons}")
    rng = np.random.default_rng(seed)
    levels = _branches(rng)
    verts, quads, offset = [], [], 0
    budget = int(_BARK_FRACTION * polygons)
    for p0, d, length, r0, r1, sides, rings in levels:
        nq = len(p0) * sides * rings
        if quads and offset and sum(len(q) for q in quads) + nq > budget:
            break  # small trees: drop the finest branch levels
        v, q = _cylinders(p0, d, length, r0, r1, sides, rings)
        verts.append(v)
        quads.append(q + offset)
        offset += len(v)
    bark_v = np.concatenate(verts)
    bark_q = np.concatenate(quads)
    n_leaves = max(polygons - len(bark_q), 0)

    # leaf centres: ellipsoid volume, radius ~ u**(1/4) so denser toward the surface
    dirs = _unit(rng.normal(size=(n_leaves, 3)))
    r = rng.uniform(0.0, 1.0, n_leaves) ** 0.25
    centres = _CROWN_CENTRE + dirs * r[:, None] * _CROWN_RADII
    # orientation: outward + up, jittered
    outward = _unit((centres - _CROWN_CENTRE) / _CROWN_RADII ** 2 + 1e-9)
    normal = _unit(outward + [0.0, 0.0, 0.6] + rng.normal(0.0, 0.55, (n_leaves, 3)))
    e1, e2 = _frames(normal)
    spin = rng.uniform(0, 2 * np.pi, n_leaves)[:, None]
    a = np.cos(spin) * e1 + np.sin(spin) * e2
    b = np.cross(normal, a)
    scale = rng.uniform(0.75, 1.25, n_leaves)[:, None]
    ha, hb = 0.5 * _LEAF_SIZE[0] * scale * a, 0.5 * _LEAF_SIZE[1] * scale * b
    leaf_v = np.stack([centres - ha - hb, centres + ha - hb, centres + ha + hb, centres - ha + hb],
                      axis=1).reshape(-1, 3)
    leaf_mat = np.sort(rng.integers(0, len(LEAVES), n_leaves)) + 1
    leaf_q = len(bark_v) + np.arange(4 * n_leaves).reshape(-1, 4)

    vertices = np.concatenate([bark_v, leaf_v])
    faces = _quads_to_tris(np.concatenate([bark_q, leaf_q]))
    material = np.repeat(np.concatenate([np.zeros(len(bark_q), np.int32), leaf_mat]), 2)
    return Mesh(vertices, faces, material, None, [BARK, *LEAVES])


def make_flakes(n: int = 20000, orientation: str = "random", seed: int = 0,
                box=(1.0, 1.0, 1.0), edge: float | None = None) -> Mesh:
    """``n`` tiny two-sided squares (2 triangles each) scattered in a box centred at the origin.

    Parameters
    ----------
    n : int
        Number of squares.
    orientation : {'random', 'horizontal'}
        'random': normals uniform on the sphere and a uniform in-plane rotation;
        'horizontal': every normal is +Z, in-plane rotation still random.
    seed : int
        Random seed; the same seed gives identical arrays.
    box : (3,) float
        Box edge lengths (metres); square centres are uniform (Poisson) in it.
    edge : float or None
        Square edge; default ``min(box) / 400``, far below a voxel at 32^3 (min(box)/32).

    One material, ``flake``: kd=(0.8, 0.8, 0.8), ks=0, two-sided. Squares may poke up to half a
    diagonal beyond the box.
    """
    if n < 1:
        raise InputError(f"n must be positive, got {n}")
    if orientation not in ("random", "horizontal"):
        raise InputError(f"orientation must be 'random' or 'horizontal', got {orientation!r}")
    box = np.asarray(box, dtype=np.float64)
    if box.shape != (3,) or not np.all(box > 0):
        raise InputError(f"box must be three positive lengths, got {box.tolist()}")
    if edge is None:
        edge = float(box.min()) / 400.0
    if not edge > 0:
        raise InputError(f"edge must be positive, got {edge}")
    rng = np.random.default_rng(seed)
    centres = (rng.uniform(0.0, 1.0, (n, 3)) - 0.5) * box
    if orientation == "random":
        z = rng.uniform(-1.0, 1.0, n)
        phi = rng.uniform(0.0, 2 * np.pi, n)
        s = np.sqrt(1.0 - z * z)
        normal = np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)
    else:
        normal = np.tile([0.0, 0.0, 1.0], (n, 1))
    e1, e2 = _frames(normal)
    spin = rng.uniform(0.0, 2 * np.pi, n)[:, None]
    a = (np.cos(spin) * e1 + np.sin(spin) * e2) * (0.5 * edge)
    b = np.cross(normal, a)
    verts = np.stack([centres - a - b, centres + a - b, centres + a + b, centres - a + b],
                     axis=1).reshape(-1, 3)
    faces = _quads_to_tris(np.arange(4 * n).reshape(-1, 4))
    return Mesh(verts, faces, None, None, [FLAKE])
