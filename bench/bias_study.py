"""Where the sample tree's luminance bias against Cycles comes from: controlled experiments.

    python bench/bias_study.py [--exp leafsize hotspot noshadow align] [--size 128] [--spp 64]
                               [--types improved:24] [--out DIR]

Prints one JSON object (and writes ``bias_study.json`` to ``--out``). Every condition renders
the same polygons in Cycles (bench/cycles_reference.py, diffuse only) and the baked texture
in the ray marcher (core.render), on a grid fixed to the original tree's bounds at 50^3, and
reports the mean-luminance and mean-alpha biases (bench/compare.py's metrics).

Experiments
-----------
leafsize
    Each leaf of core.samples.make_tree replaced by k^2 leaves of edge/k (same total area,
    same orientation and material as the parent), their centres the parent's k x k sub-tile
    centres in the leaf plane plus a uniform 3D jitter in a cube of side ``--jitter`` (default
    one voxel), so the crown's voxel-scale density field is kept and only the leaf size
    changes. k = 1 with the same jitter is the control (a re-realisation of the same crown).
hotspot
    The original tree with the sun behind the camera (light direction = direction toward the
    camera) and at 90 degrees from the view (from +X, and from straight above the tree).
noshadow
    Shadows off on both sides: Cycles with ``obj.visible_shadow = False`` on the polygons;
    the ray marcher with core.render.light_transmittance patched to return 1 (this script only).
align
    Camera geometry: per-row and per-column alpha profiles of Cycles vs the ray marcher on
    the tree, their sub-pixel shift (cross-correlation peak, parabolic refinement) and the
    silhouette centroids and extents.

``--tree-k K --jitter J`` runs align/noshadow/hotspot on the K-subdivided tree instead; the bake
(independent of the light) is reused across the lighting conditions of one mesh. Results are
in docs/fidelity.md#the-sample-trees-bias-where-it-comes-from.
"""
from __future__ import annotations

import argparse
import contextlib
import copy
import json
import os
import sys
import time

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

import core.render as core_render  # noqa: E402
from bench import cycles_reference as cref  # noqa: E402
from bench.compare import LUMA, bake_type, metrics, parse_type, render_texture  # noqa: E402
from core.grid import Grid  # noqa: E402
from core.mesh import Mesh  # noqa: E402
from core.samples import make_tree  # noqa: E402

SCENE = os.path.join(_ROOT, "bench", "scenes", "tree_side.json")


# -- meshes ---------------------------------------------------------------------------------

def split_tree(mesh):
    """(bark Mesh parts, leaves (n, 4, 3) corners, leaf material (n,)) of a make_tree mesh."""
    leaf_face = mesh.material > 0
    first = int(np.argmax(leaf_face))
    assert leaf_face[first:].all() and not leaf_face[:first].any(), "bark first, then leaves"
    n_leaves = (len(mesh.faces) - first) // 2
    first_v = int(mesh.faces[first].min())
    corners = mesh.vertices[first_v:].reshape(n_leaves, 4, 3)
    mat = mesh.material[first::2]
    return first, first_v, corners, mat


