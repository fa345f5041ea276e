"""Real foliage against Cycles: every shared real asset and the sample tree, near and far.

    .venv/bin/python bench/fidelity_real.py [--assets bush palm ...] [--views near far]
        [--types improved:24 basic:24 isotropic] [--spp 64] [--quick] [--out DIR]
        [--sweep-asset bush] [--sweep 32 256] [--sheets] [--hotspot auto]
        [--bake-opt KEY=VALUE ...] [--render-opt KEY=VALUE ...] [--plain] [--in-memory] [--json]

Assets: the folders of ``../shared/data/real`` (OBJ + MTL as shipped, centimetres, +Y up:
read with scale 0.01 and y_up) and ``tree`` (core.samples' sample tree). Views (camera framed
from the asset's bounding box, looking from -Y slightly above, one sun from the upper
front-left, black world):

* near: the asset fills the frame (5 % margin), textures at 128^3, image 256^2, the ray
  marcher at 4 jittered samples a pixel;
* far: the same camera 3x as far, textures at 50^3, image 96^2, 16 samples a pixel (a voxel
  spans about a pixel there: one ray through each pixel centre aliases against the grid, by
  +10 points of coverage on the palm; Cycles' pixels are box-filtered; ``--render-opt
  samples=1`` for the old figures).

Each texture type is baked from the mesh with ks = 0 (Cycles renders Diffuse BSDFs,
``cycles_reference.diffuse_only``), written to disk and read back as a user's render reads it
(the sidecar rounds areas, colours and correlation codes; ``--in-memory`` renders the bake's
own arrays instead), and rendered by the ray marcher; rows give the luminance
bias and coverage (mean alpha) bias in % of Cycles' mean, alpha and RGB RMSE on 4x
box-downsampled images, bake and render seconds. The sweep adds the near view of one asset
at 32^3 and 256^3 (``--sweep-types``, improved:24 by default).

Cycles references dominate the time, so they are cached in ``OUT/cycles/`` (or ``--cache``;
comparing options, point several runs at one cache) under a key made
of the asset, view, spp, image size and a hash of everything that changes the picture (the
scene, the mesh and its materials, and bench/cycles_reference.py's source). Seconds are
wall-clock on whatever machine runs this (the speed figures of record come from bench/bake.py
and bench/render.py); the ray marcher's seconds are also given as a ratio to the Cycles
render of the same image when that was measured in this run.

Pass-through: ``--sheets`` / ``--hotspot`` as in bench/compare.py; ``--bake-opt k=v`` goes to
core.bake.bake (a BakeSettings field), ``--render-opt k=v`` to core.render.render (values are
Python literals: 1, 0.5, True, 'auto'); ``--plain`` bakes with the method's plain model
(``BakeSettings(model='plain')``). Writes ``OUT/fidelity_real.json``
and one ``OUT/<asset>_<view>.png`` (Cycles | each type); prints a markdown table (``--json``:
the JSON document instead).
"""
from __future__ import annotations

import argparse
import ast
import hashlib
import inspect
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from bench.compare import LUMA, downsample, parse_type, write_side_by_side  # noqa: E402

REAL = os.path.join(os.path.dirname(ROOT), "shared", "data", "real")
REAL_ASSETS = ("bush", "decorativePlant", "littlePlant", "palm", "spider_plant")
ASSETS = REAL_ASSETS + ("tree",)
TYPES = ("improved:24", "basic:24", "isotropic")
#: view -> texture resolution (voxels along the longest axis), image side, distance factor
#: and the ray marcher's samples a pixel (stratified jitter: a box filter, as Cycles' pixels):
#: one ray through each pixel centre aliases against the voxel grid where a voxel spans about
#: a pixel (the far view: palm +18 % coverage with 1 sample, +8 % with 16)
VIEWS = {"near": {"resolution": 128, "size": 256, "distance": 1.0, "samples": 4},
         "far": {"resolution": 50, "size": 96, "distance": 3.0, "samples": 16}}
QUICK_VIEWS = {"near": {"resolution": 24, "size": 48, "distance": 1.0, "samples": 4},
               "far": {"resolution": 12, "size": 24, "distance": 3.0, "samples": 16}}
FOV_Y_DEG = 35.0
VIEW_DIR = np.array([0.0, -1.0, 0.25]) / np.linalg.norm([0.0, -1.0, 0.25])
SUN = {"type": "sun", "direction": [-0.4, -0.6, 0.7], "strength": 3.0, "color": [1, 1, 1]}
#: the frame's margin around the projected bounding box
MARGIN = 1.05


# -- inputs -------------------------------------------------------------------------------

