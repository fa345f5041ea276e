"""The default model's correlation data (core.correlation): its cost, and its bias term by term.

For the sample tree (100k quads) and every real asset in ``../shared/data/real`` (cm, Y-up),
at 50^3 and 128^3, improved:24 is baked with ``model="correlated"`` (the default) and with
``model="plain"`` (the method's model: no correlation data), alternately in this process
(medians of ``runs`` each), and both are saved: the ratios correlated / plain of bake seconds
and of the stored pair's bytes (.vdb + .a3t) (budget: both <= 1.25), and of the render
time (256^2, bench/compare.py's default framing, one sun; not budgeted); ``cpu_ratio``: the
same of the process's CPU seconds (both threads; under load less moved than the wall time).

    .venv/bin/python bench/correlation.py [--quick] [--runs N]
    .venv/bin/python bench/correlation.py --terms [--spp 32] [--assets tree bush ...]
        [--cache DIR] [--no-clouds]

``--quick``: the tree only (10k quads), 32^3 and 50^3, one run.

``--terms``: luminance and coverage bias (%) against Cycles of improved:24 with the model's
terms added one at a time (core.render.CORRELATION_TERMS): none (= the plain model), "eye"
(omega on the eye side), + "light" (omega on light paths, the own facets' front-most share),
+ "hotspot" (the shared eye/light depth of finite sheets), + "continuity" (a main sheet
continuing across voxels: its chances add along an eye ray, and light paths drop it near
the voxel, core.render._sheet_run), + "position" (a voxel's seen facets lit where they lie
across it, core.render.light_depth_gradient), + "extent" (a voxel's coverage where its
pieces lie, core.subvoxel) -- on the flake clouds (random and
horizontal, flake/voxel 0.1 and 0.33, top and side; horizontal "side" is 30 deg above the
horizon, edge-on flakes being invisible) and on bench/fidelity_real.py's near and far views
(its cached Cycles references; ``--cache`` points at a folder of them, as
bench/fidelity_real.py's). Each entry is [luminance bias %, coverage bias %, luminance bias at
fixed coverage %]: the last is the bias of the mean luminance per unit mean alpha, so the
coverage term and the shading term (lighting and shadowing of what is seen) read apart.
"""
from __future__ import annotations

import os
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import statistics  # noqa: E402

from core import store  # noqa: E402
from core.bake import bake  # noqa: E402
from core.grid import Grid  # noqa: E402
from core.samples import make_tree  # noqa: E402

ASSETS = os.path.join(os.path.dirname(ROOT), "shared", "data", "real")
BUDGET = 1.25


def meshes(quick):
    yield "sample tree", make_tree(seed=0, polygons=10_000 if quick else 100_000)
    if quick:
        return
    from core.cli import read_mesh

    for name in sorted(os.listdir(ASSETS)):
        obj = os.path.join(ASSETS, name, f"{name}.obj")
        if os.path.exists(obj):
            yield name, read_mesh(obj, scale=0.01, y_up=True)


def measure(mesh, res, runs):
    grid = Grid.from_bounds(*mesh.bounds(), res)
    times = {"plain": [], "correlated": []}
    cpu = {"plain": [], "correlated": []}  # (CPU seconds of this process: less moved by load)
    results = {}
    for _ in range(runs):  # alternate, so load changes hit both alike
        for model in times:
            t0, c0 = time.perf_counter(), time.process_time()
            results[model] = bake(mesh, grid, kind="improved", points=24, model=model)
            times[model].append(time.perf_counter() - t0)
            cpu[model].append(time.process_time() - c0)
    out = {"active_voxels": results["plain"].texture.n_voxels}
    with tempfile.TemporaryDirectory() as d:
        for model, r in results.items():
            sizes = store.save(os.path.join(d, model), r.texture)
            out[f"{model}_bytes"] = int(sum(sizes.values()))
            out[f"{model}_seconds"] = round(statistics.median(times[model]), 4)
    from bench.compare import default_scene
    from core.render import render

    scene = default_scene(mesh, size=(256, 256))
    rt = {"plain": [], "correlated": []}
    for _ in range(runs):
        for model in rt:
            t0 = time.perf_counter()
            render(results[model].texture, scene)
            rt[model].append(time.perf_counter() - t0)
    out["render_ratio"] = round(statistics.median(rt["correlated"]) / statistics.median(rt["plain"]), 3)
    out["time_ratio"] = round(out["correlated_seconds"] / out["plain_seconds"], 3)
    out["cpu_ratio"] = round(statistics.median(cpu["correlated"]) / statistics.median(cpu["plain"]), 3)
    out["bytes_ratio"] = round(out["correlated_bytes"] / out["plain_bytes"], 3)
    out["within_budget"] = out["time_ratio"] <= BUDGET and out["bytes_ratio"] <= BUDGET
    return out


def run(quick: bool = False, runs: int | None = None) -> dict:
    runs = runs or (1 if quick else 3)
    out = {"bench": "correlation", "quick": quick, "budget": BUDGET, "type": "improved:24",
           "cases": {}}
    for name, mesh in meshes(quick):
        for res in ((32, 50) if quick else (50, 128)):
            out["cases"][f"{name} {res}^3"] = measure(mesh, res, runs)
    return out


