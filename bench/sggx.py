"""Benchmark core.sggx's fit (the Directional Volume grids core.store writes at every save)
against the bake it follows: ``fit seconds / bake seconds`` (clip + register), same process.

Cases: the sample tree (~200k triangles) at 50^3 and 128^3, and two real assets (read with
scale 0.01, Y up) at 128^3; improved type, 24 points. The fit is the median of ``runs`` runs
(3, or 1 with ``--quick``); target ratio <= 0.10.

    .venv/bin/python bench/sggx.py [--quick]

``--quick`` (the CI smoke check) fits a 10,000-quad tree at 32^3 once.
"""
from __future__ import annotations

import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from bench.timing import main as bench_main, median_time  # noqa: E402
from core import sggx  # noqa: E402
from core.bake import bake  # noqa: E402
from core.grid import Grid  # noqa: E402
from core.samples import make_tree  # noqa: E402

REAL = os.path.join(os.path.dirname(ROOT), "shared", "data", "real")
ASSETS = ("bush", "palm")


def case(mesh, n: int, runs: int) -> dict:
    lo, hi = mesh.bounds()
    result = bake(mesh, Grid.from_bounds(lo, hi, n), kind="improved", points=24)
    sec = result.stats["seconds"]
    bake_s = sec["clip"] + sec["register"]
    fit_s, _ = median_time(lambda: sggx.fit_texture(result.texture), runs)
    tex = result.texture
    return {"resolution": n, "voxels": tex.n_voxels, "points": tex.n_points,
            "bake_seconds": round(bake_s, 3), "fit_seconds": round(fit_s, 3),
            "fit_over_bake": round(fit_s / bake_s, 3)}


def run(quick: bool = False) -> dict:
    if quick:
        return {"tree": case(make_tree(seed=0, polygons=10_000), 32, 1)}
    from core.cli import read_mesh

    tree = make_tree(seed=0, polygons=100_000)
    out = {f"tree_{n}": case(tree, n, 3) for n in (50, 128)}
    for name in ASSETS:
        path = os.path.join(REAL, name, f"{name}.obj")
        if os.path.isfile(path):
            out[f"{name}_128"] = case(read_mesh(path, scale=0.01, y_up=True), 128, 3)
    out["target_fit_over_bake"] = 0.10
    return out


if __name__ == "__main__":
    raise SystemExit(bench_main(run, __doc__))