def load_asset(name: str, real_dir: str = REAL):
    from core.cli import read_mesh

    if name == "tree":
        return read_mesh("sample:tree")
    path = os.path.join(real_dir, name, f"{name}.obj")
    if not os.path.isfile(path):
        raise SystemExit(f"fidelity_real: no asset {name!r} ({path} is missing)")
    return read_mesh(path, scale=0.01, y_up=True)


def framed_scene(mesh, size: int, distance: float = 1.0) -> dict:
    """A perspective camera looking along -VIEW_DIR at the bounding box's centre, at the
    nearest distance where every vertex of the mesh projects inside the frame (times
    ``MARGIN``), then ``distance`` times as far; the sun and a black world."""
    lo, hi = (np.asarray(b, float) for b in mesh.bounds())
    c = (lo + hi) / 2
    up = np.array([0.0, 0.0, 1.0])
    f = -VIEW_DIR
    x = np.cross(f, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    p = mesh.vertices[np.unique(mesh.faces)] - c
    t = np.tan(np.radians(FOV_Y_DEG) / 2) / MARGIN
    # a point at lateral offset s and depth offset z toward the camera fits when s / (d - z) <= t
    toward = p @ VIEW_DIR
    d_fit = np.max(np.maximum(np.abs(p @ x), np.abs(p @ y)) / t + toward)
    dist = float(d_fit) * distance
    return {"camera": {"type": "perspective", "location": (c + dist * VIEW_DIR).tolist(),
                       "look_at": c.tolist(), "up": up.tolist(), "fov_y_deg": FOV_Y_DEG,
                       "resolution": [size, size]},
            "lights": [dict(SUN)], "world": [0, 0, 0]}


def _literal(text: str):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def parse_options(pairs, fn, what: str) -> dict:
    """``['k=v', ...]`` -> {k: literal(v)}, each k checked against ``fn``'s keywords."""
    names = inspect.signature(fn).parameters
    out = {}
    for pair in pairs or ():
        key, sep, value = pair.partition("=")
        if not sep:
            raise SystemExit(f"fidelity_real: {what} option {pair!r} is not KEY=VALUE")
        out[key] = _literal(value)
    accepts_any = any(p.kind is p.VAR_KEYWORD for p in names.values())
    if not accepts_any:
        bad = [k for k in out if k not in names]
        if bad:
            raise SystemExit(f"fidelity_real: {what} has no option {', '.join(bad)}")
    return out


# -- Cycles, cached -----------------------------------------------------------------------

def _mesh_digest(mesh) -> str:
    h = hashlib.sha256()
    for a in (mesh.vertices, mesh.faces, mesh.material, mesh.uvs):
        if a is not None:
            h.update(np.ascontiguousarray(a).tobytes())
    for m in mesh.materials:
        h.update(repr((m.name, tuple(map(float, m.kd)), float(m.ks), float(m.n), bool(m.two_sided),
                       None if m.kd_back is None else tuple(map(float, m.kd_back)))).encode())
        if m.image is not None:
            h.update(np.ascontiguousarray(m.image).tobytes())
    return h.hexdigest()


def cycles_key(asset: str, view: str, spp: int, scene: dict, mesh) -> str:
    with open(os.path.join(ROOT, "bench", "cycles_reference.py"), "rb") as f:
        source = f.read()
    h = hashlib.sha256(json.dumps(scene, sort_keys=True).encode())
    h.update(_mesh_digest(mesh).encode())
    h.update(source)
    W, H = scene["camera"]["resolution"]
    return f"{asset}_{view}_{W}x{H}_{spp}spp_{h.hexdigest()[:12]}"


def cycles_image(asset, view, mesh_d, scene, spp, cache_dir, log):
    """(image, seconds, cached): the Cycles reference from the cache, else rendered and stored
    (written to a temp file and renamed, so an interrupted run never leaves half a file)."""
    from bench.cycles_reference import render_polygons

    key = cycles_key(asset, view, spp, scene, mesh_d)
    path = os.path.join(cache_dir, key + ".npz")
    if os.path.isfile(path):
        with np.load(path) as z:
            return z["image"], float(z["seconds"]), True
    log(f"  Cycles {asset} {view} ({spp} spp) ...")
    stats = {}
    img = render_polygons(mesh_d, scene, spp=spp, stats=stats)
    os.makedirs(cache_dir, exist_ok=True)
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, image=img, seconds=stats["seconds"])
    os.replace(tmp, path)
    return img, float(stats["seconds"]), False


# -- one row ------------------------------------------------------------------------------