def subdivide_leaves(mesh, k: int, jitter: float, seed: int = 1, bounds=None):
    """``mesh`` (make_tree) with each leaf replaced by k^2 leaves of edge/k (see module doc)."""
    first, first_v, c, mat = split_tree(mesh)
    centre = c.mean(axis=1)
    ha = 0.5 * (c[:, 1] - c[:, 0])  # half edge along a
    hb = 0.5 * (c[:, 3] - c[:, 0])  # half edge along b
    # sub-tile centres in (-1, 1) leaf coordinates
    g = (2.0 * np.arange(k) + 1.0) / k - 1.0
    ga, gb = np.meshgrid(g, g, indexing="ij")
    ga, gb = ga.ravel(), gb.ravel()  # (k^2,)
    cc = centre[:, None, :] + ga[None, :, None] * ha[:, None, :] + gb[None, :, None] * hb[:, None, :]
    rng = np.random.default_rng(seed)
    if jitter > 0:
        cc = cc + rng.uniform(-0.5, 0.5, cc.shape) * jitter
    sa, sb = ha / k, hb / k
    if bounds is not None:  # keep every child inside the original box (fixed grid)
        reach = (np.abs(sa) + np.abs(sb))[:, None, :]
        lo, hi = (np.asarray(b, float) for b in bounds)
        cc = np.clip(cc, lo + reach, hi - reach)
    sa, sb = sa[:, None, :], sb[:, None, :]
    quads = np.stack([cc - sa - sb, cc + sa - sb, cc + sa + sb, cc - sa + sb], axis=2)
    quads = quads.reshape(-1, 4, 3)
    m = np.repeat(mat, k * k)
    nl = len(quads)
    verts = np.concatenate([mesh.vertices[:first_v], quads.reshape(-1, 3)])
    q = first_v + np.arange(4 * nl).reshape(-1, 4)
    tris = np.stack([q[:, [0, 1, 2]], q[:, [0, 2, 3]]], axis=1).reshape(-1, 3)
    faces = np.concatenate([mesh.faces[:first], tris])
    material = np.concatenate([mesh.material[:first], np.repeat(m, 2)])
    return Mesh(verts, faces, material, None, list(mesh.materials))


# -- one condition --------------------------------------------------------------------------

@contextlib.contextmanager
def shadows_off():
    """Cycles polygons cast no shadows; the ray marcher's light transmittance is 1."""
    bm = cref._blender_mesh_module()
    orig_obj = bm.mesh_to_object
    orig_T = core_render.light_transmittance

    def obj_no_shadow(*a, **kw):
        obj = orig_obj(*a, **kw)
        obj.visible_shadow = False
        return obj

    def T_one(texture, light, gamma=1.0, frame=None):
        return np.ones(texture.n_voxels)

    bm.mesh_to_object = obj_no_shadow
    core_render.light_transmittance = T_one
    try:
        yield
    finally:
        bm.mesh_to_object = orig_obj
        core_render.light_transmittance = orig_T


_BAKED = {}


def run_condition(mesh_d, scene, grid, types, spp, keep_images=False):
    t0 = time.perf_counter()
    ref = cref.render_polygons(mesh_d, scene, spp=spp, seed=0)
    t1 = time.perf_counter()
    out = {"cycles_seconds": round(t1 - t0, 2),
           "cycles_mean_luminance": float((ref[..., :3] @ LUMA).mean()),
           "cycles_mean_alpha": float(ref[..., 3].mean()), "types": {}}
    images = {"polygons": ref}
    for t in types:
        kind, pts = parse_type(t)
        b0 = time.perf_counter()
        key = (id(mesh_d), t)
        if key not in _BAKED:  # the bake does not depend on the light: one per mesh and type
            _BAKED.clear()
            _BAKED[key] = bake_type(mesh_d, kind, pts, None, grid=grid)
        baked = _BAKED[key]
        b1 = time.perf_counter()
        img = render_texture(baked.texture, scene)
        m = metrics(ref, img)
        out["types"][t] = {"lum_bias_pct": round(m["full"]["luminance_bias_pct"], 2),
                           "alpha_bias_pct": round(m["full"]["alpha_bias_pct"], 2),
                           "rgb_rmse": round(m["full"]["rgb_rmse"], 5),
                           "alpha_rmse": round(m["full"]["alpha_rmse"], 4),
                           "mean_luminance": m["mean_luminance"],
                           "bake_seconds": round(b1 - b0, 1)}
        images[t] = img
        del baked
    if keep_images:
        out["_images"] = images
    return out


def scene_with(base, size, sun=None):
    s = copy.deepcopy(base)
    s["camera"]["resolution"] = [size, size]
    if sun is not None:
        s["lights"][0]["direction"] = [float(v) for v in sun]
    return s


