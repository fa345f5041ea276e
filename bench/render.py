"""Benchmark the volume ray marcher (core.render) on the sample tree.

The tree (``core.samples.make_tree(seed=0)``, 100,000 quads) is baked at 128^3 (improved type,
24 points) and rendered at 512x512, one ray per pixel, one sun with shadows, black world,
perspective camera framing the tree. ``--quick`` (the CI smoke check): 64^3 and 128x128.
Prints one JSON document: bake and render seconds (median of ``runs``), rays/s, the
per-phase split (per-voxel shading incl. light transmittance, eye rays), and ``options``: the
render of a bake with sheets, and a grey world unshadowed and shadowed through 14 directions.

    .venv/bin/python bench/render.py [--quick] [--runs N]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from bench.timing import median_time  # noqa: E402
from core.bake import bake  # noqa: E402
from core.grid import Grid  # noqa: E402
from core.jobs import run as run_job  # noqa: E402
from core.render import iter_frame, render  # noqa: E402
from core.samples import make_tree  # noqa: E402
from core.scene import load_scene  # noqa: E402


def tree_scene(mesh, size: int) -> dict:
    lo, hi = mesh.bounds()
    c = 0.5 * (lo + hi)
    r = float(np.linalg.norm(hi - lo)) * 0.5
    loc = c + np.array([0.0, -1.0, 0.25]) / np.linalg.norm([0.0, -1.0, 0.25]) * r * 1.9
    return {"camera": {"type": "perspective", "location": loc.tolist(), "look_at": c.tolist(),
                       "up": [0, 0, 1], "fov_y_deg": 45.0, "resolution": [size, size]},
            "lights": [{"type": "sun", "direction": [0.4, -0.5, 0.77], "strength": 3.0,
                        "color": [1, 1, 1]}],
            "world": [0, 0, 0]}


def run(quick: bool = False, runs: int | None = None) -> dict:
    res, size = (64, 128) if quick else (128, 512)
    runs = runs or (1 if quick else 3)
    mesh = make_tree(seed=0)
    grid = Grid.from_bounds(*mesh.bounds(), res)
    t0 = time.perf_counter()
    tex = bake(mesh, grid, kind="improved", points=24).texture
    bake_s = time.perf_counter() - t0
    scene = load_scene(tree_scene(mesh, size))
    times, shade = [], []
    img = None
    for _ in range(runs):
        t0 = time.perf_counter()
        run_job(iter_frame(tex, scene))
        shade.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        img = render(tex, scene)
        times.append(time.perf_counter() - t0)
    t = statistics.median(times)
    rays = size * size
    # the optional corrections in the same run: a bake with sheets, and a grey world shadowed
    # through 14 directions (the recommended setting) beside the same scene unshadowed
    tex_sheets = bake(mesh, grid, kind="improved", points=24, sheets=True).texture
    t_sheets = median_time(lambda: render(tex_sheets, scene), runs)[0]
    grey = load_scene(dict(tree_scene(mesh, size), world=[0.05, 0.05, 0.05]))
    t_world0 = median_time(lambda: render(tex, grey), runs)[0]
    t_world14 = median_time(lambda: render(tex, grey, occlusion=14), runs)[0]
    # the reference in the same run: Cycles rendering the polygons, 64 spp (quick: 16)
    from bench.cycles_reference import render_polygons

    cyc = {}
    render_polygons(mesh, tree_scene(mesh, size), spp=16 if quick else 64, stats=cyc)
    return {
        "bench": "render", "quick": quick, "runs": runs,
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "cpus": os.cpu_count(), "platform": platform.platform()},
        "texture": {"type": "improved", "points": 24, "resolution": res,
                    "grid": list(grid.dims), "active_voxels": tex.n_voxels,
                    "points_stored": tex.n_points, "bake_seconds": round(bake_s, 3)},
        "image": [size, size], "samples": 1, "lights": "one sun, shadows",
        "render_seconds": round(t, 4), "render_seconds_all": [round(x, 4) for x in times],
        "shading_seconds": round(statistics.median(shade), 4),
        "rays_per_second": round(rays / t, 1),
        "cycles_spp": 16 if quick else 64, "cycles_seconds": round(cyc["seconds"], 4),
        "ours_over_cycles": round(t / cyc["seconds"], 3),
        "coverage": round(float(img[..., 3].mean()), 4),
        "options": {"sheets_render_s": round(t_sheets, 4), "sheets_over_plain": round(t_sheets / t, 3),
                    "grey_world_unshadowed_s": round(t_world0, 4),
                    "grey_world_occlusion14_s": round(t_world14, 4),
                    "occlusion14_over_unshadowed": round(t_world14 / t_world0, 3)},
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="64^3 texture, 128x128 image, one run")
    p.add_argument("--runs", type=int, default=None)
    args = p.parse_args(argv)
    print(json.dumps(run(args.quick, args.runs), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