def row_metrics(ref, img) -> dict:
    """Biases in % of Cycles' means (full image) and RMSEs on 4x box-downsampled images."""
    lr, li = ref[..., :3] @ LUMA, img[..., :3] @ LUMA
    a, b = downsample(ref), downsample(img)
    return {"luminance_bias_pct": float(100.0 * (li.mean() / max(lr.mean(), 1e-12) - 1.0)),
            "coverage_bias_pct": float(100.0 * (img[..., 3].mean() / max(ref[..., 3].mean(), 1e-12) - 1.0)),
            "alpha_rmse_down4": float(np.sqrt(np.mean((b[..., 3] - a[..., 3]) ** 2))),
            "rgb_rmse_down4": float(np.sqrt(np.mean((b[..., :3] - a[..., :3]) ** 2)))}


def bake_and_render(mesh_d, scene, type_str, resolution, bake_opts, render_opts, stored=True):
    """Bake, then render what a user renders: the texture written to disk and read back
    (``stored``; the sidecar rounds areas, colours and correlation codes), or the bake's own
    arrays in memory (``stored=False``)."""
    import tempfile

    from core import store
    from core.bake import bake
    from core.grid import Grid
    from core.render import render
    from core.scene import load_scene

    kind, points = parse_type(type_str)
    lo, hi = mesh_d.bounds()
    grid = Grid.from_bounds(lo, hi, resolution)
    t0 = time.perf_counter()
    baked = bake(mesh_d, grid, kind=kind, points=points, **bake_opts)
    t1 = time.perf_counter()
    texture, t_render = baked.texture, t1
    if stored:
        with tempfile.TemporaryDirectory(prefix="fidelity_real_") as tmp:
            prefix = os.path.join(tmp, "texture")
            store.save(prefix, texture)
            texture = store.load(prefix)
        t_render = time.perf_counter()  # the seconds leave the round trip out
    opts = dict(render_opts)
    if opts.get("hotspot") == "auto":
        opts["hotspot"] = mesh_d.facet_size()
    img = np.asarray(render(texture, load_scene(scene), **opts), dtype=np.float32)
    t2 = time.perf_counter()
    return img, t1 - t0, t2 - t_render, baked.stats