def toward_camera(scene):
    cam = scene["camera"]
    d = np.asarray(cam["location"], float) - np.asarray(cam["look_at"], float)
    return d / np.linalg.norm(d)


# -- alignment ------------------------------------------------------------------------------

def _shift(a, b):
    """Sub-pixel shift s such that b(x) ~ a(x - s) (cross-correlation peak, parabola fit)."""
    a = a - a.mean()
    b = b - b.mean()
    n = len(a)
    cc = np.correlate(b, a, mode="full")  # lag = index - (n - 1)
    i = int(np.argmax(cc))
    d = 0.0
    if 0 < i < len(cc) - 1:
        y0, y1, y2 = cc[i - 1], cc[i], cc[i + 1]
        den = y0 - 2 * y1 + y2
        d = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    return float(i - (n - 1) + d)


def _extent(p, frac=0.1):
    """Sub-pixel first/last crossing of ``frac * max`` of a profile (10%: the trunk peak
    would put 50% inside the crown's sloping sides)."""
    thr = frac * p.max()
    idx = np.flatnonzero(p >= thr)
    lo, hi = idx[0], idx[-1]

    def cross(i0, i1):
        v0, v1 = p[i0], p[i1]
        return i0 + (thr - v0) / (v1 - v0) * (i1 - i0) if v1 != v0 else float(i0)

    left = cross(lo - 1, lo) if lo > 0 else 0.0
    right = cross(hi, hi + 1) if hi + 1 < len(p) else float(len(p) - 1)
    return float(left), float(right)


def alignment(ref, img):
    ar, ai = ref[..., 3].astype(np.float64), img[..., 3].astype(np.float64)
    H, W = ar.shape
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    out = {}
    for tag, a in (("cycles", ar), ("marcher", ai)):
        s = a.sum()
        out[f"{tag}_centroid_xy"] = [round(float((a * xx).sum() / s), 3),
                                     round(float((a * yy).sum() / s), 3)]
        out[f"{tag}_col_extent_10pct"] = [round(v, 2) for v in _extent(a.mean(axis=0))]
        out[f"{tag}_row_extent_10pct"] = [round(v, 2) for v in _extent(a.mean(axis=1))]
    out["shift_x_px"] = round(_shift(ar.mean(axis=0), ai.mean(axis=0)), 3)
    out["shift_y_px"] = round(_shift(ar.mean(axis=1), ai.mean(axis=1)), 3)
    # silhouette (alpha > 0.5) agreement
    mr, mi = ar > 0.5, ai > 0.5
    out["silhouette_iou"] = round(float((mr & mi).sum() / max((mr | mi).sum(), 1)), 4)
    # shift that maximises the 2-D alpha correlation, integer search +-3 px
    best = None
    for dy in range(-3, 4):
        for dx in range(-3, 4):
            sh = np.roll(np.roll(ai, dy, axis=0), dx, axis=1)
            e = float(np.mean((sh - ar)[4:-4, 4:-4] ** 2))
            if best is None or e < best[0]:
                best = (e, dx, dy)
    out["best_integer_roll_dx_dy"] = [best[1], best[2]]
    out["alpha_rmse_at_best_roll"] = round(best[0] ** 0.5, 4)
    out["alpha_rmse_unshifted"] = round(float(np.mean((ai - ar)[4:-4, 4:-4] ** 2)) ** 0.5, 4)
    out["col_profile_max_abs_diff"] = round(float(np.abs(ar.mean(0) - ai.mean(0)).max()), 4)
    out["row_profile_max_abs_diff"] = round(float(np.abs(ar.mean(1) - ai.mean(1)).max()), 4)
    return out


# -- main -----------------------------------------------------------------------------------

