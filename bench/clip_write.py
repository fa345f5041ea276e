"""Benchmark the clip and write phases of a bake against OpenVDB, per phase, in one run.

Every asset in ``../shared/data/real`` (textured as shipped, loaded as ``python -m core
bake X.obj --scale 0.01 --y-up`` loads it) and the sample tree, at 50^3, 128^3 and 256^3.
For each, medians of ``runs`` in this process:

* ``openvdb_s``: OpenVDB's ``FloatGrid.createLevelSetFromPolygons`` of the same triangles and
  voxel size (bench.timing), the reference;
* ``clip_s``: the default bake's clip (``core.bake``'s own timing: with the piece centroids
  and second moments when the mesh is textured, as the texture lookup needs);
* ``write_s``: ``core.store.save`` of the bake's texture (encodings, sidecar, VDB grids; the
  Directional Volume's SGGX grids are derived at import, not here: core.directional_vdb);
* ``clip_over_openvdb`` (budget 0.45) and ``write_over_openvdb`` (budget 0.2).

    .venv/bin/python bench/clip_write.py [--quick]

Absolute seconds depend on the machine's load; the ratios are what to compare.
"""
from __future__ import annotations

import json
import os
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from bench.textured import assets, load  # noqa: E402
from bench.timing import main as bench_main, openvdb_level_set  # noqa: E402
from core import store  # noqa: E402
from core.bake import bake  # noqa: E402
from core.grid import Grid  # noqa: E402


def case(name, mesh, res, runs, out_dir):
    grid = Grid.from_bounds(*mesh.bounds(), res)
    build = openvdb_level_set(mesh, grid)
    rows = []
    for _ in range(runs):
        t0 = time.perf_counter()
        build()
        t_vdb = time.perf_counter() - t0
        r = bake(mesh, grid, kind="improved", points=24)
        t0 = time.perf_counter()
        store.save(os.path.join(out_dir, "t"), r.texture)
        rows.append((t_vdb, r.stats["seconds"]["clip"], time.perf_counter() - t0))
    t_vdb, clip, write = (float(v) for v in np.median(np.array(rows), axis=0))
    return {"asset": name, "resolution": res, "textured": mesh.textured,
            "sub_polygons": r.stats["sub_polygons"], "active_voxels": int(len(r.texture.voxels)),
            "openvdb_s": round(t_vdb, 4), "clip_s": round(clip, 4), "write_s": round(write, 4),
            "clip_over_openvdb": round(clip / t_vdb, 3), "write_over_openvdb": round(write / t_vdb, 3)}


def run(quick: bool = False) -> dict:
    runs = 1 if quick else 3
    out = []
    with tempfile.TemporaryDirectory() as d:
        for name, spec in assets(quick):
            mesh, _ = load(spec, quick)
            for res in ((32,) if quick else (50, 128, 256)):
                row = case(name, mesh, res, runs, d)
                print(json.dumps(row), file=sys.stderr, flush=True)  # progress for long runs
                out.append(row)
    return {"bench": "clip_write", "quick": quick, "runs": runs, "cases": out}


if __name__ == "__main__":
    sys.exit(bench_main(run, __doc__))