def run(assets=ASSETS, views=("near", "far"), types=TYPES, spp=64, quick=False, out_dir=None,
        sweep_asset="bush", sweep=(32, 256), sweep_types=("improved:24",), bake_opts=None,
        render_opts=None, real_dir=REAL, log=print, cache_dir=None, stored=True) -> dict:
    from bench.cycles_reference import diffuse_only

    out_dir = out_dir or os.path.join(ROOT, "out", "fidelity_real")
    cache_dir = cache_dir or os.path.join(out_dir, "cycles")
    table = QUICK_VIEWS if quick else VIEWS
    bake_opts, render_opts = dict(bake_opts or {}), dict(render_opts or {})
    doc = {"bench": "fidelity_real", "quick": quick, "spp": spp, "stored": stored,
           "bake_options": bake_opts,
           "render_options": render_opts, "views": {v: table[v] for v in views}, "rows": []}
    if quick:
        sweep = tuple(max(4, r // 8) for r in sweep)
    os.makedirs(out_dir, exist_ok=True)
    jobs = [(a, v, table[v]["resolution"], types) for a in assets for v in views]
    if sweep and sweep_asset:
        jobs += [(sweep_asset, "near", r, tuple(sweep_types)) for r in sweep]
    meshes, refs = {}, {}
    for asset, view, resolution, job_types in jobs:
        if asset not in meshes:
            log(f"{asset}: loading")
            meshes = {asset: diffuse_only(load_asset(asset, real_dir))}  # one mesh in memory
        mesh_d = meshes[asset]
        scene = framed_scene(mesh_d, table[view]["size"], table[view]["distance"])
        if (asset, view) not in refs:
            refs = {k: r for k, r in refs.items() if k[0] == asset}
            refs[asset, view] = cycles_image(asset, view, mesh_d, scene, spp, cache_dir, log)
        ref, cycles_s, cached = refs[asset, view]
        panels, labels = [ref], [f"Cycles {asset} {view}"]
        for t in job_types:
            log(f"  {asset} {view} {t} at {resolution}^3")
            img, bake_s, render_s, stats = bake_and_render(
                mesh_d, scene, t, resolution, bake_opts,
                dict({"samples": table[view]["samples"]}, **render_opts), stored)
            row = {"asset": asset, "view": view, "type": t, "resolution": resolution,
                   "image": table[view]["size"], "faces": int(mesh_d.n_faces),
                   "samples": int(render_opts.get("samples", table[view]["samples"])),
                   **row_metrics(ref, img), "bake_seconds": round(bake_s, 3),
                   "render_seconds": round(render_s, 3), "cycles_seconds": round(cycles_s, 3),
                   "cycles_cached": cached,
                   "twin_faces": int(stats.get("twin_faces", 0))}
            for k in ("double_layer_faces", "double_layer_area"):
                if k in stats:
                    row[k] = stats[k]
            if not cached:
                row["render_over_cycles"] = round(render_s / max(cycles_s, 1e-9), 4)
            doc["rows"].append(row)
            panels.append(img)
            labels.append(f"{t} {resolution}^3")
        if job_types:
            write_side_by_side(os.path.join(out_dir, f"{asset}_{view}_{resolution}.png"),
                               panels, labels)
    with open(os.path.join(out_dir, "fidelity_real.json.tmp"), "w") as f:
        json.dump(doc, f, indent=1)
    os.replace(os.path.join(out_dir, "fidelity_real.json.tmp"),
               os.path.join(out_dir, "fidelity_real.json"))
    return doc


def markdown(doc) -> str:
    head = ("| asset | view | type | res | lum. bias % | cov. bias % | alpha RMSE | RGB RMSE "
            "| bake s | render s |")
    lines = [head, "|" + "---|" * 10]
    for r in doc["rows"]:
        lines.append(f"| {r['asset']} | {r['view']} | {r['type']} | {r['resolution']} "
                     f"| {r['luminance_bias_pct']:+.1f} | {r['coverage_bias_pct']:+.1f} "
                     f"| {r['alpha_rmse_down4']:.4f} | {r['rgb_rmse_down4']:.4f} "
                     f"| {r['bake_seconds']:.2f} | {r['render_seconds']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    from core.bake import BakeSettings
    from core.render import render

    p = argparse.ArgumentParser(prog="bench/fidelity_real.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--assets", nargs="+", default=list(ASSETS), choices=list(ASSETS))
    p.add_argument("--views", nargs="+", default=list(VIEWS), choices=list(VIEWS))
    p.add_argument("--types", nargs="+", default=list(TYPES))
    p.add_argument("--spp", type=int, default=64, help="Cycles samples per pixel (default 64)")
    p.add_argument("--quick", action="store_true", help="tiny grids and images (a smoke run)")
    p.add_argument("--sweep-asset", default="bush", choices=list(ASSETS),
                   help="the asset whose near view is also baked at --sweep resolutions")
    p.add_argument("--sweep", type=int, nargs="*", default=[32, 256],
                   help="extra resolutions of the sweep (none: no sweep)")
    p.add_argument("--sweep-types", nargs="+", default=["improved:24"])
    p.add_argument("--sheets", action="store_true", help="bake with the sheet share per voxel")
    p.add_argument("--hotspot", default=None, help="facet size or 'auto' (the renderer's correction)")
    p.add_argument("--plain", action="store_true",
                   help="bake with the method's plain model (--model plain) instead of the default")
    p.add_argument("--bake-opt", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--render-opt", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--real", default=REAL, help="folder of the real assets")
    p.add_argument("--out", default=None, help="output folder (default out/fidelity_real)")
    p.add_argument("--cache", default=None,
                   help="folder of the cached Cycles references (default OUT/cycles)")
    p.add_argument("--json", action="store_true", help="print the JSON document, not the table")
    p.add_argument("--in-memory", action="store_true",
                   help="render the bake's arrays, not the texture written and read back")
    a = p.parse_args(argv)
    for t in a.types + a.sweep_types:
        if parse_type(t)[0] not in ("improved", "basic", "isotropic"):
            raise SystemExit(f"fidelity_real: unknown type {t!r}")
    bake_opts = parse_options(a.bake_opt, BakeSettings, "bake")
    render_opts = parse_options(a.render_opt, render, "render")
    if a.sheets:
        bake_opts["sheets"] = True
    if a.hotspot is not None:
        render_opts["hotspot"] = a.hotspot if a.hotspot == "auto" else float(a.hotspot)
    if a.plain:  # the method's model: baked without the per-voxel correlation data
        bake_opts["model"] = "plain"
    log = (lambda s: print(s, file=sys.stderr, flush=True))
    doc = run(a.assets, a.views, a.types, a.spp, a.quick, a.out, a.sweep_asset,
              tuple(a.sweep), tuple(a.sweep_types), bake_opts, render_opts, a.real, log, a.cache,
              not a.in_memory)
    print(json.dumps(doc, indent=1) if a.json else markdown(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