def main(argv=None):
    p = argparse.ArgumentParser(prog="bench/bias_study.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--exp", nargs="+", default=["align", "noshadow", "hotspot", "leafsize"])
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--spp", type=int, default=64)
    p.add_argument("--types", nargs="+", default=["improved:24"])
    p.add_argument("--ks", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--jitter", type=float, default=None, help="jitter cube side, m (default 1 voxel)")
    p.add_argument("--resolution", type=int, default=50)
    p.add_argument("--tree-k", type=int, default=None,
                   help="align/noshadow/hotspot on the k-subdivided tree (with --jitter)")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    with open(SCENE) as f:
        base = json.load(f)
    tree = make_tree()
    tree_d = cref.diffuse_only(tree)
    bounds = tree.bounds()
    grid = Grid.from_bounds(*bounds, a.resolution)
    jitter = grid.h if a.jitter is None else a.jitter
    res = {"scene": os.path.relpath(SCENE, _ROOT), "image": a.size, "spp": a.spp,
           "voxel_m": grid.h, "grid_dims": list(grid.dims), "types": a.types}
    if a.tree_k:
        tree_d = cref.diffuse_only(subdivide_leaves(tree, a.tree_k, jitter, bounds=bounds))
        res["tree_k"] = a.tree_k
        res["tree_jitter_m"] = jitter
    scene0 = scene_with(base, a.size)
    v_cam = toward_camera(scene0)

    def log(name, r):
        r = {k: v for k, v in r.items() if k != "_images"}
        print(f"# {name}: {json.dumps(r)}", file=sys.stderr, flush=True)

    if "align" in a.exp or "noshadow" in a.exp:
        r = run_condition(tree_d, scene0, grid, a.types, a.spp, keep_images=True)
        imgs = r.pop("_images")
        r["alignment"] = {t: alignment(imgs["polygons"], imgs[t]) for t in a.types}
        res["baseline"] = r
        log("baseline", r)
        if a.out:
            os.makedirs(a.out, exist_ok=True)
            for k, v in imgs.items():
                np.save(os.path.join(a.out, "baseline_" + k.replace(":", "_") + ".npy"), v)
    if "noshadow" in a.exp:
        res["noshadow"] = {}
        for tag, sun in (("default_sun", None), ("sun_90deg_x", (1.0, 0.0, 0.0))):
            with shadows_off():
                r = run_condition(tree_d, scene_with(base, a.size, sun), grid, a.types, a.spp)
            res["noshadow"][tag] = r
            log(f"noshadow {tag}", r)
    if "hotspot" in a.exp:
        res["hotspot"] = {}
        conds = (("sun_behind_camera", v_cam), ("sun_90deg_x", (1.0, 0.0, 0.0)),
                 ("sun_90deg_top", np.cross(np.cross(v_cam, [0, 0, 1.0]), v_cam)))
        for tag, sun in conds:
            sun = np.asarray(sun, float)
            sun /= np.linalg.norm(sun)
            r = run_condition(tree_d, scene_with(base, a.size, sun), grid, a.types, a.spp)
            r["sun_direction"] = [round(float(v), 4) for v in sun]
            r["angle_to_view_deg"] = round(float(np.degrees(np.arccos(np.clip(sun @ v_cam, -1, 1)))), 1)
            res["hotspot"][tag] = r
            log(f"hotspot {tag}", r)
    if "leafsize" in a.exp:
        res["leafsize"] = {"jitter_m": jitter}
        for k in a.ks:
            m = subdivide_leaves(tree, k, jitter, bounds=bounds)
            r = run_condition(cref.diffuse_only(m), scene0, grid, a.types, a.spp)
            r["k"] = k
            r["leaf_edge_cm"] = [round(7.5 / k, 3), round(4.5 / k, 3)]
            r["triangles"] = int(m.n_faces)
            r["leaf_area_m2"] = round(float(m.face_areas()[m.material > 0].sum()), 3)
            res["leafsize"][f"k{k}"] = r
            log(f"leafsize k={k}", r)
            del m
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(a.out, "bias_study.json"), "w") as f:
            json.dump(res, f, indent=2)
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