TERM_SETS = {"plain": (), "eye": ("eye",), "eye+light": ("eye", "light"),
             "eye+light+hotspot": ("eye", "light", "hotspot"),
             "eye+light+hotspot+continuity": ("eye", "light", "hotspot", "continuity"),
             "eye+light+hotspot+continuity+position": ("eye", "light", "hotspot", "continuity",
                                                       "position"),
             "eye+light+hotspot+continuity+position+extent": ("eye", "light", "hotspot",
                                                              "continuity", "position",
                                                              "extent")}
SUN = {"type": "sun", "direction": [0.3, -0.5, 0.8], "strength": 3.0, "color": [1, 1, 1]}
#: cloud -> (flakes, edge m, voxels along the 1 m box): flake/voxel 0.1 and 0.33
CLOUDS = {"random 0.1": (40000, 0.005, 20), "random 0.33": (32000, 0.01, 32),
          "horizontal 0.1": (10000, 0.01, 10), "horizontal 0.33": (8000, 0.02, 16)}


def _cloud_scene(orientation, view, size):
    import numpy as np

    v = np.array((0, 0, 1) if view == "top" else (0, -1, 0) if orientation == "random"
                 else (0, -np.cos(np.radians(30)), np.sin(np.radians(30))), float)
    up = [0, 1, 0] if abs(v[2]) > 0.99 else [0, 0, 1]
    cam = {"type": "orthographic", "location": (3.0 * v).tolist(), "look_at": [0, 0, 0],
           "up": up, "ortho_scale": 1.1 if view == "top" or orientation == "random" else 1.45,
           "resolution": [size, size]}
    return {"camera": cam, "lights": [SUN], "world": [0, 0, 0]}


def _with_terms(terms, fn):
    import core.render as R

    saved = R.CORRELATION_TERMS
    R.CORRELATION_TERMS = tuple(terms)
    try:
        return fn()
    finally:
        R.CORRELATION_TERMS = saved


def term_clouds(spp, size=96):
    from bench.compare import metrics, render_texture
    from bench.cycles_reference import diffuse_only, render_polygons
    from core.samples import make_flakes

    out = {}
    for cloud, (n, edge, res) in CLOUDS.items():
        orientation = cloud.split()[0]
        mesh = diffuse_only(make_flakes(n, orientation, seed=1, edge=edge))
        tex = bake(mesh, Grid.from_bounds(*mesh.bounds(), res)).texture
        for view in ("top", "side"):
            scene = _cloud_scene(orientation, view, size)
            ref = render_polygons(mesh, scene, spp=spp, seed=3)
            row = {}
            for name, terms in TERM_SETS.items():
                m = _with_terms(terms, lambda: metrics(ref, render_texture(tex, scene)))["full"]
                row[name] = _terms_row(m["luminance_bias_pct"], m["alpha_bias_pct"])
            out[f"{cloud} {view}"] = row
    return out


def _terms_row(lum_pct, cov_pct):
    """[luminance, coverage, luminance per unit coverage] biases in %."""
    per = 100.0 * ((1.0 + lum_pct / 100.0) / max(1.0 + cov_pct / 100.0, 1e-9) - 1.0)
    return [round(lum_pct, 2), round(cov_pct, 2), round(per, 2)]


def term_assets(assets, spp, out_dir, cache_dir=None):
    from bench import fidelity_real

    out = {}
    for name, terms in TERM_SETS.items():
        doc = _with_terms(terms, lambda: fidelity_real.run(
            assets, types=("improved:24",), spp=spp, out_dir=out_dir, sweep=(),
            log=lambda *a: print(*a, file=sys.stderr), cache_dir=cache_dir))
        for r in doc["rows"]:
            key = f"{r['asset']} {r['view']} {r['resolution']}^3"
            out.setdefault(key, {})[name] = _terms_row(r["luminance_bias_pct"],
                                                       r["coverage_bias_pct"])
    return out


def main(argv=None) -> int:
    import argparse
    import json

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="the cost on the tree only, small")
    p.add_argument("--runs", type=int, default=None,
                   help="bakes per model and case (median; default 3, --quick 1)")
    p.add_argument("--terms", action="store_true", help="the bias term by term instead of the cost")
    p.add_argument("--spp", type=int, default=32)
    p.add_argument("--assets", nargs="+", default=None, help="fidelity_real assets (default all)")
    p.add_argument("--out", default=None, help="fidelity_real's output (and Cycles cache) folder")
    p.add_argument("--cache", default=None, help="folder of cached Cycles references (default OUT/cycles)")
    p.add_argument("--no-clouds", action="store_true", help="the real assets only")
    a = p.parse_args(argv)
    if not a.terms:
        print(json.dumps(run(a.quick, a.runs), indent=2))
        return 0
    from bench import fidelity_real

    doc = {"bench": "correlation terms", "type": "improved:24", "spp": a.spp,
           "columns": "[luminance bias %, coverage bias %, luminance bias at fixed coverage %]",
           "terms": list(TERM_SETS),
           "clouds": {} if a.no_clouds else term_clouds(a.spp),
           "assets": term_assets(a.assets or fidelity_real.ASSETS, a.spp, a.out, a.cache)}
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
