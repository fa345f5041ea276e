"""Benchmark the whole bake (clip + register, improved type, 24 points) against OpenVDB.

Prints one JSON document with, each a median of ``runs`` runs measured in this process:

* ``targets``: the sample tree (~200k triangles) at 50^3 and 128^3: our bake time beside
  OpenVDB's C++ ``FloatGrid.createLevelSetFromPolygons`` on the same triangles and voxel
  size (target ratio <= 1.0), the bake beside our clip alone (target <= 1.5), and the bake
  with the optional sheets beside the plain one.
* ``scaling``: bake time (median of 3) for trees of ~100k, ~300k and ~1M triangles at 128^3
  and the exponent of a log-log fit of time against sub-polygons (target <= 1.1).
* ``big``: ~1M triangles at 256^3 in a child process: seconds (target <= 30) and the child's
  peak RSS (target <= 4 GB).
* ``load``: opening a stored 128^3 improved texture (target <= 0.2 s) beside reading the
  mesh's OBJ it came from.

    .venv/bin/python bench/bake.py [--quick]
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from core import store  # noqa: E402
from core.bake import bake  # noqa: E402
from bench.timing import main as bench_main, median_time, openvdb_level_set  # noqa: E402
from core.clip import clip_mesh  # noqa: E402
from core.grid import Grid  # noqa: E402
from core.samples import make_tree  # noqa: E402


def openvdb_time(mesh, grid, runs):
    return median_time(openvdb_level_set(mesh, grid), runs)[0]


def targets(quick):
    runs = 1 if quick else 3
    mesh = make_tree(seed=0, polygons=10_000 if quick else 100_000)
    out = []
    for res in ((32,) if quick else (50, 128)):
        grid = Grid.from_bounds(*mesh.bounds(), res)
        t_bake, r = median_time(lambda: bake(mesh, grid, kind="improved", points=24), runs)
        # the clip exactly as the bake runs it (no outlines, no centroids for untextured meshes)
        t_clip = median_time(lambda: clip_mesh(mesh, grid, with_vertices=False, with_centroids=False), runs)[0]
        t_vdb = openvdb_time(mesh, grid, runs)
        # the optional sheet correction's share of the bake (core.sheets)
        t_sheets = median_time(lambda: bake(mesh, grid, kind="improved", points=24, sheets=True), runs)[0]
        out.append({"resolution": res, "triangles": mesh.n_faces, "sub_polygons": r.stats["sub_polygons"],
                    "bake_s": round(t_bake, 3), "clip_s": round(t_clip, 3), "openvdb_s": round(t_vdb, 3),
                    "bake_over_openvdb": round(t_bake / t_vdb, 3), "bake_over_clip": round(t_bake / t_clip, 3),
                    "bake_with_sheets_s": round(t_sheets, 3), "sheets_over_bake": round(t_sheets / t_bake, 3)})
    return out


def scaling(quick):
    sizes = (5_000, 15_000, 50_000) if quick else (50_000, 150_000, 500_000)  # quads
    rows = []
    for quads in sizes:
        mesh = make_tree(seed=0, polygons=quads)
        grid = Grid.from_bounds(*mesh.bounds(), 64 if quick else 128)
        t, r = median_time(lambda: bake(mesh, grid, kind="improved", points=24), 1 if quick else 3)
        rows.append({"triangles": mesh.n_faces, "sub_polygons": r.stats["sub_polygons"], "bake_s": round(t, 3)})
    x = np.log([r["sub_polygons"] for r in rows])
    y = np.log([r["bake_s"] for r in rows])
    return {"rows": rows, "exponent_vs_sub_polygons": round(float(np.polyfit(x, y, 1)[0]), 3)}


_BIG = """
import sys, time, json, resource
sys.path.insert(0, {root!r})
from core.samples import make_tree
from core.grid import Grid
from core.bake import bake
mesh = make_tree(seed=0, polygons={quads})
grid = Grid.from_bounds(*mesh.bounds(), {res})
t0 = time.perf_counter()
r = bake(mesh, grid, kind="improved", points=24)
t = time.perf_counter() - t0
print(json.dumps({{"triangles": mesh.n_faces, "resolution": {res}, "sub_polygons": r.stats["sub_polygons"],
                  "active_voxels": r.stats["active_voxels"], "bake_s": round(t, 3),
                  "peak_rss_GB": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 3)}}))
"""


def big(quick):
    quads, res = (50_000, 128) if quick else (500_000, 256)
    code = _BIG.format(root=ROOT, quads=quads, res=res)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def load(quick):
    from core.meshio import load_mesh, write_obj

    mesh = make_tree(seed=0, polygons=10_000 if quick else 100_000)
    grid = Grid.from_bounds(*mesh.bounds(), 64 if quick else 128)
    tex = bake(mesh, grid, kind="improved", points=24).texture
    with tempfile.TemporaryDirectory() as d:
        files = store.save(os.path.join(d, "t"), tex)
        t_load = median_time(lambda: store.load(os.path.join(d, "t")), 5)[0]
        obj = write_obj(mesh, os.path.join(d, "mesh.obj"))
        t_obj = median_time(lambda: load_mesh(obj), 3)[0]
    return {"resolution": grid.dims, "active_voxels": tex.n_voxels, "bytes": sum(files.values()),
            "load_s": round(t_load, 4), "obj_load_s": round(t_obj, 4),
            "load_over_obj_load": round(t_load / t_obj, 4)}


def run(quick: bool = False) -> dict:
    return {"bench": "bake", "quick": quick, "targets": targets(quick), "scaling": scaling(quick),
            "big": big(quick), "load": load(quick)}


def main(argv=None) -> int:
    return bench_main(run, __doc__, argv)


if __name__ == "__main__":
    raise SystemExit(main())
