"""Where the palm's fronds are too bright per unit coverage: three direct checks against the
polygons themselves, every shadow off.

Every camera ray of a supersampled image is intersected with *every* triangle it crosses
(screen-space rasterisation, then the exact ray/plane hit), so each hit carries its depth,
its voxel and the facet's unshadowed diffuse term g = max(0, N_eye . L) (N_eye: the flat
normal turned toward the eye, as Cycles' two-sided diffuse). Ray hits sample facets in
proportion to their projected area. Image-level figures weight each voxel by what the eye
sees of it (the rays whose first hit lies in it).

1. ``visibility``: the mean g of every hit in a voxel (what the textures shade a voxel with,
   S |N.E|-weighted over its facets), of the first hit of each ray inside the voxel (its
   front-most facets), and of the first hit overall (what Cycles shows): does the exp
   model's "every facet seen in proportion to its projected area" brighten the image?
2. ``shading``: the baked texture's own radiance per unit density toward the eye, over
   (kd / pi) E, against the rasterised mean g of the same voxel -- the improved type's
   points and its remainder (the method's isotropic one, ``model="plain"``, or the
   correlated bake's fold into the nearest points).
3. ``coverage``: each voxel's share of the rays crossing it that hit its pieces (the rays
   crossing a voxel: its projected area over a ray's footprint at its distance), against
   the model's 1 - exp(-omega rho / A), by thirds of the voxels' brightness; and against
   the same with the voxel's pieces placed within their footprint f (the share of the
   cross-section their projected spread covers, sqrt(det) of their projected second
   moments over a uniformly filled voxel's): 1 - f + f exp(-omega rho / (A f)); and the
   model's depth omega rho / A against the exact one (the hits of each voxel, each by its
   face's core.shells weight, over the rays crossing it), and the model's coverage with that
   exact depth put in (what is left is how the pieces overlap).

4. ``shadows`` (with ``--shadows``): the share of the seen facets' unshadowed light that
   reaches them, g-weighted -- the true one from a shadow map of the same triangles toward
   the sun (``--texel`` metres, a facet lit when nothing lies more than 1 cm nearer the sun
   along its texel) -- against the textures' own: their mean luminance per unit coverage
   with shadows over the same without (the light transmittance 1, no light or hot-spot
   term), for the terms added one at a time.

5. ``sharing`` (with ``--sharing``): per voxel, the light reaching the seen facets (first
   hits) against the voxel's, true from the same shadow map -- at the voxel's centre (a
   g-weighted least-squares fit of lit ~ a + b . q over every facet the rays cross, q from
   the centre), at the seen facets' mean position (the position term), and the seen facets'
   own over that (what their eye and light paths share: the hot-spot term) -- against the
   correlated model's T, 1 - g . q at the same true position (core.render's gradient) and
   exp(H) (core.render.shared_light_depth, without the eye path's cap), seen-weighted over
   the voxels by thirds of the model's H; and the image with every light transmittance 1
   (eye side and shading only) against the facets' unshadowed g.

    .venv/bin/python bench/visibility_study.py [--asset palm] [--materials Leaves OldLeaves]
        [--view far] [--resolution 50] [--supersample 16] [--shadows] [--sharing]
        [--texel 0.003]

The materials are flat grey 0.5 (the texture is not what is measured). Prints JSON. A study,
no timings: it checks a reading before a model is built on it.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from bench.fidelity_real import VIEWS, framed_scene, load_asset  # noqa: E402
from core.grid import Grid  # noqa: E402
from core.scene import load_scene  # noqa: E402

#: candidate (ray, triangle) pairs handled at once
PAIR_BLOCK = 1 << 22


def ray_hits(tris, cam, width, height, supersample):
    """Every (ray, triangle) hit of a ``width`` x ``height`` camera at ``supersample`` rays a
    pixel side: (ray index, triangle index, hit points (N, 3), ray directions (N, 3))."""
    f, r, u = cam.frame()
    loc = np.asarray(cam.location, float)
    t = np.tan(np.radians(cam.fov_y_deg) / 2)
    rel = tris - loc
    z = rel @ f
    sx = (rel @ r) / (z * t)
    sy = (rel @ u) / (z * t)
    W, H = width * supersample, height * supersample
    px = (sx * (height / width) + 1) * W / 2  # pixel coords in the supersampled image
    py = (1 - sy) * H / 2
    x0 = np.clip(np.floor(px.min(1) - 0.5).astype(np.int64) + 1, 0, W)
    x1 = np.clip(np.floor(px.max(1) - 0.5).astype(np.int64) + 1, 0, W)
    y0 = np.clip(np.floor(py.min(1) - 0.5).astype(np.int64) + 1, 0, H)
    y1 = np.clip(np.floor(py.max(1) - 0.5).astype(np.int64) + 1, 0, H)
    nx, ny = x1 - x0, y1 - y0
    count = nx * ny
    n = tris.shape[0]
    e1, e2 = tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    normal = np.cross(e1, e2)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    out = []
    starts = np.concatenate([[0], np.cumsum(count)])
    tri_order = np.arange(n)
    lo = 0
    while lo < n:  # blocks of triangles whose candidate pairs fit PAIR_BLOCK
        hi = int(np.searchsorted(starts, starts[lo] + PAIR_BLOCK, side="right")) - 1
        hi = max(hi, lo + 1)
        idx = tri_order[lo:hi]
        c = count[idx]
        tri = np.repeat(idx, c)
        k = np.arange(c.sum()) - np.repeat(starts[idx] - starts[lo], c)
        xs = x0[tri] + k % np.maximum(nx[tri], 1)
        ys = y0[tri] + k // np.maximum(nx[tri], 1)
        qx, qy = xs + 0.5, ys + 0.5
        ax, ay = px[tri, 0], py[tri, 0]
        bx, by = px[tri, 1], py[tri, 1]
        cx, cy = px[tri, 2], py[tri, 2]
        d1 = (bx - ax) * (qy - ay) - (by - ay) * (qx - ax)
        d2 = (cx - bx) * (qy - by) - (cy - by) * (qx - bx)
        d3 = (ax - cx) * (qy - cy) - (ay - cy) * (qx - cx)
        inside = ((d1 >= 0) & (d2 >= 0) & (d3 >= 0)) | ((d1 <= 0) & (d2 <= 0) & (d3 <= 0))
        tri, xs, ys = tri[inside], xs[inside], ys[inside]
        _, d = cam.image_plane((xs + 0.5) / supersample, (ys + 0.5) / supersample)
        nd = np.einsum("ij,ij->i", normal[tri], d)
        ok = np.abs(nd) > 1e-12
        tri, xs, ys, d, nd = tri[ok], xs[ok], ys[ok], d[ok], nd[ok]
        s = np.einsum("ij,ij->i", normal[tri], tris[tri, 0] - loc) / nd
        keep = s > 0
        out.append((ys[keep] * W + xs[keep], tri[keep], loc + s[keep, None] * d[keep], d[keep],
                    s[keep]))
        lo = hi
    ray, tri, p, d, s = (np.concatenate(a) for a in zip(*out))
    return ray, tri, p, d, s, normal


def _fronds(asset, materials, view, resolution):
    from bench.cycles_reference import diffuse_only

    mesh = diffuse_only(load_asset(asset))
    v = VIEWS[view]
    scene_d = framed_scene(mesh, v["size"], v["distance"])  # framed on the whole asset
    grid = Grid.from_bounds(*mesh.bounds(), resolution or v["resolution"])  # its grid
    names = [m.name for m in mesh.materials]
    pick = (np.isin(mesh.material, [names.index(m) for m in materials]) if materials
            else np.ones(mesh.n_faces, bool))
    part = mesh.take_faces(np.flatnonzero(pick))
    part.materials = [dataclasses.replace(m, image=None, kd=(0.5, 0.5, 0.5))
                      for m in part.materials]
    return part, scene_d, grid, v


def _hits(part, scene, grid, supersample, with_faces=False):
    """Per hit, sorted by (ray, depth): ray, voxel, g, depth, point; ``first`` (of its ray) and
    ``front`` (first of its ray inside its voxel); ``with_faces``: also the face hit."""
    tris = part.vertices[part.faces]
    light = np.asarray(scene.lights[0].direction, float)
    ray, tri, p, d, s, normal = ray_hits(tris, scene.camera, scene.camera.width,
                                         scene.camera.height, supersample)
    nd = np.einsum("ij,ij->i", normal[tri], d)
    g = np.maximum((normal[tri] * -np.sign(nd)[:, None]) @ light, 0.0)
    cell = np.floor((p - np.asarray(grid.origin)) / grid.h).astype(np.int64)
    cell = np.clip(cell, 0, np.asarray(grid.dims) - 1)
    vox = (cell[:, 0] * grid.dims[1] + cell[:, 1]) * grid.dims[2] + cell[:, 2]
    order = np.lexsort((s, ray))
    ray, vox, g, s, p, tri = ray[order], vox[order], g[order], s[order], p[order], tri[order]
    first = np.r_[True, ray[1:] != ray[:-1]]
    o2 = np.lexsort((s, vox, ray))
    front = np.zeros(len(ray), bool)
    front[o2] = np.r_[True, (ray[o2][1:] != ray[o2][:-1]) | (vox[o2][1:] != vox[o2][:-1])]
    return (ray, vox, g, s, p, first, front) + ((tri,) if with_faces else ())


def _footprint(part, grid, tex, view):
    """(V,) share of each voxel's cross-section toward ``view`` (V, 3) that its pieces'
    projected spread covers: sqrt(det) of the projected second moments of its pieces
    (S |N.V|-weighted, each piece's own extent included) over a uniformly filled voxel's
    h^2 / 12, at most 1."""
    from core.clip import clip_mesh

    sub = clip_mesh(part, grid, with_vertices=True)
    P = sub.vertex_positions(part)
    off, cnt = sub.vertex_offsets, np.diff(sub.vertex_offsets)
    pc = np.repeat(np.arange(len(sub)), cnt - 2)  # fan triangles of each piece
    k = np.arange(len(pc)) - np.repeat(np.cumsum(cnt - 2) - (cnt - 2), cnt - 2)
    a, b, c = P[off[:-1][pc]], P[off[:-1][pc] + k + 1], P[off[:-1][pc] + k + 2]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    centre = (a + b + c) / 3
    own = sum(np.einsum("ti,tj->tij", x - centre, x - centre) for x in (a, b, c)) / 12.0
    vpos = np.searchsorted(tex.voxels, sub.voxel[pc])
    w = area * np.abs(np.einsum("tk,tk->t", sub.face_normals[sub.face[pc]], view[vpos]))
    n = tex.n_voxels
    W = np.maximum(np.bincount(vpos, weights=w, minlength=n), 1e-300)
    mean = np.stack([np.bincount(vpos, weights=w * centre[:, i], minlength=n)
                     for i in range(3)], 1) / W[:, None]
    dc = centre - mean[vpos]
    second = own + np.einsum("ti,tj->tij", dc, dc)
    cov = np.stack([np.stack([np.bincount(vpos, weights=w * second[:, i, j], minlength=n)
                              for j in range(3)], 1) for i in range(3)], 1) / W[:, None, None]
    e1 = np.cross(view, np.where(np.abs(view[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(view, e1)
    m11, m22, m12 = (np.einsum("vi,vij,vj->v", x, cov, y) for x, y in ((e1, e1), (e2, e2), (e1, e2)))
    return np.clip(np.sqrt(np.maximum(m11 * m22 - m12 ** 2, 0.0)) / (grid.h ** 2 / 12.0), 1e-3, 1.0)


def _shadow_map(tris, light, texel):
    """(lookup(points) -> the largest depth toward the sun over each point's texel): an
    orthographic depth map of ``tris`` along ``light`` (toward the sun), ``texel`` metres."""
    e1 = np.cross(light, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(light, e1)
    X, Y, Z = tris @ e1, tris @ e2, tris @ light
    x0, y0 = X.min(), Y.min()
    px, py = (X - x0) / texel, (Y - y0) / texel
    W, H = int(px.max()) + 2, int(py.max()) + 2
    zbuf = np.full(W * H, -np.inf)
    xa = np.floor(px.min(1) - 0.5).astype(np.int64) + 1
    ya = np.floor(py.min(1) - 0.5).astype(np.int64) + 1
    nx = np.maximum(np.floor(px.max(1) - 0.5).astype(np.int64) + 1 - xa, 0)
    ny = np.maximum(np.floor(py.max(1) - 0.5).astype(np.int64) + 1 - ya, 0)
    count = nx * ny
    starts = np.concatenate([[0], np.cumsum(count)])
    lo, n = 0, len(tris)
    while lo < n:  # blocks of triangles whose candidate texels fit PAIR_BLOCK
        hi = max(int(np.searchsorted(starts, starts[lo] + PAIR_BLOCK, side="right")) - 1, lo + 1)
        idx = np.arange(lo, hi)
        t = np.repeat(idx, count[idx])
        k = np.arange(len(t)) - np.repeat(starts[idx] - starts[lo], count[idx])
        xs, ys = xa[t] + k % np.maximum(nx[t], 1), ya[t] + k // np.maximum(nx[t], 1)
        qx, qy = xs + 0.5, ys + 0.5
        ax, ay, bx, by, cx, cy = px[t, 0], py[t, 0], px[t, 1], py[t, 1], px[t, 2], py[t, 2]
        den = (by - cy) * (ax - cx) + (cx - bx) * (ay - cy)
        ok = np.abs(den) > 1e-18
        den = np.where(ok, den, 1.0)
        l1 = ((by - cy) * (qx - cx) + (cx - bx) * (qy - cy)) / den
        l2 = ((cy - ay) * (qx - cx) + (ax - cx) * (qy - cy)) / den
        inside = ok & (l1 >= 0) & (l2 >= 0) & (1 - l1 - l2 >= 0)
        z = l1 * Z[t, 0] + l2 * Z[t, 1] + (1 - l1 - l2) * Z[t, 2]
        np.maximum.at(zbuf, (ys * W + xs)[inside], z[inside])
        lo = hi

    def lookup(points):
        qx = np.clip(((points @ e1 - x0) / texel).astype(np.int64), 0, W - 1)
        qy = np.clip(((points @ e2 - y0) / texel).astype(np.int64), 0, H - 1)
        return zbuf[qy * W + qx]
    return lookup


def _shadow_factors(part, scene_d, scene, tex, light, hit_points, g, texel, samples):
    """The true and the textures' share of the seen facets' light that reaches them."""
    import core.render as R
    from bench.compare import LUMA
    from core.render import render

    depth = _shadow_map(part.vertices[part.faces], light, texel)(hit_points)
    lit = depth <= hit_points @ light + 0.01
    out = {"true": round(float((g * lit).mean() / g.mean()), 4)}

    def per_coverage(terms, unshadowed=False):
        saved, saved_t = R.CORRELATION_TERMS, R.cached_transmittance
        R.CORRELATION_TERMS = terms
        if unshadowed:
            R.cached_transmittance = lambda texture, *a, **k: np.ones(texture.n_voxels)
        try:
            img = render(tex, scene_d, samples=samples)
        finally:
            R.CORRELATION_TERMS, R.cached_transmittance = saved, saved_t
        return (img[..., :3] @ LUMA).sum() / img[..., 3].sum()

    every = R.CORRELATION_TERMS
    off = per_coverage(tuple(t for t in every if t not in ("light", "hotspot")), unshadowed=True)
    for name, terms in (("plain", ()), ("eye+light", ("eye", "light")),
                        ("eye+light+hotspot", ("eye", "light", "hotspot")), ("default", every)):
        f = per_coverage(terms) / off
        out[name] = {"factor": round(float(f), 4),
                     "vs_true_pct": round(float(100 * (f / out["true"] - 1)), 1)}
    return out


def _sharing(part, scene, tex, light, hits, texel, supersample, samples):
    """The seen facets' gain in light over their voxel's facets, true and the model's, split
    into where they sit (the position term) and what their eye and light paths share (the
    hot-spot term's H), seen-weighted over the voxels (g of the first hits)."""
    import core.render as R

    ray, vox, g, s, p, first, front = hits
    lit = (_shadow_map(part.vertices[part.faces], light, texel)(p) <= p @ light + 0.01)
    pos = np.searchsorted(tex.voxels, vox)
    n = tex.n_voxels
    q = (p - tex.grid.centers(tex.voxels)[pos]) / tex.grid.h  # from the centre, voxel units
    X = np.concatenate([np.ones((len(q), 1)), q], axis=1)
    # the true light across each voxel: g-weighted least squares lit ~ a + b . q, all facets
    M = np.zeros((n, 4, 4))
    r = np.zeros((n, 4))
    for i in range(4):
        r[:, i] = np.bincount(pos, weights=g * lit * X[:, i], minlength=n)
        for j in range(4):
            M[:, i, j] = np.bincount(pos, weights=g * X[:, i] * X[:, j], minlength=n)
    W = M[:, 0, 0]
    ok = W > 0
    lit_all = np.where(ok, r[:, 0] / np.where(ok, W, 1.0), 0.0)
    ridge = 1e-3 * np.maximum(W, 1e-12)[:, None, None] * np.diag([0.0, 1.0, 1.0, 1.0])
    coef = np.linalg.solve(M + ridge + np.eye(4)[None] * 1e-300 * (~ok)[:, None, None],
                           r[:, :, None])[:, :, 0]
    seen_w = np.bincount(pos[first], weights=g[first], minlength=n)
    sw = np.where(seen_w > 0, seen_w, 1.0)
    lit_seen = np.bincount(pos[first], weights=g[first] * lit[first], minlength=n) / sw
    q_seen = np.stack([np.bincount(pos[first], weights=g[first] * q[first, i], minlength=n)
                       for i in range(3)], 1) / sw[:, None]
    t_pos = np.clip(coef[:, 0] + np.einsum("vk,vk->v", coef[:, 1:], q_seen), 0.0, 1.0)
    frame = R._Frame(tex)
    view = scene.camera.view_dirs(frame.centres)
    sigma = tex.density_at(view) * tex.correlation.interpolate(view)
    lobj = scene.lights[0]
    T, H = R.shared_light_depth(tex, lobj, view, sigma, 1.0, frame)
    L, _ = lobj.toward(frame.centres)
    tau = -np.log(np.maximum(T, 1e-12))
    grad = R.light_depth_gradient(frame, tau) * (
        1.0 - R.own_shared_share(tex, L, view, sigma))[:, None]
    pos_m = np.maximum(1.0 - np.einsum("vk,vk->v", grad, q_seen), 0.0)
    w = seen_w

    def tot(x, m=slice(None)):
        return float((w * x)[m].sum())
    light_obj = scene.lights[0]
    # the eye side alone: every light transmittance 1, against the facets' unshadowed g
    from bench.compare import LUMA

    saved, saved_t = R.CORRELATION_TERMS, R.cached_transmittance
    R.CORRELATION_TERMS = ("eye",)
    R.cached_transmittance = lambda texture, *a, **k: np.ones(texture.n_voxels)
    try:
        img = np.asarray(R.render(tex, scene, samples=samples))
    finally:
        R.CORRELATION_TERMS, R.cached_transmittance = saved, saved_t
    cam = scene.camera
    rays = float(cam.width * cam.height * supersample ** 2)
    true_cov = first.sum() / rays
    E = float(np.asarray(light_obj.irradiance(None)) @ LUMA)  # a sun
    true_lum = 0.5 / np.pi * E * g[first].sum() / rays  # the fronds are grey 0.5
    lum, cov = float((img[..., :3] @ LUMA).mean()), float(img[..., 3].mean())
    unshadowed = {"luminance_pct": round(100 * (lum / true_lum - 1), 1),
                  "coverage_pct": round(100 * (cov / true_cov - 1), 1),
                  "per_coverage_pct": round(100 * (lum / cov / (true_lum / true_cov) - 1), 1)}
    one = np.ones(n)
    t_centre = np.clip(coef[:, 0], 0.0, 1.0)  # the fit at the voxel's centre (the model's T)
    out = {}
    thirds = np.digitize(H, np.quantile(H[w > 0], [1 / 3, 2 / 3]))
    for k, name in enumerate(("lowest H third", "middle H third", "highest H third", "all")):
        m = thirds == k if k < 3 else np.ones(n, bool)
        out[name] = {
            "light_all_facets": {"true": round(tot(lit_all, m) / tot(one, m), 4)},
            "light_at_centre": {"true": round(tot(t_centre, m) / tot(one, m), 4),
                                "model": round(tot(T, m) / tot(one, m), 4)},
            "position_gain": {"true": round(tot(t_pos, m) / tot(t_centre, m), 4),
                              "model": round(tot(T * pos_m, m) / tot(T, m), 4)},
            "shared_gain": {"true": round(tot(lit_seen, m) / tot(t_pos, m), 4),
                            "model": round(tot(T * pos_m * np.exp(H), m) / tot(T * pos_m, m), 4)},
            "seen_light": {"true": round(tot(lit_seen, m) / tot(one, m), 4),
                           "model": round(tot(T * pos_m * np.exp(H), m) / tot(one, m), 4)}}
    out["unshadowed (eye side and shading)"] = unshadowed
    return out


def study(asset="palm", materials=("Leaves", "OldLeaves"), view="far", resolution=None,
          supersample=16, shadows=False, texel=0.003, sharing=False):
    from core.bake import bake
    from core.shells import find_shells

    part, scene_d, grid, v = _fronds(asset, materials, view, resolution)
    scene = load_scene(scene_d)
    cam = scene.camera
    light = np.asarray(scene.lights[0].direction, float)
    ray, vox, g, s, p, first, front, tri = _hits(part, scene, grid, supersample, with_faces=True)
    out = {"asset": asset, "materials": list(materials), "view": view,
           "resolution": int(max(grid.dims)), "supersample": supersample,
           "covered_rays": int(first.sum()), "hits": int(len(g)),
           "hits_per_ray_and_voxel": round(float(len(g) / front.sum()), 3)}

    # 1. visibility inside a voxel
    uv, inv = np.unique(vox, return_inverse=True)
    def mean_g(mask):
        n = np.bincount(inv[mask], minlength=len(uv)).astype(float)
        return np.bincount(inv[mask], weights=g[mask], minlength=len(uv)) / np.maximum(n, 1)
    seen_w = np.bincount(inv[first], minlength=len(uv)).astype(float)
    seen = g[first].mean()
    out["visibility"] = {
        "g_seen": round(float(seen), 4),
        "all_facets_vs_seen_pct": round(float(100 * ((mean_g(np.ones(len(g), bool)) * seen_w).sum()
                                                     / seen_w.sum() / seen - 1)), 2),
        "front_most_in_voxel_vs_seen_pct": round(float(100 * ((mean_g(front) * seen_w).sum()
                                                              / seen_w.sum() / seen - 1)), 2)}

    # 2. and 3., per bake
    out["shading"], out["coverage"] = {}, {}
    for model in ("plain", "correlated"):
        tex = bake(part, grid, kind="improved", points=24, model=model).texture
        pos = np.searchsorted(tex.voxels, vox)
        V = cam.view_dirs(tex.grid.centers(tex.voxels))
        n_all = np.bincount(pos, minlength=tex.n_voxels)
        exact = np.bincount(pos, weights=g, minlength=tex.n_voxels) / np.maximum(n_all, 1)
        w = np.bincount(pos[first], minlength=tex.n_voxels).astype(float)
        rad = tex.radiance(V, np.broadcast_to(light, V.shape).copy(),
                           np.ones((tex.n_voxels, 3)))[:, 0]
        rho = tex.density_at(V)
        shade = rad / np.maximum(rho, 1e-300) / (0.5 / np.pi)
        out["shading"][model] = {
            "remainder_share_of_area": round(float(tex.rS.sum() / tex.total_area().sum()), 3),
            "voxel_shading_vs_facets_pct": round(float(100 * ((shade * w).sum() / (exact * w).sum() - 1)), 2)}
        if model != "correlated":
            continue
        # the rays crossing each voxel: its projected area over a ray's footprint there
        dist = np.linalg.norm(tex.grid.centers(tex.voxels) - np.asarray(cam.location), axis=1)
        A = np.abs(V).sum(axis=1)
        foot = (2 * np.tan(np.radians(cam.fov_y_deg) / 2) / (cam.height * supersample) * dist) ** 2
        crossing = grid.h ** 2 * A / foot
        true = np.bincount(pos[front], minlength=tex.n_voxels).astype(float)
        depth = tex.correlation.interpolate(V) * rho / A
        model_cov = (1 - np.exp(-depth)) * crossing
        # the exact depth the model's density stands for: each hit by its face's thin-shell
        # weight (core.shells: a double layer's two layers count once together)
        weight = find_shells(part, part.face_geometry(), grid.h,
                             part.two_sided_materials(False)).weight
        true_depth = np.bincount(pos, weights=weight[tri], minlength=tex.n_voxels)
        exact_cov = (1 - np.exp(-tex.correlation.interpolate(V) * true_depth / crossing)) * crossing
        f = _footprint(part, grid, tex, V)
        foot_cov = f * (1 - np.exp(-depth / f)) * crossing
        cls = np.digitize(exact, np.quantile(exact[w > 0], [1 / 3, 2 / 3]))
        rows = {}
        for k, name in enumerate(("darkest third", "middle third", "brightest third", "all")):
            m = cls == k if k < 3 else np.ones(tex.n_voxels, bool)
            rows[name] = {"mean_g": round(float((exact * w)[m].sum() / w[m].sum()), 3),
                          "model_vs_true_pct": round(float(100 * (model_cov[m].sum() / true[m].sum() - 1)), 1),
                          "footprint_vs_true_pct": round(float(100 * (foot_cov[m].sum() / true[m].sum() - 1)), 1),
                          "mean_footprint": round(float((f * true)[m].sum() / true[m].sum()), 2),
                          # the model's depth against the exact one (each hit by its face's
                          # thin-shell weight), and its coverage with that exact depth put in:
                          # what is left is how the pieces overlap
                          "model_depth_vs_true_pct": round(float(100 * ((depth * crossing)[m].sum()
                                                                        / true_depth[m].sum() - 1)), 1),
                          "model_at_true_depth_vs_true_pct": round(float(100 * (exact_cov[m].sum()
                                                                                / true[m].sum() - 1)), 1)}
        out["coverage"] = rows
        if sharing:
            out["sharing"] = _sharing(part, scene, tex, light, (ray, vox, g, s, p, first, front),
                                      texel, supersample, v["samples"])
        if shadows:
            out["shadows"] = _shadow_factors(part, scene_d, scene, tex, light, p[first],
                                             g[first], texel, v["samples"])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--asset", default="palm")
    ap.add_argument("--materials", nargs="*", default=["Leaves", "OldLeaves"])
    ap.add_argument("--view", default="far", choices=sorted(VIEWS))
    ap.add_argument("--resolution", type=int, default=None)
    ap.add_argument("--supersample", type=int, default=16)
    ap.add_argument("--shadows", action="store_true", help="also the seen facets' shadows")
    ap.add_argument("--sharing", action="store_true",
                    help="also the seen facets' gain over their voxel's, true and the model's")
    ap.add_argument("--texel", type=float, default=0.003, help="shadow map texel, metres")
    a = ap.parse_args(argv)
    print(json.dumps(study(a.asset, a.materials, a.view, a.resolution, a.supersample,
                           a.shadows, a.texel, a.sharing), indent=1))
    return 0


if __name__ == "__main__":
    # blender --background --python bench/visibility_study.py -- ...: the arguments after "--"
    raise SystemExit(main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None))
